//! The watchlearn simulator: a Franka Panda workcell with place and pour tasks, RGB-D cameras,
//! a human demonstrator, and the `Env` API that policies are trained and judged in.
//!
//! Owns the robot model (URDF, FK, Jacobian, IK), physics (rapier), rendering, tasks and
//! demonstrators. Must not touch libtorch: everything learned lives in other crates, and this
//! crate's tests build and run without it.

pub mod arm;
pub mod board;
pub mod cameras;
mod convert;
pub mod demonstrator;
pub mod embodiment;
pub mod env;
pub mod physics;
pub mod place;
pub mod pour;
pub mod render;
pub mod robot;
pub mod scene;
pub mod task;

/// The geometry crate, re-exported so users of the simulator see the same types.
pub use watchlearn_geometry as geometry;
