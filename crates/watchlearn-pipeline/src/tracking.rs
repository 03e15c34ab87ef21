//! The tracking report (`keypoints eval`, and the run's `keypoints/eval-demos.json`): tracked
//! keypoints and actions measured against the simulator's truth. One type, written by the
//! keypoint stage and read by the report and `keypoints eval`'s text, so that neither parses
//! the other's JSON by hand. Fields added in later versions are optional, so reports written
//! before them still load. A mean over nothing is NaN in memory and `null` in the file.

use serde::{Deserialize, Deserializer, Serialize};
use watchlearn_keypoints::actions::ActionMethod;
use watchlearn_keypoints::smooth::SmootherConfig;

/// Tracking of every episode of a folder against the truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrackingReport {
    pub episodes: usize,
    pub camera: String,
    /// Episodes left out of the motion figures, with why (a keypoint the actions need was
    /// never found in 3D).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub motion_left_out: Vec<String>,
    pub keypoints: Vec<KeypointErrors>,
    /// Total hand motion per axis, mean over the episodes, cm, in each frame mode.
    pub total_motion_cm: TotalMotion,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_motion_cm: Option<GraspMotion>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_step: Option<ActionStepErrors>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_roll_deg: Option<TotalRoll>,
}

/// One keypoint's errors.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeypointErrors {
    pub name: String,
    #[serde(deserialize_with = "number")]
    pub error_2d_px_mean: f64,
    #[serde(deserialize_with = "number")]
    pub error_2d_px_p95: f64,
    #[serde(deserialize_with = "number")]
    pub error_3d_cm_mean: f64,
    #[serde(deserialize_with = "number")]
    pub error_3d_cm_p95: f64,
    pub frames_2d: usize,
    pub frames_3d: usize,
    /// Frames where something nearer covers the keypoint in the depth image.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "optional_number"
    )]
    pub hidden_in_depth_fraction: Option<f64>,
    /// The 3D error over the frames where it is not hidden (`None`: no such frame).
    #[serde(default)]
    pub error_3d_cm_mean_seen: Option<f64>,
    #[serde(default)]
    pub frames_3d_seen: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion_gain: Option<MotionGain>,
}

/// Tracked motion over true motion, per image axis and camera axis (1 = no shrinkage).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MotionGain {
    #[serde(deserialize_with = "numbers")]
    pub image_uv: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub camera_xyz: Vec<f64>,
}

/// x / y / z, cm.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TotalMotion {
    #[serde(deserialize_with = "numbers")]
    pub truth: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub naive: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub calibrated: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub levelled: Vec<f64>,
}

/// The actions' point (the grasp) against the TCP it stands for, per demonstration, cm.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GraspMotion {
    pub method: ActionMethod,
    #[serde(deserialize_with = "numbers")]
    pub true_tcp: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub tracked: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub max_abs_error: Vec<f64>,
    #[serde(deserialize_with = "number")]
    pub wrist_to_grasp_cm_mean: f64,
}

/// Per step: the tracked action against the true TCP step (mm, mm, mm, degrees), RMS.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ActionStepErrors {
    #[serde(deserialize_with = "numbers")]
    pub rms_true_mm_deg: Vec<f64>,
    #[serde(deserialize_with = "numbers")]
    pub rms_error_mm_deg: Vec<f64>,
    pub steps: usize,
    pub smoother: SmootherConfig,
}

/// Total roll about the task's axis, mean over the episodes that have one, degrees.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TotalRoll {
    #[serde(deserialize_with = "number")]
    pub truth: f64,
    #[serde(deserialize_with = "number")]
    pub tracked: f64,
    pub episodes: usize,
}

impl TrackingReport {
    /// The report as JSON with every object's keys sorted: the bytes earlier versions wrote.
    pub fn to_value(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a tracking report serialises")
    }
}

/// A number that may be `null` (NaN).
fn number<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn optional_number<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    Ok(Some(number(d)?))
}

/// Numbers that may be `null` (NaN).
fn numbers<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|v| v.unwrap_or(f64::NAN))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_is_written_as_null_and_read_back_as_nan() {
        let roll = TotalRoll {
            truth: f64::NAN,
            tracked: 1.5,
            episodes: 0,
        };
        let text = serde_json::to_string(&roll).unwrap();
        assert_eq!(text, r#"{"truth":null,"tracked":1.5,"episodes":0}"#);
        let back: TotalRoll = serde_json::from_str(&text).unwrap();
        assert!(back.truth.is_nan());
        assert_eq!(back.tracked, 1.5);
    }
}
