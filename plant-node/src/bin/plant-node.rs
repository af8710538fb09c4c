//! `plant-node --area I --config FILE [--zenoh-config FILE] [--connect E]... [--listen E]...`
//!
//! Runs one area's plant emulator (see `plant_node::runtime`). `--area` is 1-based and must
//! equal the config file's 0-based `area` + 1.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use plant_node::runtime::{self, PlantNodeConfig};
use transport::ZenohArgs;

#[derive(Parser, Debug)]
#[command(name = "plant-node", about = "LFC plant emulator node for one area")]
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
    transport::init_tracing("plant_node");
    transport::install_signal_handlers();
    let config = match PlantNodeConfig::from_file(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("plant-node: {e:#}");
            return ExitCode::from(1);
        }
    };
    if cli.area != config.area + 1 {
        eprintln!(
            "plant-node: --area {} does not match the config file {} (area index {} = area {})",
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
                eprintln!("plant-node area {}: {outcome:?}", cli.area);
            }
            ExitCode::from(code as u8)
        }
        Err(e) => {
            eprintln!("plant-node area {}: {e:#}", cli.area);
            ExitCode::from(1)
        }
    }
}
