//! `plant-node --area I --config FILE [--zenoh-config FILE] [--connect E]... [--listen E]...`
//!
//! Runs one area's plant emulator (see `plant_node::runtime`). `--area` is 1-based and must
//! equal the config file's 0-based `area_index` + 1.

use std::process::ExitCode;

use clap::Parser;
use plant_node::runtime::{self, PlantNodeConfig};

#[derive(Parser, Debug)]
#[command(name = "plant-node", about = "LFC plant emulator node for one area")]
struct Cli {
    #[command(flatten)]
    node: transport::NodeArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    transport::node_main(
        "plant-node",
        "plant_node",
        &cli.node,
        PlantNodeConfig::from_file,
        |c| c.area,
        |c| c.scheduling,
        runtime::run,
        |o| o.exit_code(),
    )
}
