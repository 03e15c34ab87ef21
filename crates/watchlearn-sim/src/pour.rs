//! The pouring task (paper §4, "pouring things"): the gripper holds a cup of particles and
//! must pour at least 80 % of them into a tray on a raised platform. Action: Δ(x, y, z) of the
//! end effector and Δθ, the rotation of the gripper about its (horizontal) approach axis that
//! tilts the cup — the angle the front camera sees between thumb and index finger.
//!
//! A particle counts as poured only once it has come out of the cup (over the rim or outside
//! the wall, in the cup's own frame): the held cup is kinematic and passes through the tray,
//! so without that rule lowering an upright cup into the tray "poured" (issue 17).

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::arm::{ArmController, CONTROL_DT, clamp_action, keep_above_table, start_offset};
use crate::embodiment::{Effector, Embodiment, HumanAppearance};
use crate::physics::{HeldObjectSpec, ParticleSpec, Workcell, table};
use crate::place::TaskConfigError;
use crate::robot::ShapeKind;

/// The `[pour]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PourTaskConfig {
    pub cup_inner_radius_m: f64,
    pub cup_height_m: f64,
    pub cup_wall_m: f64,
    pub cup_mass_kg: f64,
    pub particle_count: usize,
    pub particle_radius_m: f64,
    pub particle_mass_kg: f64,
    /// Start of the TCP (cup centre), world frame, metres.
    pub start_m: [f64; 3],
    /// Tray: centre (x, y) and inner half extents (x, y), wall height, metres.
    pub tray_centre_m: [f64; 2],
    pub tray_inner_half_extents_m: [f64; 2],
    pub tray_wall_height_m: f64,
    /// Height of the platform the tray stands on, metres.
    pub platform_height_m: f64,
    /// Largest |Δ| per axis per control step, metres, and |Δθ| per step, radians.
    pub max_action_m: f64,
    pub max_rotation_rad: f64,
    /// Fraction of particles that must end in the tray.
    pub success_fraction: f64,
    pub time_limit_s: f64,
    /// Start perturbation d: U(±d, ±d, +d), centimetres.
    pub offset_cm: f64,
}

impl Default for PourTaskConfig {
    fn default() -> Self {
        Self {
            cup_inner_radius_m: 0.03,
            cup_height_m: 0.10,
            cup_wall_m: 0.004,
            cup_mass_kg: 0.1,
            particle_count: 30,
            particle_radius_m: 0.008,
            particle_mass_kg: 0.002,
            start_m: [0.45, -0.12, 0.32],
            tray_centre_m: [0.45, 0.12],
            tray_inner_half_extents_m: [0.10, 0.08],
            tray_wall_height_m: 0.04,
            platform_height_m: 0.08,
            max_action_m: 0.02,
            max_rotation_rad: 0.15,
            success_fraction: 0.8,
            time_limit_s: 12.0,
            offset_cm: 0.0,
        }
    }
}

fn is_positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

impl PourTaskConfig {
    pub fn validate(&self) -> Result<(), TaskConfigError> {
        let invalid = |field, value: f64, reason| {
            Err(TaskConfigError::Invalid {
                task: "pour",
                field,
                value: value.to_string(),
                reason,
            })
        };
        for (field, value) in [
            ("cup_inner_radius_m", self.cup_inner_radius_m),
            ("cup_height_m", self.cup_height_m),
            ("cup_wall_m", self.cup_wall_m),
            ("cup_mass_kg", self.cup_mass_kg),
            ("particle_radius_m", self.particle_radius_m),
            ("particle_mass_kg", self.particle_mass_kg),
            ("tray_wall_height_m", self.tray_wall_height_m),
            ("platform_height_m", self.platform_height_m),
            ("max_action_m", self.max_action_m),
            ("max_rotation_rad", self.max_rotation_rad),
            ("time_limit_s", self.time_limit_s),
        ] {
            if !is_positive(value) {
                return invalid(field, value, "must be positive");
            }
        }
        if self.cup_wall_m > 0.02 {
            return invalid(
                "cup_wall_m",
                self.cup_wall_m,
                "the fingers pinch the wall: at most 0.02 m",
            );
        }
        if self.particle_radius_m * 2.0 >= self.cup_inner_radius_m {
            return invalid(
                "particle_radius_m",
                self.particle_radius_m,
                "particles must fit two across the cup",
            );
        }
        if self.particle_count == 0 || self.particle_count > self.cup_capacity() {
            return invalid(
                "particle_count",
                self.particle_count as f64,
                "must be between 1 and what the cup holds",
            );
        }
        if !(self.success_fraction > 0.0 && self.success_fraction <= 1.0) {
            return invalid(
                "success_fraction",
                self.success_fraction,
                "must be in (0, 1]",
            );
        }
        if !(self.offset_cm >= 0.0 && self.offset_cm <= 10.0) {
            return invalid("offset_cm", self.offset_cm, "must be in [0, 10] cm");
        }
        Ok(())
    }

    /// Particles per layer on a ring, and layers that fit under the rim.
    fn layout(&self) -> (usize, f64, usize) {
        let r = self.particle_radius_m;
        let ring = self.cup_inner_radius_m - r - 0.001;
        // Neighbours on the ring must not touch: chord 2·ring·sin(π/n) ≥ 2r.
        let per_layer = ((PI / (r / ring).min(1.0).asin()).floor() as usize).clamp(1, 12);
        let layers =
            ((self.cup_height_m - self.cup_wall_m - 0.01) / (2.0 * r + 0.001)).floor() as usize;
        (per_layer, ring, layers)
    }

    fn cup_capacity(&self) -> usize {
        let (per_layer, _, layers) = self.layout();
        per_layer * layers
    }

    /// Particle start positions in the cup frame (cup centre at the origin, axis along +z).
    fn particle_positions(&self) -> Vec<Vector3<f64>> {
        let (per_layer, ring, _) = self.layout();
        let r = self.particle_radius_m;
        let bottom = -self.cup_height_m / 2.0 + self.cup_wall_m;
        (0..self.particle_count)
            .map(|i| {
                let (layer, k) = (i / per_layer, i % per_layer);
                // Alternate layers are rotated half a step so they nest.
                let a = 2.0 * PI * (k as f64 + 0.5 * (layer % 2) as f64) / per_layer as f64;
                Vector3::new(
                    ring * a.cos(),
                    ring * a.sin(),
                    bottom + r + 0.001 + layer as f64 * (2.0 * r + 0.001),
                )
            })
            .collect()
    }

    /// Half-opening of the fingers that pinch the cup wall.
    pub fn finger_opening(&self) -> f64 {
        self.cup_wall_m / 2.0
    }

    /// Cup shapes in the cup frame: a base disc and a ring of wall slabs.
    pub fn cup_shapes(&self) -> Vec<(ShapeKind, Isometry3<f64>)> {
        let (ri, w, h) = (self.cup_inner_radius_m, self.cup_wall_m, self.cup_height_m);
        let mut shapes = vec![(
            ShapeKind::Cylinder {
                radius: ri + w,
                half_length: w / 2.0,
            },
            Isometry3::translation(0.0, 0.0, -h / 2.0 + w / 2.0),
        )];
        let slabs = 16;
        let half_width = (ri + w) * (PI / slabs as f64).tan();
        for i in 0..slabs {
            let a = 2.0 * PI * i as f64 / slabs as f64;
            let centre = Vector3::new((ri + w / 2.0) * a.cos(), (ri + w / 2.0) * a.sin(), 0.0);
            shapes.push((
                ShapeKind::Cuboid {
                    half_extents: [w / 2.0, half_width, h / 2.0],
                },
                Isometry3::from_parts(
                    Translation3::from(centre),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a),
                ),
            ));
        }
        shapes
    }

    /// The tray's top surface height and its shapes (floor and four walls) in the world.
    pub fn tray_shapes(&self) -> Vec<(ShapeKind, Isometry3<f64>)> {
        let [cx, cy] = self.tray_centre_m;
        let [hx, hy] = self.tray_inner_half_extents_m;
        let (t, wall, base) = (0.005, self.tray_wall_height_m, self.platform_height_m);
        let floor = base + t / 2.0;
        let wz = base + t + wall / 2.0;
        vec![
            (
                ShapeKind::Cuboid {
                    half_extents: [hx + t, hy + t, base / 2.0],
                },
                Isometry3::translation(cx, cy, base / 2.0),
            ),
            (
                ShapeKind::Cuboid {
                    half_extents: [hx + t, hy + t, t / 2.0],
                },
                Isometry3::translation(cx, cy, floor),
            ),
            (
                ShapeKind::Cuboid {
                    half_extents: [t / 2.0, hy + t, wall / 2.0],
                },
                Isometry3::translation(cx - hx - t / 2.0, cy, wz),
            ),
            (
                ShapeKind::Cuboid {
                    half_extents: [t / 2.0, hy + t, wall / 2.0],
                },
                Isometry3::translation(cx + hx + t / 2.0, cy, wz),
            ),
            (
                ShapeKind::Cuboid {
                    half_extents: [hx + t, t / 2.0, wall / 2.0],
                },
                Isometry3::translation(cx, cy - hy - t / 2.0, wz),
            ),
            (
                ShapeKind::Cuboid {
                    half_extents: [hx + t, t / 2.0, wall / 2.0],
                },
                Isometry3::translation(cx, cy + hy + t / 2.0, wz),
            ),
        ]
    }

    /// Whether a particle centre (world) is out of the cup posed at `cup` (the cup frame:
    /// axis +z, centre at mid-height): above the rim's plane or beyond the outer wall. A
    /// particle pushed out through the base by a kinematic cup sunk into something stays "in".
    pub fn outside_cup(&self, cup: &Isometry3<f64>, p: &Vector3<f64>) -> bool {
        let local = cup.inverse_transform_point(&nalgebra::Point3::from(*p));
        let radial = local.x.hypot(local.y);
        local.z > self.cup_height_m / 2.0 || radial > self.cup_inner_radius_m + self.cup_wall_m
    }

    /// Whether a particle centre lies inside the tray.
    pub fn in_tray(&self, p: &Vector3<f64>) -> bool {
        let [cx, cy] = self.tray_centre_m;
        let [hx, hy] = self.tray_inner_half_extents_m;
        let floor = self.platform_height_m + 0.005;
        (p.x - cx).abs() <= hx
            && (p.y - cy).abs() <= hy
            && p.z >= floor
            && p.z <= floor + self.tray_wall_height_m + 0.02
    }
}

/// Hand orientation for pouring: the ready posture's downward hand, rolled by θ about the world
/// x axis (the front camera's optical axis, so the camera sees θ as the thumb–index angle).
/// From the ready posture the arm reaches ±2 rad of roll (joints 5 and 7 share it); turning
/// about y instead runs joint 6 into its limits beyond ±1 rad.
pub fn pour_orientation(theta: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), theta)
        * ArmController::downward_orientation()
}

/// Cup frame (axis +z, centre at mid-height) in the TCP frame: the fingers pinch the cup wall
/// 1.5 cm below the rim, one finger inside the cup, one outside; the TCP's z points down.
pub fn cup_in_tcp(config: &PourTaskConfig) -> Isometry3<f64> {
    let wall_centre = config.cup_inner_radius_m + config.cup_wall_m / 2.0;
    Isometry3::from_parts(
        Translation3::new(0.0, -wall_centre, config.cup_height_m / 2.0 - 0.015),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    )
}

#[derive(Debug, Clone, PartialEq)]
pub struct PourState {
    pub tcp_target: Vector3<f64>,
    pub theta: f64,
    pub tcp: Vector3<f64>,
    pub cup: Isometry3<f64>,
    pub particles_in_tray: usize,
    pub particle_count: usize,
    pub time_s: f64,
    pub success: bool,
    pub done: bool,
}

#[derive(Debug)]
pub struct PourTask {
    pub config: PourTaskConfig,
    pub effector: Effector,
    pub workcell: Workcell,
    poses: Vec<Isometry3<f64>>,
    theta: f64,
    steps: usize,
    success: bool,
    /// Per particle: has it been out of the cup at any control step so far?
    left_cup: Vec<bool>,
}

/// How far the oracle rolls the wrist to pour (about 130°).
const POUR_ANGLE_RAD: f64 = -2.3;

/// Amplitude of the oracle's rocking while it pours, radians.
const SHAKE_RAD: f64 = 0.35;

/// Particles slower than this count as settled, m/s.
const SETTLED_M_S: f64 = 0.05;

impl PourTask {
    pub fn reset(
        config: &PourTaskConfig,
        embodiment: Embodiment,
        seed: u64,
    ) -> Result<Self, TaskConfigError> {
        config.validate()?;
        let mut rng = StdRng::seed_from_u64(seed);
        let start = Vector3::from(config.start_m) + start_offset(&mut rng, config.offset_cm);
        let effector = Effector::new(
            embodiment,
            Isometry3::from_parts(Translation3::from(start), pour_orientation(0.0)),
            HumanAppearance::default(),
        );
        let mut scenery = vec![table()];
        scenery.extend(config.tray_shapes());
        let cup = HeldObjectSpec {
            shapes: config.cup_shapes(),
            mass_kg: config.cup_mass_kg,
            friction: 0.5,
            grasp: cup_in_tcp(config),
            release_on_contact: false,
        };
        // Particles start in the cup where the arm actually is (IK may be a hair off target).
        let cup_pose = effector.tcp_pose() * cup_in_tcp(config);
        let particles = ParticleSpec {
            radius_m: config.particle_radius_m,
            mass_kg: config.particle_mass_kg,
            positions: config
                .particle_positions()
                .iter()
                .map(|p| (cup_pose * nalgebra::Point3::from(*p)).coords)
                .collect(),
        };
        let (workcell, poses) =
            effector.workcell(config.finger_opening(), &scenery, &cup, Some(&particles));
        Ok(Self {
            config: config.clone(),
            effector,
            workcell,
            poses,
            theta: 0.0,
            steps: 0,
            success: false,
            left_cup: vec![false; config.particle_count],
        })
    }

    pub fn time_s(&self) -> f64 {
        self.steps as f64 * CONTROL_DT
    }

    pub fn state(&self) -> PourState {
        let time_s = self.time_s();
        PourState {
            tcp_target: self.effector.target().translation.vector,
            theta: self.theta,
            tcp: self.effector.tcp_pose().translation.vector,
            cup: self.workcell.object_pose(),
            particles_in_tray: self.poured(),
            particle_count: self.config.particle_count,
            time_s,
            success: self.success,
            done: self.success || time_s >= self.config.time_limit_s,
        }
    }

    /// One 20 Hz control step with action (Δx, Δy, Δz, Δθ), each clamped to its bound.
    pub fn step(&mut self, action: [f64; 4]) -> PourState {
        let (m, r) = (self.config.max_action_m, self.config.max_rotation_rad);
        let [dx, dy, dz, dtheta] = clamp_action(action, &[m, m, m, r]);
        let mut position = self.effector.target().translation.vector + Vector3::new(dx, dy, dz);
        keep_above_table(&mut position);
        // The wrist turns at most ±π/2 either way from upright.
        self.theta = (self.theta + dtheta).clamp(-PI * 0.75, PI * 0.75);
        let target =
            Isometry3::from_parts(Translation3::from(position), pour_orientation(self.theta));
        let workcell = &mut self.workcell;
        self.effector.command(
            target,
            self.config.finger_opening(),
            &mut self.poses,
            |poses, tcp| workcell.substep(poses, tcp),
        );
        self.steps += 1;
        let cup = self.workcell.object_pose();
        for (left, p) in self
            .left_cup
            .iter_mut()
            .zip(self.workcell.particle_positions())
        {
            *left |= self.config.outside_cup(&cup, &p);
        }
        if !self.success {
            let inside = self.poured();
            let needed =
                (self.config.success_fraction * self.config.particle_count as f64).ceil() as usize;
            self.success = inside >= needed && self.workcell.max_particle_speed() < SETTLED_M_S;
        }
        self.state()
    }

    /// Particles in the tray that got there by leaving the cup.
    fn poured(&self) -> usize {
        self.workcell
            .particle_positions()
            .zip(&self.left_cup)
            .filter(|(p, left)| **left && self.config.in_tray(p))
            .count()
    }
}

/// The scripted robot oracle: bring the gripper over the tray, then roll the wrist to
/// `POUR_ANGLE_RAD` and rock it by `SHAKE_RAD` every half second, as people shake a cup:
/// particles that jam against the inner finger otherwise stay in the cup. Rolling about the
/// pinched wall swings the cup's mouth under the gripper, so the gripper (not the cup) is what
/// goes over the tray's centre.
pub fn pour_oracle_action(state: &PourState, config: &PourTaskConfig) -> [f64; 4] {
    let [tx, ty] = config.tray_centre_m;
    let pour_at = Vector3::new(
        tx,
        ty,
        config.platform_height_m + config.tray_wall_height_m + config.cup_height_m * 1.1,
    );
    let d = if state.theta.abs() < 1e-9 {
        pour_at - state.tcp_target
    } else {
        Vector3::zeros()
    };
    let pouring = d.norm() < 0.005 || state.theta.abs() > 1e-9;
    let theta_goal = if !pouring {
        0.0
    } else if (state.time_s * 2.0).floor() as i64 % 2 == 0 {
        POUR_ANGLE_RAD
    } else {
        POUR_ANGLE_RAD + SHAKE_RAD
    };
    [d.x, d.y, d.z, theta_goal - state.theta]
}
