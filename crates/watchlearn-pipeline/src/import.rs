//! Real recordings in as episodes: RealSense bags and image folders.

use std::path::{Path, PathBuf};

use anyhow::Context;
use watchlearn_data::PoseRecord;
use watchlearn_interop::bag::{BagImportOptions, import_bag};
use watchlearn_interop::folder::{FolderImportOptions, import_folder};

use crate::progress::Progress;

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

/// What a real recording is of, shared by the importers.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The episode directory to create (must not exist).
    pub out: PathBuf,
    /// Name of the camera in the episode.
    pub camera: String,
    /// What the recording shows (free text; `place` and `pour` are the simulator's tasks).
    pub task: String,
    /// Who demonstrates: human or robot.
    pub embodiment: String,
    /// A JSON file with the camera's pose in the robot frame (default identity).
    pub camera_pose: Option<PathBuf>,
}

fn recording_fields(r: &Recording) -> anyhow::Result<(String, String, String, PoseRecord)> {
    Ok((
        r.camera.clone(),
        r.task.clone(),
        r.embodiment.clone(),
        camera_pose(r.camera_pose.as_deref())?,
    ))
}

/// Runs an importer with a progress bar fed by its `(done, total)` reports.
fn with_bar<T>(
    progress: &dyn Progress,
    import: impl FnOnce(&mut dyn FnMut(usize, usize)) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let bar = progress.bar(0, "import");
    let imported = import(&mut |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish();
    imported
}

/// A RealSense recording (v1 `.bag`, ROS 2 `.db3` or rosbag2 folder) as an episode; returns a
/// one-line account of what was imported.
pub fn bag(file: &Path, recording: &Recording, progress: &dyn Progress) -> anyhow::Result<String> {
    let (camera, task, embodiment, camera_to_world) = recording_fields(recording)?;
    let options = BagImportOptions {
        camera,
        task,
        embodiment,
        camera_to_world,
    };
    let (dir, report) = with_bar(progress, |report| {
        import_bag(file, &recording.out, &options, report).map_err(Into::into)
    })?;
    Ok(format!(
        "{}: {} frames at {} fps from {} colour / {} depth messages ({}); \
                 left out {} colour frames without depth within half a period; camera dropped \
                 {} colour, {} depth frames; {} depth frames unused; largest colour-depth offset \
                 {:.1} ms; depth units {} m{}",
        dir.display(),
        report.frames_written,
        report.fps,
        report.color_messages,
        report.depth_messages,
        if report.chunk_compression.is_empty() {
            report.format.clone()
        } else {
            format!(
                "{}, chunks: {}",
                report.format,
                report.chunk_compression.join(", ")
            )
        },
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

/// A folder of colour and depth images as an episode at `fps`.
pub fn folder(
    dir: &Path,
    recording: &Recording,
    fps: f64,
    progress: &dyn Progress,
) -> anyhow::Result<String> {
    let (camera, task, embodiment, camera_to_world) = recording_fields(recording)?;
    let options = FolderImportOptions {
        camera,
        task,
        embodiment,
        fps,
        camera_to_world,
    };
    let out = with_bar(progress, |report| {
        import_folder(dir, &recording.out, &options, report).map_err(Into::into)
    })?;
    let episode = watchlearn_data::Episode::open(&out)?;
    Ok(format!(
        "{}: {} frames at {} fps",
        out.display(),
        episode.len(),
        fps
    ))
}
