//! `watchlearn import …`: real recordings in as episodes.

use std::path::Path;

use anyhow::Context;
use watchlearn_data::PoseRecord;
use watchlearn_interop::bag::{BagImportOptions, import_bag};
use watchlearn_interop::folder::{FolderImportOptions, import_folder};

use crate::cli::{ImportAction, RecordingArgs};

fn camera_pose(path: Option<&Path>) -> anyhow::Result<PoseRecord> {
    let Some(path) = path else {
        return Ok(PoseRecord::from_isometry(&nalgebra::Isometry3::identity()));
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let pose: PoseRecord = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a pose {{\"pos\": [x, y, z], \"quat_xyzw\": [x, y, z, w]}}",
            path.display()
        )
    })?;
    let q = pose.quat_xyzw;
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    anyhow::ensure!(
        (norm - 1.0).abs() < 1e-3,
        "{}: quat_xyzw has norm {norm:.4}, not a unit quaternion",
        path.display()
    );
    Ok(pose)
}

fn progress_bar(quiet: bool) -> (indicatif::ProgressBar, impl FnMut(usize, usize)) {
    let bar = crate::progress::bar(0, "import", quiet);
    let handle = bar.clone();
    (bar, move |done: usize, total: usize| {
        handle.set_length(total as u64);
        handle.set_position(done as u64);
    })
}

fn recording_fields(r: &RecordingArgs) -> anyhow::Result<(String, String, String, PoseRecord)> {
    Ok((
        r.camera.clone(),
        r.task.clone(),
        r.embodiment.clone(),
        camera_pose(r.camera_pose.as_deref())?,
    ))
}

pub fn run(action: ImportAction, quiet: bool) -> anyhow::Result<()> {
    match action {
        ImportAction::Bag { file, recording } => {
            let (camera, task, embodiment, camera_to_world) = recording_fields(&recording)?;
            let options = BagImportOptions {
                camera,
                task,
                embodiment,
                camera_to_world,
            };
            let (bar, mut progress) = progress_bar(quiet);
            let (dir, report) = import_bag(&file, &recording.out, &options, &mut progress)?;
            bar.finish_and_clear();
            crate::output::println(&format!(
                "{}: {} frames at {} fps from {} colour / {} depth messages (chunks: {}); \
                 left out {} colour frames without depth within half a period; camera dropped \
                 {} colour, {} depth frames; {} depth frames unused; largest colour-depth offset \
                 {:.1} ms; depth units {} m{}",
                dir.display(),
                report.frames_written,
                report.fps,
                report.color_messages,
                report.depth_messages,
                report.chunk_compression.join(", "),
                report.color_without_depth,
                report.color_dropped,
                report.depth_dropped,
                report.depth_unused,
                report.max_pair_offset_ms,
                report.depth_units_m,
                if report.depth_units_recorded {
                    ""
                } else {
                    " (not in the bag: SDK default)"
                }
            ))
        }
        ImportAction::Folder {
            dir,
            recording,
            fps,
        } => {
            let (camera, task, embodiment, camera_to_world) = recording_fields(&recording)?;
            let options = FolderImportOptions {
                camera,
                task,
                embodiment,
                fps,
                camera_to_world,
            };
            let (bar, mut progress) = progress_bar(quiet);
            let out = import_folder(&dir, &recording.out, &options, &mut progress)?;
            bar.finish_and_clear();
            let episode = watchlearn_data::Episode::open(&out)?;
            crate::output::println(&format!(
                "{}: {} frames at {} fps",
                out.display(),
                episode.len(),
                fps
            ))
        }
    }
}
