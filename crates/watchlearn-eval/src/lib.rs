//! Evaluation in the simulator (paper §4.4–4.6, Tables 3–5): policies roll out in vectorised
//! environments with batched inference, per start offset, and success rates come with 95 %
//! Wilson intervals, as JSON and as the paper's table layout in Markdown. The evaluation
//! protocol's seed blocks (`seeds`) say which seeds every random stream of a run draws from.
//!
//! Owns rollouts, the controller interface that policies are driven through, the tables, and
//! the binding of the simulator to the policy crate's `Environment` trait (for online
//! learners). Must not train anything or read files: the CLI loads policies, runs training
//! loops and writes the reports.

pub mod controllers;
pub mod online_env;
pub mod rollout;
pub mod seeds;
pub mod wilson;

pub use controllers::{
    BcController, BlindController, Controller, EnsembleController, OracleController,
    RerenderedRobot,
};
pub use online_env::{SacController, SimEnvironment, observation_frame};
pub use rollout::{CellResult, EvalError, evaluate, evaluate_observed, markdown_table};
pub use seeds::{SeedBlock, SeedError};
pub use wilson::wilson_interval;
