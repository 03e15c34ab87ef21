//! Command-line grammar (clap derive). Global flags apply to every subcommand.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use watchlearn_nn::DeviceSpec;

#[derive(Debug, Parser)]
#[command(
    name = "watchlearn",
    version,
    about = "Learn robot tasks by watching a human demonstrate them"
)]
pub struct Cli {
    #[command(flatten)]
    pub global: GlobalArgs,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Compute device: auto, cpu, cuda or cuda:N (overrides [runtime] device).
    #[arg(long, global = true, value_name = "DEVICE")]
    pub device: Option<DeviceSpec>,
    /// libtorch intra-op threads; 0 = one per core (overrides [runtime] threads).
    #[arg(long, global = true, value_name = "N")]
    pub threads: Option<usize>,
    /// Root seed for everything random (overrides [runtime] seed).
    #[arg(long, global = true, value_name = "S")]
    pub seed: Option<u64>,
    /// TOML config file; unset sections and keys take their defaults.
    #[arg(long, global = true, value_name = "FILE", env = "WATCHLEARN_CONFIG")]
    pub config: Option<PathBuf>,
    /// More log output (-v debug, -vv trace).
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    pub verbose: u8,
    /// Less output: warnings and errors only, no progress bars.
    #[arg(short, long, global = true)]
    pub quiet: bool,
}

impl GlobalArgs {
    pub fn verbosity(&self) -> tracing::Level {
        match (self.quiet, self.verbose) {
            (true, _) => tracing::Level::WARN,
            (false, 0) => tracing::Level::INFO,
            (false, 1) => tracing::Level::DEBUG,
            (false, _) => tracing::Level::TRACE,
        }
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Versions of watchlearn and libtorch, CUDA availability and devices, threads.
    Info {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Check the learning stack end to end: train a small conv net on synthetic images.
    Smoke,
    /// The robot model: kinematics queries.
    Robot {
        #[command(subcommand)]
        action: RobotAction,
    },
    /// Inspect configuration.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
}

#[derive(Debug, Subcommand)]
pub enum ConfigAction {
    /// Print the effective config (defaults, then --config FILE, then flags) as TOML.
    Print,
}

#[derive(Debug, Subcommand)]
pub enum RobotAction {
    /// Forward kinematics: link8 (flange) and hand poses, base at the world origin, as JSON.
    Fk {
        /// JSON file: `[[q1, ..., q7], ...]`, radians.
        #[arg(long, value_name = "FILE")]
        joints: PathBuf,
    },
}
