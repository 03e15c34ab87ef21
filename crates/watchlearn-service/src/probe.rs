//! Whether an upload is a recording the importers read: it is imported into a scratch folder
//! beside the spooled file (then removed), so that a truncated bag, an archive that is not an
//! image folder or a zip-slip archive is refused at upload with the importer's own message.

use std::path::Path;

use watchlearn_pipeline::NoProgress;
use watchlearn_pipeline::import::{CleanPlateSource, Recording};

use crate::archive::{self, RecordingKind};

/// Imports `file` (of `kind`) to nowhere; returns the number of frames.
pub fn probe(file: &Path, kind: RecordingKind) -> anyhow::Result<usize> {
    let dir = file.with_extension("probe");
    std::fs::create_dir_all(&dir)?;
    let outcome = (|| {
        let out = dir.join("episode");
        let recording = Recording {
            out: out.clone(),
            camera: "front".into(),
            task: "probe".into(),
            embodiment: "human".into(),
            camera_pose: None,
            clean_plate: CleanPlateSource::None,
            // Only the frames are wanted here, not where the camera stood.
            board: watchlearn_pipeline::import::BoardChoice::Off,
            board_frames: 0,
        };
        if kind.is_archive() {
            let unpacked = dir.join("unpacked");
            archive::extract(file, kind, &unpacked)?;
            let root = archive::recording_root(&unpacked)?;
            watchlearn_pipeline::import::folder(&root, &recording, 20.0, &NoProgress)?;
        } else {
            watchlearn_pipeline::import::bag(file, &recording, &NoProgress)?;
        }
        Ok(watchlearn_data::Episode::open(&out)?.len())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    outcome
}
