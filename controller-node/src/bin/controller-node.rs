//! `controller-node --area I --config FILE [--zenoh-config FILE] [--connect E]... [--listen E]...`
//!
//! Runs one area's controller (see `controller_node::runtime`). `--area` is 1-based and must
//! equal the config file's 0-based `area` + 1.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use controller_node::runtime::{self, ControllerNodeConfig};
use transport::ZenohArgs;

#[derive(Parser, Debug)]
#[command(name = "controller-node", about = "LFC controller node for one area")]
struct Cli {
    /// Area number, 1-based (as on the wire).
    #[arg(long)]
    area: usize,
    /// JSON node configuration written by the coordinator.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    transport::init_tracing("controller_node");
    transport::install_signal_handlers();
    let config = match ControllerNodeConfig::from_file(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("controller-node: {e:#}");
            return ExitCode::from(1);
        }
    };
    if cli.area != config.area + 1 {
        eprintln!(
            "controller-node: --area {} does not match the config file {} (area index {} = area {})",
            cli.area,
            cli.config.display(),
            config.area,
            config.area + 1
        );
        return ExitCode::from(1);
    }
    match runtime::run(&config, &cli.zenoh) {
        Ok(outcome) => {
            let code = outcome.exit_code();
            if code != 0 {
                eprintln!("controller-node area {}: {outcome:?}", cli.area);
            }
            ExitCode::from(code as u8)
        }
        Err(e) => {
            eprintln!("controller-node area {}: {e:#}", cli.area);
            ExitCode::from(1)
        }
    }
}
