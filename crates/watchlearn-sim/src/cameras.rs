//! The two task cameras (paper §4: a side and a frontal view), with D435-like intrinsics at any
//! square size and an optional "set up by eye" perturbation of their poses.

use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use watchlearn_geometry::{CameraIntrinsics, CameraPose};

use crate::render::Camera;
use crate::task::TaskKind;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CameraName {
    Side,
    Front,
}

impl CameraName {
    pub const ALL: [CameraName; 2] = [CameraName::Side, CameraName::Front];

    pub fn name(self) -> &'static str {
        match self {
            Self::Side => "side",
            Self::Front => "front",
        }
    }
}

impl std::str::FromStr for CameraName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "side" => Ok(Self::Side),
            "front" => Ok(Self::Front),
            _ => Err(format!("unknown camera '{s}' (expected side or front)")),
        }
    }
}

/// Random error of a camera "set up by eye", drawn once per episode when enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraJitter {
    pub enabled: bool,
    /// Largest tilt about each camera axis, degrees.
    pub max_tilt_deg: f64,
    /// Largest shift along each world axis, metres.
    pub max_offset_m: f64,
}

impl Default for CameraJitter {
    fn default() -> Self {
        Self {
            enabled: false,
            max_tilt_deg: 3.0,
            max_offset_m: 0.03,
        }
    }
}

/// The `[cameras]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Image height, pixels, and its width unless `width` is set (paper: 256, square).
    pub size: u32,
    /// Image width, pixels, for a camera's own frame shape (0 = square, `size`): e.g. 640
    /// with `size` 480 is a D435's colour stream, 69°×42° (`CameraIntrinsics::d435`).
    #[serde(skip_serializing_if = "is_zero")]
    pub width: u32,
    pub views: Vec<CameraName>,
    pub jitter: CameraJitter,
    /// Also render every camera at this square size (0 = not): the frame a higher-resolution
    /// sensor delivers, for the keypoint tracker's crop-and-refine pass. The `size` image stays
    /// what every other stage sees (the simulator renders it natively rather than by
    /// downscaling this one, so that policies see the same kind of image on the robot).
    #[serde(skip_serializing_if = "is_zero")]
    pub full_size: u32,
    pub calibration: CalibrationFrames,
}

/// The calibration board's frames (`[cameras.calibration]`): before each recorded episode the
/// board lies on the table (`watchlearn_calibrate::DEFAULT_BOARD`) and every camera records it
/// at this size, with the same pose and field of view as its own frames; the recording's
/// camera poses are then found from them, as a real camera's would be.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationFrames {
    /// Locate the cameras from the board (off: the recording states the true poses, for tests
    /// that ask for them).
    pub enabled: bool,
    pub width: u32,
    pub height: u32,
}

impl Default for CalibrationFrames {
    fn default() -> Self {
        Self {
            enabled: true,
            width: 1920,
            height: 1080,
        }
    }
}

impl CalibrationFrames {
    pub fn intrinsics(&self) -> CameraIntrinsics {
        CameraIntrinsics::d435(self.width, self.height)
    }
}

// Unset, the key stays out of the serialised config, so configs (and the stage cache keys
// hashed from them) of runs without it are unchanged.
fn is_zero(v: &u32) -> bool {
    *v == 0
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            size: 256,
            width: 0,
            views: CameraName::ALL.to_vec(),
            jitter: CameraJitter::default(),
            full_size: 0,
            calibration: CalibrationFrames::default(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraConfigError {
    #[error("cameras.size = {0}: must be in [16, 2048] pixels")]
    Size(u32),
    #[error("cameras.views is empty: at least one of side, front is needed")]
    NoViews,
    #[error(
        "cameras.full_size = {full}: must be 0 (off) or larger than cameras.size = {size}, at most 2048"
    )]
    FullSize { full: u32, size: u32 },
    #[error("cameras.width = {0}: must be 0 (square) or in [16, 4096] pixels")]
    Width(u32),
    #[error("cameras.full_size needs square cameras (cameras.width = 0)")]
    FullSizeNotSquare,
    #[error("cameras.calibration: width and height must be in [320, 4096] pixels")]
    Calibration,
    #[error("cameras.jitter: max_tilt_deg and max_offset_m must be in [0, 20] deg and [0, 0.2] m")]
    Jitter,
}

impl CameraConfig {
    /// The cameras' intrinsics: D435-like, `width`×`size`.
    pub fn intrinsics(&self) -> CameraIntrinsics {
        let width = if self.width == 0 {
            self.size
        } else {
            self.width
        };
        CameraIntrinsics::d435(width, self.size)
    }

    pub fn validate(&self) -> Result<(), CameraConfigError> {
        if !(16..=2048).contains(&self.size) {
            return Err(CameraConfigError::Size(self.size));
        }
        if self.views.is_empty() {
            return Err(CameraConfigError::NoViews);
        }
        if self.width != 0 && !(16..=4096).contains(&self.width) {
            return Err(CameraConfigError::Width(self.width));
        }
        if self.width != 0 && self.width != self.size && self.full_size != 0 {
            return Err(CameraConfigError::FullSizeNotSquare);
        }
        if self.full_size != 0 && !(self.size < self.full_size && self.full_size <= 2048) {
            return Err(CameraConfigError::FullSize {
                full: self.full_size,
                size: self.size,
            });
        }
        let c = &self.calibration;
        if c.enabled && !((320..=4096).contains(&c.width) && (320..=4096).contains(&c.height)) {
            return Err(CameraConfigError::Calibration);
        }
        let j = &self.jitter;
        if !((0.0..=20.0).contains(&j.max_tilt_deg) && (0.0..=0.2).contains(&j.max_offset_m)) {
            return Err(CameraConfigError::Jitter);
        }
        Ok(())
    }
}

/// Nominal pose of a task camera. The side camera looks across the workcell from −y; the front
/// camera faces the robot from +x. For pouring the front camera's optical axis is along world −x
/// and level, so the wrist roll θ (about world x) appears as the thumb–index angle in its image.
pub fn nominal_pose(task: TaskKind, camera: CameraName) -> CameraPose {
    let (eye, target) = match (task, camera) {
        (TaskKind::Place, CameraName::Side) => ([0.50, -0.80, 0.42], [0.50, 0.0, 0.14]),
        (TaskKind::Place, CameraName::Front) => ([1.20, 0.0, 0.48], [0.48, 0.0, 0.14]),
        (TaskKind::Pour, CameraName::Side) => ([0.45, -0.85, 0.45], [0.45, 0.0, 0.16]),
        (TaskKind::Pour, CameraName::Front) => ([1.20, 0.0, 0.22], [0.45, 0.0, 0.22]),
    };
    CameraPose::look_at(Point3::from(eye), Point3::from(target), Vector3::z())
        .expect("nominal camera poses are not degenerate")
}

/// A posed camera with its name and the perturbation applied to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigCamera {
    pub name: CameraName,
    pub camera: Camera,
    /// Tilt (axis-angle, radians, camera frame) and offset (metres, world) applied.
    pub tilt: Vector3<f64>,
    pub offset: Vector3<f64>,
}

/// The cameras of one episode.
pub fn camera_rig(task: TaskKind, config: &CameraConfig, rng: &mut impl Rng) -> Vec<RigCamera> {
    let intrinsics = config.intrinsics();
    config
        .views
        .iter()
        .map(|&name| {
            let (tilt, offset) = if config.jitter.enabled {
                let t = config.jitter.max_tilt_deg.to_radians();
                let o = config.jitter.max_offset_m;
                let mut draw = |m: f64| {
                    if m > 0.0 {
                        Vector3::from_fn(|_, _| rng.random_range(-m..=m))
                    } else {
                        Vector3::zeros()
                    }
                };
                (draw(t), draw(o))
            } else {
                (Vector3::zeros(), Vector3::zeros())
            };
            RigCamera {
                name,
                camera: Camera {
                    intrinsics,
                    pose: nominal_pose(task, name).perturbed(tilt, offset),
                },
                tilt,
                offset,
            }
        })
        .collect()
}
