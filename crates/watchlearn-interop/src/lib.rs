//! Other tools' formats at watchlearn's edges: real recordings in (RealSense `.bag` files, plain
//! colour + depth image folders) and converted demonstrations out (LeRobotDataset v3).
//!
//! Owns the translation between foreign layouts and the episode format of `watchlearn-data`;
//! every import writes through `EpisodeWriter` (atomic: a failed import leaves nothing behind).
//! Must not depend on the simulator, the learners or libtorch: these are file conversions.

pub mod bag;
pub mod folder;
pub mod lerobot;
pub mod lerobot_check;
pub mod ros1;
pub mod ros2;

use std::path::{Path, PathBuf};

pub use bag::{BagImportOptions, BagImportReport, import_bag};

use watchlearn_data::{CameraMeta, EpisodeMeta, FORMAT_NAME, FORMAT_VERSION, PoseRecord};
use watchlearn_geometry::CameraIntrinsics;

/// `meta.json` of an imported recording: one camera whose depth (mm) is registered to its
/// colour frames, no ground truth, no actions until `keypoints track` adds them; `config` says
/// where it came from, and `config.camera_pose` the pose given (null: unknown, identity used).
pub(crate) fn recording_meta(
    camera: &str,
    task: &str,
    embodiment: &str,
    camera_to_world: Option<PoseRecord>,
    intrinsics: CameraIntrinsics,
    fps: f64,
    mut config: serde_json::Value,
) -> EpisodeMeta {
    if let Some(map) = config.as_object_mut() {
        map.insert(
            "camera_pose".into(),
            serde_json::to_value(camera_to_world).unwrap_or_default(),
        );
    }
    EpisodeMeta {
        format: FORMAT_NAME.into(),
        version: FORMAT_VERSION,
        task: task.into(),
        embodiment: embodiment.into(),
        source: "recording".into(),
        seed: None,
        fps,
        frame_count: 0,
        success: None,
        cameras: vec![CameraMeta {
            name: camera.into(),
            intrinsics,
            camera_to_world: camera_to_world
                .unwrap_or_else(|| PoseRecord::from_isometry(&nalgebra::Isometry3::identity())),
            depth_scale_m: 0.001,
            jitter: None,
            has_labels: false,
            calibration: None,
            true_camera_to_world: None,
        }],
        keypoint_names: watchlearn_data::KEYPOINT_NAMES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        action_names: Vec::new(),
        labels: std::collections::BTreeMap::new(),
        units: EpisodeMeta::standard_units(),
        config,
        created_by: format!("watchlearn {}", env!("CARGO_PKG_VERSION")),
    }
}

/// A conversion failure: the file and what is wrong with it, on one line.
#[derive(Debug, thiserror::Error)]
pub enum InteropError {
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
    #[error(transparent)]
    Data(#[from] watchlearn_data::DataError),
}

/// The reason is kept on one line: it can quote bytes of a corrupt file (a topic name, an
/// encoding), whose control characters are escaped.
pub(crate) fn invalid(path: &Path, reason: impl Into<String>) -> InteropError {
    let reason: String = reason.into();
    let reason = if reason.chars().any(char::is_control) {
        reason
            .chars()
            .map(|c| {
                if c.is_control() {
                    c.escape_default().to_string()
                } else {
                    c.to_string()
                }
            })
            .collect()
    } else {
        reason
    };
    InteropError::Invalid {
        path: path.to_path_buf(),
        reason,
    }
}
