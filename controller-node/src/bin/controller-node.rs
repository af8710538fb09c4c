//! `controller-node --area I --config FILE [--zenoh-config FILE] [--connect E]... [--listen E]...`
//!
//! Runs one area's controller (see `controller_node::runtime`). `--area` is 1-based and must
//! equal the config file's 0-based `area_index` + 1.

use std::process::ExitCode;

use clap::Parser;
use controller_node::runtime::{self, ControllerNodeConfig};

#[derive(Parser, Debug)]
#[command(name = "controller-node", about = "LFC controller node for one area")]
struct Cli {
    #[command(flatten)]
    node: transport::NodeArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    transport::node_main(
        "controller-node",
        "controller_node",
        &cli.node,
        ControllerNodeConfig::from_file,
        |c| c.area,
        |c| c.scheduling,
        runtime::run,
        |o| o.exit_code(),
    )
}
