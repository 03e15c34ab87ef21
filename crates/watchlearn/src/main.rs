//! `watchlearn`: the command-line tool. Owns argument grammar, logging, progress bars,
//! printing and `bench`; every command maps its arguments to a `watchlearn_pipeline` request
//! and prints the result, so nothing here holds a stage of the method.

mod cli;
mod commands;
mod output;
mod progress;

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    init_logging(cli.global.verbosity());
    commands::exit_with_parent_if_asked();
    match commands::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if output::is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {}", output::error_line(&err));
            ExitCode::FAILURE
        }
    }
}

fn init_logging(level: tracing::Level) {
    let default = format!("warn,watchlearn={level}");
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .without_time()
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}
