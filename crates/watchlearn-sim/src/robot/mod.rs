//! The robot: its description (URDF → [`RobotModel`]), forward kinematics and Jacobians of
//! every link, and the damped-least-squares inverse kinematics used for end-effector control.

pub mod ik;
pub mod model;

pub use ik::{IkConfig, IkSolution, solve_ik};
pub use model::{ArmConfig, JointKind, RobotError, RobotModel, ShapeKind, VisualShape};

/// Panda "ready" posture (Franka's default start): elbow up, hand pointing down.
pub const PANDA_READY: ArmConfig = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];
