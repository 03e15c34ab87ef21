//! `watchlearn-pipeline`: the method as a library. It owns the config file, the stages
//! (recording, keypoint training and tracking, CycleGAN training/selection/application, BC,
//! SQIL/RAQ, evaluation), the stage cache, `run` (the whole method, resumable) and its report.
//! Callers — the command line, a service, tests — build a request, pass a [`Progress`] for
//! long work and get a typed result back.
//!
//! It must not touch a terminal: no argument parsing, no progress bars, no printing (logs go
//! through `tracing`, whose subscriber the caller chooses). Errors name files and config keys,
//! never command-line flags.

pub mod calibrate;
pub mod compare_runs;
pub mod config;
pub mod data;
pub mod demos;
pub mod export;
pub mod images;
pub mod import;
pub mod io;
pub mod keypoints;
pub mod modules;
pub mod online;
pub mod overlay;
pub mod pipeline;
pub mod plots;
pub mod policy;
pub mod progress;
pub mod report;
pub mod run_folder;
pub mod run_stages;
pub mod score;
pub mod segment;
pub mod side_by_side;
pub mod sim;
pub mod stages;
pub mod summary;
pub mod tables;
pub mod tracking;
pub mod translate;

pub use config::Config;
pub use progress::{NoProgress, Progress, ProgressBar};
