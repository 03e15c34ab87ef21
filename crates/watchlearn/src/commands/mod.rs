//! One function per subcommand; each resolves config and runtime, then calls a library.

mod info;
mod smoke;

use watchlearn_nn::Runtime;

use crate::cli::{Cli, Command, ConfigAction};
use crate::config::Config;

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::effective(&cli.global)?;
    if let Command::Config {
        action: ConfigAction::Print,
    } = cli.command
    {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let runtime = Runtime::init(&config.runtime)?;
    tracing::debug!(?runtime, "runtime initialised");
    match cli.command {
        Command::Info { json } => info::run(&runtime, json),
        Command::Smoke => smoke::run(&config.smoke, &runtime, cli.global.quiet),
        Command::Config { .. } => unreachable!("handled above"),
    }
}
