//! The placement task (paper §4, "placement"): the gripper holds a USB-stick-sized object and
//! must set it down inside a target area on a platform whose height differs from the start.
//! Action: Δ(x, y, z) of the end effector per 20 Hz control step, bounded.

use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::arm::{ArmController, CONTROL_DT, clamp_action, keep_above_table, start_offset};
use crate::embodiment::{Effector, Embodiment, HumanAppearance};
use crate::physics::{HeldObjectSpec, Workcell, table};
use crate::robot::ShapeKind;

/// Dimensions and limits of the placement task; the `[place]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlaceTaskConfig {
    /// Held object (a USB stick): length, width between the fingers, thickness, metres.
    pub object_size_m: [f64; 3],
    pub object_mass_kg: f64,
    /// Start of the TCP (object centre), world frame, metres.
    pub start_m: [f64; 3],
    /// Platform: centre (x, y), half extents (x, y), height of its top surface, metres.
    pub platform_centre_m: [f64; 2],
    pub platform_half_extents_m: [f64; 2],
    pub platform_height_m: f64,
    /// Half side of the square target area, centred on the platform, metres.
    pub target_half_size_m: f64,
    /// Largest |Δ| per axis per control step, metres.
    pub max_action_m: f64,
    /// Episode length limit, seconds of simulated time.
    pub time_limit_s: f64,
    /// Start perturbation d: U(±d, ±d, +d), centimetres (Tables 3–4 use 0, 3, 5).
    pub offset_cm: f64,
}

impl Default for PlaceTaskConfig {
    fn default() -> Self {
        Self {
            object_size_m: [0.05, 0.02, 0.01],
            object_mass_kg: 0.01,
            start_m: [0.40, -0.10, 0.30],
            platform_centre_m: [0.60, 0.10],
            platform_half_extents_m: [0.08, 0.08],
            platform_height_m: 0.12,
            target_half_size_m: 0.03,
            max_action_m: 0.02,
            time_limit_s: 10.0,
            offset_cm: 0.0,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TaskConfigError {
    #[error("{task}.{field} = {value}: {reason}")]
    Invalid {
        task: &'static str,
        field: &'static str,
        value: String,
        reason: &'static str,
    },
}

/// Positive and finite (NaN is neither).
fn is_positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

impl PlaceTaskConfig {
    pub fn validate(&self) -> Result<(), TaskConfigError> {
        let invalid = |field, value: f64, reason| {
            Err(TaskConfigError::Invalid {
                task: "place",
                field,
                value: value.to_string(),
                reason,
            })
        };
        for (i, &s) in self.object_size_m.iter().enumerate() {
            if !(s > 0.0 && s < 0.5) {
                return invalid(
                    ["object_size_m[0]", "object_size_m[1]", "object_size_m[2]"][i],
                    s,
                    "must be in (0, 0.5) m",
                );
            }
        }
        if self.object_size_m[1] > 0.08 {
            return invalid(
                "object_size_m[1]",
                self.object_size_m[1],
                "wider than the gripper opens (0.08 m)",
            );
        }
        if !is_positive(self.object_mass_kg) {
            return invalid("object_mass_kg", self.object_mass_kg, "must be positive");
        }
        if !(self.platform_height_m > 0.0 && self.platform_height_m < self.start_m[2]) {
            return invalid(
                "platform_height_m",
                self.platform_height_m,
                "must be above the table and below the start",
            );
        }
        if !(self.target_half_size_m > 0.0
            && self.target_half_size_m
                <= self.platform_half_extents_m[0].min(self.platform_half_extents_m[1]))
        {
            return invalid(
                "target_half_size_m",
                self.target_half_size_m,
                "must be positive and fit on the platform",
            );
        }
        if !(self.max_action_m > 0.0 && self.max_action_m <= 0.05) {
            return invalid(
                "max_action_m",
                self.max_action_m,
                "must be in (0, 0.05] m per step",
            );
        }
        if !is_positive(self.time_limit_s) {
            return invalid("time_limit_s", self.time_limit_s, "must be positive");
        }
        if !(self.offset_cm >= 0.0 && self.offset_cm <= 10.0) {
            return invalid("offset_cm", self.offset_cm, "must be in [0, 10] cm");
        }
        Ok(())
    }

    pub fn target_centre(&self) -> Vector3<f64> {
        let [x, y] = self.platform_centre_m;
        Vector3::new(x, y, self.platform_height_m)
    }
}

/// What the task reports each control step (cameras come with the rendering `Env`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaceState {
    /// Commanded TCP position (the controller's target), world frame.
    pub tcp_target: Vector3<f64>,
    /// Actual TCP position after the step.
    pub tcp: Vector3<f64>,
    pub object: Isometry3<f64>,
    pub held: bool,
    pub time_s: f64,
    pub success: bool,
    pub done: bool,
}

/// One placement episode's physics and control (no rendering).
#[derive(Debug)]
pub struct PlaceTask {
    pub config: PlaceTaskConfig,
    pub effector: Effector,
    pub workcell: Workcell,
    pub finger_opening: f64,
    poses: Vec<Isometry3<f64>>,
    steps: usize,
    success: bool,
}

/// Half-opening of the fingers after release, metres (the Panda opens to 8 cm).
const RELEASED_OPENING_M: f64 = 0.04;

/// Speeds below which the released object counts as at rest.
const REST_LINEAR_M_S: f64 = 0.01;
const REST_ANGULAR_RAD_S: f64 = 0.1;

impl PlaceTask {
    /// A new episode; `seed` draws the start offset. Same seed, same episode.
    pub fn reset(
        config: &PlaceTaskConfig,
        embodiment: Embodiment,
        seed: u64,
    ) -> Result<Self, TaskConfigError> {
        config.validate()?;
        let mut rng = StdRng::seed_from_u64(seed);
        let offset = start_offset(&mut rng, config.offset_cm);
        let start = Vector3::from(config.start_m) + offset;
        let effector = Effector::new(
            embodiment,
            Isometry3::from_parts(
                Translation3::from(start),
                ArmController::downward_orientation(),
            ),
            HumanAppearance::default(),
        );
        let [ox, oy, oz] = config.object_size_m;
        let finger_opening = oy / 2.0;
        let [px, py] = config.platform_centre_m;
        let [hx, hy] = config.platform_half_extents_m;
        let h = config.platform_height_m;
        let scenery = [
            table(),
            (
                ShapeKind::Cuboid {
                    half_extents: [hx, hy, h / 2.0],
                },
                Isometry3::translation(px, py, h / 2.0),
            ),
        ];
        let object = HeldObjectSpec {
            shapes: vec![(
                ShapeKind::Cuboid {
                    half_extents: [ox / 2.0, oy / 2.0, oz / 2.0],
                },
                Isometry3::identity(),
            )],
            mass_kg: config.object_mass_kg,
            friction: 0.8,
            grasp: Isometry3::identity(),
            release_on_contact: true,
        };
        let (workcell, poses) = effector.workcell(finger_opening, &scenery, &object, None);
        Ok(Self {
            config: config.clone(),
            effector,
            workcell,
            finger_opening,
            poses,
            steps: 0,
            success: false,
        })
    }

    pub fn time_s(&self) -> f64 {
        self.steps as f64 * CONTROL_DT
    }

    pub fn state(&self) -> PlaceState {
        let time_s = self.time_s();
        PlaceState {
            tcp_target: self.effector.target().translation.vector,
            tcp: self.effector.tcp_pose().translation.vector,
            object: self.workcell.object_pose(),
            held: self.workcell.held,
            time_s,
            success: self.success,
            done: self.success || time_s >= self.config.time_limit_s,
        }
    }

    /// One 20 Hz control step: move the TCP target by `delta` (each axis clamped to the action
    /// bound) and run the physics substeps while the arm follows.
    pub fn step(&mut self, delta: [f64; 3]) -> PlaceState {
        let bound = self.config.max_action_m;
        let delta = Vector3::from(clamp_action(delta, &[bound; 3]));
        let mut target = self.effector.target();
        target.translation.vector += delta;
        keep_above_table(&mut target.translation.vector);
        // Once the object is released the fingers open fully (from the next step on).
        if !self.workcell.held {
            self.finger_opening = RELEASED_OPENING_M;
        }
        let workcell = &mut self.workcell;
        self.effector.command(
            target,
            self.finger_opening,
            &mut self.poses,
            |poses, tcp| workcell.substep(poses, tcp),
        );
        self.steps += 1;
        if !self.success && !self.workcell.held {
            self.success = self.object_placed();
        }
        self.state()
    }

    /// Success: released, at rest, centre over the target area, resting on the platform top.
    fn object_placed(&self) -> bool {
        let (v, w) = self.workcell.object_speed();
        let pose = self.workcell.object_pose();
        let c = pose.translation.vector;
        let target = self.config.target_centre();
        let inside = (c.x - target.x).abs() <= self.config.target_half_size_m
            && (c.y - target.y).abs() <= self.config.target_half_size_m;
        let on_platform = c.z > target.z
            && c.z
                < target.z
                    + self
                        .config
                        .object_size_m
                        .iter()
                        .copied()
                        .fold(0.0, f64::max);
        v < REST_LINEAR_M_S && w < REST_ANGULAR_RAD_S && inside && on_platform
    }
}

/// The scripted robot oracle: above the target at the current height, then straight down until
/// the object is released, then hold still.
pub fn place_oracle_action(state: &PlaceState, config: &PlaceTaskConfig) -> [f64; 3] {
    let target = config.target_centre();
    let above = Vector3::new(target.x, target.y, state.tcp_target.z);
    let lateral = above - state.tcp_target;
    let goal = if !state.held {
        state.tcp_target
    } else if lateral.norm() > 0.003 {
        above
    } else {
        Vector3::new(target.x, target.y, target.z - 0.05)
    };
    let d = goal - state.tcp_target;
    [d.x, d.y, d.z]
}
