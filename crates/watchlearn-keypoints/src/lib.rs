//! Keypoint tracking (paper §2.1, §3.1): an EfficientNet backbone with a U-shaped head that
//! regresses one Gaussian heat map per keypoint, soft-argmax to sub-pixel coordinates, and the
//! lifting of those coordinates to 3D with depth and the intrinsics (Eq. 6).
//!
//! Owns the model, its targets and losses. Must not read episodes or know the simulator: the
//! CLI feeds it tensors and writes its results.

pub mod actions;
pub mod heatmap;
pub mod landmark;
pub mod level;
pub mod lift;
pub mod model;
pub mod refine;
pub mod scale;
pub mod segment;
pub mod smooth;
pub mod track;
pub mod train;

pub use heatmap::{gaussian_heatmaps, soft_argmax};
pub use model::{HeadResolution, KeypointModel, KeypointModelConfig};

/// The `[keypoints]` config section.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointsConfig {
    pub model: KeypointModelConfig,
    pub train: train::TrainConfig,
    pub track: track::TrackConfig,
    pub actions: actions::ActionConfig,
    pub refine: refine::RefineConfig,
}
