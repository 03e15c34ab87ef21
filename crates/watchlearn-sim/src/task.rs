//! One interface over both tasks, so that the `Env`, the demonstrators and the recorders are
//! written once. Actions are slices whose length the task checks (place: Δx, Δy, Δz; pour: plus
//! Δθ), because they arrive from policies and files as plain numbers.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::embodiment::{Effector, Embodiment};
use crate::place::{PlaceTask, PlaceTaskConfig, TaskConfigError, place_oracle_action};
use crate::pour::{PourTask, PourTaskConfig, pour_oracle_action};
use crate::robot::ShapeKind;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    Place,
    Pour,
}

impl TaskKind {
    pub const ALL: [TaskKind; 2] = [TaskKind::Place, TaskKind::Pour];

    pub fn name(self) -> &'static str {
        match self {
            Self::Place => "place",
            Self::Pour => "pour",
        }
    }

    /// Number of action components.
    pub fn action_dim(self) -> usize {
        match self {
            Self::Place => 3,
            Self::Pour => 4,
        }
    }

    /// The world axis the rotation action turns the gripper about (`pour_orientation`'s), or
    /// none for a task without one.
    pub fn rotation_axis(self) -> Option<nalgebra::Unit<nalgebra::Vector3<f64>>> {
        match self {
            Self::Place => None,
            Self::Pour => Some(nalgebra::Vector3::x_axis()),
        }
    }

    /// The hand's wrist→grasp direction in the task's start posture (world frame): the TCP's
    /// approach axis of the downward start orientation both tasks begin in.
    pub fn start_approach(self) -> nalgebra::Unit<nalgebra::Vector3<f64>> {
        crate::arm::ArmController::downward_orientation() * nalgebra::Vector3::z_axis()
    }

    /// The TCP orientation of the task's start posture turned by `roll` about its rotation
    /// axis (the downward hand for a task without one): `pour_orientation` for pouring.
    pub fn tcp_orientation(self, roll: f64) -> nalgebra::UnitQuaternion<f64> {
        let down = crate::arm::ArmController::downward_orientation();
        match self.rotation_axis() {
            Some(axis) => nalgebra::UnitQuaternion::from_axis_angle(&axis, roll) * down,
            None => down,
        }
    }

    /// Names of the action components, in order.
    pub fn action_names(self) -> &'static [&'static str] {
        match self {
            Self::Place => &["dx", "dy", "dz"],
            Self::Pour => &["dx", "dy", "dz", "dtheta"],
        }
    }
}

impl std::str::FromStr for TaskKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "place" => Ok(Self::Place),
            "pour" => Ok(Self::Pour),
            _ => Err(format!("unknown task '{s}' (expected place or pour)")),
        }
    }
}

/// Both tasks' dimensions: the `[place]` and `[pour]` config sections.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TasksConfig {
    pub place: PlaceTaskConfig,
    pub pour: PourTaskConfig,
}

impl TasksConfig {
    /// The same config with the start offset of every task set to `offset_cm`.
    pub fn with_offset_cm(&self, offset_cm: f64) -> Self {
        let mut config = self.clone();
        config.place.offset_cm = offset_cm;
        config.pour.offset_cm = offset_cm;
        config
    }

    pub fn time_limit_s(&self, kind: TaskKind) -> f64 {
        match kind {
            TaskKind::Place => self.place.time_limit_s,
            TaskKind::Pour => self.pour.time_limit_s,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("action has {got} components; task {task} expects {expected} ({names})")]
pub struct ActionError {
    pub task: &'static str,
    pub got: usize,
    pub expected: usize,
    pub names: String,
}

/// The task-independent part of a task's state after a control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskState {
    /// Commanded TCP position (world frame).
    pub tcp_target: Vector3<f64>,
    /// Actual TCP pose.
    pub tcp: Isometry3<f64>,
    /// Gripper rotation about the approach axis (pour; 0 for place), radians.
    pub theta: f64,
    /// Held object (USB stick, cup) pose.
    pub object: Isometry3<f64>,
    pub held: bool,
    /// Half-opening of the fingers, metres.
    pub opening: f64,
    /// Pour: particles in the tray so far (0 for place).
    pub particles_in_tray: usize,
    pub time_s: f64,
    pub success: bool,
    pub done: bool,
}

/// One episode of either task.
#[derive(Debug)]
pub enum Task {
    Place(PlaceTask),
    Pour(PourTask),
}

impl Task {
    pub fn reset(
        kind: TaskKind,
        config: &TasksConfig,
        embodiment: Embodiment,
        seed: u64,
    ) -> Result<Self, TaskConfigError> {
        Ok(match kind {
            TaskKind::Place => Self::Place(PlaceTask::reset(&config.place, embodiment, seed)?),
            TaskKind::Pour => Self::Pour(PourTask::reset(&config.pour, embodiment, seed)?),
        })
    }

    pub fn kind(&self) -> TaskKind {
        match self {
            Self::Place(_) => TaskKind::Place,
            Self::Pour(_) => TaskKind::Pour,
        }
    }

    pub fn effector(&self) -> &Effector {
        match self {
            Self::Place(t) => &t.effector,
            Self::Pour(t) => &t.effector,
        }
    }

    pub fn effector_mut(&mut self) -> &mut Effector {
        match self {
            Self::Place(t) => &mut t.effector,
            Self::Pour(t) => &mut t.effector,
        }
    }

    pub fn state(&self) -> TaskState {
        let tcp = self.effector().tcp_pose();
        match self {
            Self::Place(t) => {
                let s = t.state();
                TaskState {
                    tcp_target: s.tcp_target,
                    tcp,
                    theta: 0.0,
                    object: s.object,
                    held: s.held,
                    opening: t.finger_opening,
                    particles_in_tray: 0,
                    time_s: s.time_s,
                    success: s.success,
                    done: s.done,
                }
            }
            Self::Pour(t) => {
                let s = t.state();
                TaskState {
                    tcp_target: s.tcp_target,
                    tcp,
                    theta: s.theta,
                    object: s.cup,
                    held: true,
                    opening: t.config.finger_opening(),
                    particles_in_tray: s.particles_in_tray,
                    time_s: s.time_s,
                    success: s.success,
                    done: s.done,
                }
            }
        }
    }

    /// One 20 Hz control step. Each component is clamped to the task's bound; a wrong number
    /// of components is an error and leaves the task untouched.
    pub fn step(&mut self, action: &[f64]) -> Result<TaskState, ActionError> {
        let kind = self.kind();
        if action.len() != kind.action_dim() {
            return Err(ActionError {
                task: kind.name(),
                got: action.len(),
                expected: kind.action_dim(),
                names: kind.action_names().join(", "),
            });
        }
        match self {
            Self::Place(t) => {
                t.step([action[0], action[1], action[2]]);
            }
            Self::Pour(t) => {
                t.step([action[0], action[1], action[2], action[3]]);
            }
        }
        Ok(self.state())
    }

    /// Puts the effector (and the held object) at `tcp` instantly, e.g. for labelled images of
    /// wrist poses beyond the task's. Physics is not stepped.
    pub fn teleport(&mut self, tcp: Isometry3<f64>) {
        let opening = self.state().opening;
        self.effector_mut().teleport(tcp);
        let mut poses = Vec::new();
        self.effector().part_poses_into(opening, &mut poses);
        let actual = self.effector().tcp_pose();
        self.workcell_mut().teleport(&poses, &actual);
    }

    fn workcell_mut(&mut self) -> &mut crate::physics::Workcell {
        match self {
            Self::Place(t) => &mut t.workcell,
            Self::Pour(t) => &mut t.workcell,
        }
    }

    /// The scripted robot oracle's action for the current state.
    pub fn oracle_action(&self) -> Vec<f64> {
        match self {
            Self::Place(t) => place_oracle_action(&t.state(), &t.config).to_vec(),
            Self::Pour(t) => pour_oracle_action(&t.state(), &t.config).to_vec(),
        }
    }

    /// Largest |action component| per dimension.
    pub fn action_bounds(&self) -> Vec<f64> {
        match self {
            Self::Place(t) => vec![t.config.max_action_m; 3],
            Self::Pour(t) => {
                let m = t.config.max_action_m;
                vec![m, m, m, t.config.max_rotation_rad]
            }
        }
    }

    /// The fixed scenery as (role, shape, pose) for rendering.
    pub fn scenery(&self) -> Vec<(SceneryRole, ShapeKind, Isometry3<f64>)> {
        let (shape, pose) = crate::physics::table();
        let mut items = vec![(SceneryRole::Table, shape, pose)];
        match self {
            Self::Place(t) => {
                let c = &t.config;
                let [px, py] = c.platform_centre_m;
                let [hx, hy] = c.platform_half_extents_m;
                let h = c.platform_height_m;
                items.push((
                    SceneryRole::Fixture,
                    ShapeKind::Cuboid {
                        half_extents: [hx, hy, h / 2.0],
                    },
                    Isometry3::translation(px, py, h / 2.0),
                ));
                // The target area: a thin coloured patch on the platform (visual only).
                let s = c.target_half_size_m;
                items.push((
                    SceneryRole::Target,
                    ShapeKind::Cuboid {
                        half_extents: [s, s, 0.0005],
                    },
                    Isometry3::translation(px, py, h + 0.0005),
                ));
            }
            Self::Pour(t) => {
                for (i, (shape, pose)) in t.config.tray_shapes().into_iter().enumerate() {
                    // The first shape is the platform; the rest are the tray.
                    let role = if i == 0 {
                        SceneryRole::Fixture
                    } else {
                        SceneryRole::Target
                    };
                    items.push((role, shape, pose));
                }
            }
        }
        items
    }

    /// Shapes of the held object in its frame.
    pub fn object_shapes(&self) -> Vec<(ShapeKind, Isometry3<f64>)> {
        match self {
            Self::Place(t) => {
                let [x, y, z] = t.config.object_size_m;
                vec![(
                    ShapeKind::Cuboid {
                        half_extents: [x / 2.0, y / 2.0, z / 2.0],
                    },
                    Isometry3::identity(),
                )]
            }
            Self::Pour(t) => t.config.cup_shapes(),
        }
    }

    /// Particle centres and radius (pour), empty for place.
    pub fn particles(&self) -> (Vec<Point3<f64>>, f64) {
        match self {
            Self::Place(_) => (Vec::new(), 0.0),
            Self::Pour(t) => (
                t.workcell.particle_positions().map(Point3::from).collect(),
                t.config.particle_radius_m,
            ),
        }
    }
}

/// What a piece of fixed scenery is, for colouring and masks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneryRole {
    Table,
    /// The platform (place) or the tray's stand (pour).
    Fixture,
    /// The target area (place) or the tray (pour).
    Target,
}
