//! End-effector control of the arm: each 20 Hz command moves the TCP target, damped-least-
//! squares IK finds the joints, joint motion is clamped to the velocity limits, and the arm
//! interpolates over the physics substeps. Shared by every task.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::physics::{PHYSICS_DT, SUBSTEPS};
use crate::robot::{ArmConfig, IkConfig, PANDA_READY, RobotModel, solve_ik};

pub const CONTROL_DT: f64 = SUBSTEPS as f64 * PHYSICS_DT;

#[derive(Debug, Clone)]
pub struct ArmController {
    pub model: RobotModel,
    pub tcp_link: usize,
    pub q: ArmConfig,
    /// Where the controller is taking the TCP (world frame).
    pub target: Isometry3<f64>,
    ik: IkConfig,
}

impl ArmController {
    /// An arm whose TCP starts at `start` (solved from the ready posture).
    pub fn new(start: Isometry3<f64>) -> Self {
        let model = RobotModel::panda();
        let tcp_link = model
            .link_index("panda_hand_tcp")
            .expect("Panda has a TCP frame");
        let ik = IkConfig::default();
        let q = solve_ik(
            &model,
            tcp_link,
            &start,
            &PANDA_READY,
            &PANDA_READY,
            &IkConfig {
                max_iterations: 500,
                ..ik
            },
        )
        .q;
        Self {
            model,
            tcp_link,
            q,
            target: start,
            ik,
        }
    }

    /// Hand pointing straight down, as in the ready posture.
    pub fn downward_orientation() -> UnitQuaternion<f64> {
        static DOWNWARD: std::sync::OnceLock<UnitQuaternion<f64>> = std::sync::OnceLock::new();
        *DOWNWARD.get_or_init(|| {
            let model = RobotModel::panda();
            model
                .link_pose(
                    &PANDA_READY,
                    model.link_index("panda_hand_tcp").expect("TCP"),
                )
                .rotation
        })
    }

    pub fn tcp_pose(&self) -> Isometry3<f64> {
        self.model.link_pose(&self.q, self.tcp_link)
    }

    /// Sets a new target and returns the joint configurations for the next `SUBSTEPS` physics
    /// substeps (the last one is the new `q`).
    pub fn command(&mut self, target: Isometry3<f64>) -> [ArmConfig; SUBSTEPS] {
        self.target = target;
        let velocity = self.model.arm_max_velocity();
        let max_step = velocity.iter().copied().fold(f64::INFINITY, f64::min) * CONTROL_DT;
        let solution = solve_ik(
            &self.model,
            self.tcp_link,
            &target,
            &self.q,
            &PANDA_READY,
            &IkConfig {
                max_iterations: 20,
                max_step,
                ..self.ik
            },
        );
        let q0 = self.q;
        let q1: ArmConfig = std::array::from_fn(|i| {
            let limit = velocity[i] * CONTROL_DT;
            q0[i] + (solution.q[i] - q0[i]).clamp(-limit, limit)
        });
        self.q = q1;
        std::array::from_fn(|s| {
            let t = (s + 1) as f64 / SUBSTEPS as f64;
            std::array::from_fn(|i| q0[i] + (q1[i] - q0[i]) * t)
        })
    }
}

/// Clamps each component of an action to ±`bound`; non-finite components become 0.
pub fn clamp_action<const N: usize>(action: [f64; N], bound: &[f64; N]) -> [f64; N] {
    std::array::from_fn(|i| {
        if action[i].is_finite() {
            action[i].clamp(-bound[i], bound[i])
        } else {
            0.0
        }
    })
}

/// Keeps a TCP target above the table.
pub fn keep_above_table(p: &mut Vector3<f64>) {
    p.z = p.z.max(0.02);
}

/// The start perturbation of Tables 3–4: U(±d, ±d, +d) for `offset_cm` = d, from `rng`.
pub fn start_offset(rng: &mut impl rand::Rng, offset_cm: f64) -> Vector3<f64> {
    let d = offset_cm / 100.0;
    if d > 0.0 {
        Vector3::new(
            rng.random_range(-d..=d),
            rng.random_range(-d..=d),
            rng.random_range(0.0..=d),
        )
    } else {
        Vector3::zeros()
    }
}
