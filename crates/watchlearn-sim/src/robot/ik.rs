//! Damped-least-squares inverse kinematics with a null-space posture term.
//!
//! Written here rather than taken from the `k` crate because control needs a solver that
//! *keeps partial progress*: `k` restores the start pose when it fails to converge, which froze
//! and then jerked a prototype arm by 2.9 rad. This one always returns the best configuration it
//! reached, within joint limits and with a bounded step per iteration.

use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Vector6};

use super::model::{ArmConfig, RobotModel};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Damping λ of (J Jᵀ + λ² I)⁻¹; larger is steadier near singularities, slower elsewhere.
    pub damping: f64,
    /// Converged when the position error is below this, metres…
    pub position_tolerance: f64,
    /// …and the orientation error below this, radians.
    pub orientation_tolerance: f64,
    /// Metres of position error one radian of orientation error counts as.
    pub orientation_weight: f64,
    /// Gain of the null-space pull towards the rest posture.
    pub posture_gain: f64,
    /// Largest change of any joint per iteration, radians.
    pub max_step: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            damping: 0.02,
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            orientation_weight: 0.3,
            posture_gain: 0.05,
            max_step: 0.2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub q: ArmConfig,
    pub position_error: f64,
    pub orientation_error: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Moves the arm's `link` towards `target` (world pose) from `q_start`, pulling redundant
/// motion towards `q_rest`. Never returns a configuration worse than `q_start`.
pub fn solve_ik(
    model: &RobotModel,
    link: usize,
    target: &Isometry3<f64>,
    q_start: &ArmConfig,
    q_rest: &ArmConfig,
    config: &IkConfig,
) -> IkSolution {
    let mut poses = Vec::with_capacity(model.links.len());
    let mut q = *q_start;
    model.clamp_to_limits(&mut q);
    let error_of = |q: &ArmConfig, poses: &mut Vec<Isometry3<f64>>| {
        model.link_poses_into(q, 0.0, poses);
        let pose = poses[link];
        let dp = target.translation.vector - pose.translation.vector;
        let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
        (dp, dr)
    };
    let score = |dp: f64, dr: f64| dp + config.orientation_weight * dr;
    let (mut dp, mut dr) = error_of(&q, &mut poses);
    let mut best = IkSolution {
        q,
        position_error: dp.norm(),
        orientation_error: dr.norm(),
        iterations: 0,
        converged: false,
    };
    let w = config.orientation_weight;
    for iteration in 1..=config.max_iterations {
        if dp.norm() < config.position_tolerance && dr.norm() < config.orientation_tolerance {
            best.converged = true;
            break;
        }
        let mut jac: SMatrix<f64, 6, 7> =
            SMatrix::from_iterator(model.jacobian(&q, link, &mut poses).iter().copied());
        for r in 3..6 {
            for c in 0..7 {
                jac[(r, c)] *= w;
            }
        }
        let error = Vector6::new(dp.x, dp.y, dp.z, w * dr.x, w * dr.y, w * dr.z);
        let jjt: Matrix6<f64> =
            jac * jac.transpose() + Matrix6::identity() * config.damping.powi(2);
        let Some(jjt_inv) = jjt.try_inverse() else {
            break;
        };
        let pinv = jac.transpose() * jjt_inv;
        let posture: SVector<f64, 7> =
            SVector::from_fn(|i, _| q_rest[i] - q[i]) * config.posture_gain;
        let null = SMatrix::<f64, 7, 7>::identity() - pinv * jac;
        let mut step = pinv * error + null * posture;
        let largest = step.amax();
        if largest > config.max_step {
            step *= config.max_step / largest;
        }
        for (qi, s) in q.iter_mut().zip(step.iter()) {
            *qi += s;
        }
        model.clamp_to_limits(&mut q);
        (dp, dr) = error_of(&q, &mut poses);
        if score(dp.norm(), dr.norm()) < score(best.position_error, best.orientation_error) {
            best = IkSolution {
                q,
                position_error: dp.norm(),
                orientation_error: dr.norm(),
                iterations: iteration,
                converged: false,
            };
        }
    }
    best.converged = best.position_error < config.position_tolerance
        && best.orientation_error < config.orientation_tolerance;
    best
}
