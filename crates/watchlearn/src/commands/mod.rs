//! One function per subcommand; each resolves what it needs (config, libtorch runtime), then
//! calls a library. Commands without learning never initialise libtorch or a device.

mod info;
mod robot;
mod smoke;

use watchlearn_nn::Runtime;

use crate::cli::{Cli, Command, ConfigAction, RobotAction};
use crate::config::Config;

pub fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::effective(&cli.global)?;
    let runtime = || -> anyhow::Result<Runtime> {
        let runtime = Runtime::init(&config.runtime)?;
        tracing::debug!(?runtime, "runtime initialised");
        Ok(runtime)
    };
    match cli.command {
        Command::Config {
            action: ConfigAction::Print,
        } => crate::output::print(&config.to_toml()),
        Command::Robot {
            action: RobotAction::Fk { joints },
        } => robot::fk(&joints),
        Command::Info { json } => info::run(&runtime()?, json),
        Command::Smoke => smoke::run(&config.smoke, &runtime()?, cli.global.quiet),
    }
}
