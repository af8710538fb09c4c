//! `lfc-router`: a Zenoh router for multi-host runs (the zenoh crate in router mode; no plugins,
//! no storage, no admin space). Nodes on other hosts connect to it as clients; with the
//! configuration written by `coordinator deploy-config` (`router.json5`) every link is mutual TLS
//! and the router enforces the deployment's access control. docs/deploy.md.
//!
//! ```text
//! lfc-router --zenoh-config DEPLOY/router.json5           # the deployment (mTLS + ACL)
//! lfc-router --listen tcp/0.0.0.0:7447                    # plain TCP, no access control
//! ```
//!
//! Prints `lfc-router ready <zid>` on stdout once listening, then runs until SIGINT /
//! SIGTERM.

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use zenoh::Config;

#[derive(Parser)]
#[command(
    name = "lfc-router",
    version,
    about = "Zenoh router of the LFC testbed"
)]
struct Cli {
    /// JSON5 zenoh configuration (its `mode` is forced to "router").
    #[arg(long = "zenoh-config", value_name = "FILE")]
    zenoh_config: Option<std::path::PathBuf>,
    /// Endpoint to listen on (repeatable; replaces the config's listen endpoints; default
    /// without --zenoh-config: tcp/0.0.0.0:7447).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Another router to connect to (repeatable).
    #[arg(long = "connect", value_name = "ENDPOINT")]
    connect: Vec<String>,
}

fn insert(config: &mut Config, key: &str, value: &str) -> anyhow::Result<()> {
    config
        .insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
}

fn config(cli: &Cli) -> anyhow::Result<Config> {
    let mut c = match &cli.zenoh_config {
        Some(path) => Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("reading {}: {e}", path.display()))?,
        None => {
            let mut c = Config::default();
            insert(&mut c, "scouting/multicast/enabled", "false")?;
            if cli.listen.is_empty() {
                insert(&mut c, "listen/endpoints", r#"["tcp/0.0.0.0:7447"]"#)?;
            }
            c
        }
    };
    insert(&mut c, "mode", "\"router\"")?;
    if !cli.listen.is_empty() {
        insert(
            &mut c,
            "listen/endpoints",
            &serde_json::to_string(&cli.listen)?,
        )?;
    }
    if !cli.connect.is_empty() {
        insert(
            &mut c,
            "connect/endpoints",
            &serde_json::to_string(&cli.connect)?,
        )?;
    }
    Ok(c)
}

/// One Zenoh I/O thread (as the coordinator's launcher gives the nodes): Zenoh 1.10's TLS link
/// is not safe with reads and writes of one link on two threads at once (docs/deploy.md).
const ZENOH_RUNTIME_ONE_IO_THREAD: &str =
    "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))";

fn main() -> ExitCode {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // Before any thread exists.
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_ONE_IO_THREAD);
    }
    transport::init_tracing("lfc_router");
    transport::install_signal_handlers();
    let cli = Cli::parse();
    let config = match config(&cli) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("lfc-router: {e:#}");
            return ExitCode::from(2);
        }
    };
    let session = match transport::open_session_with(config) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("lfc-router: opening the router: {e}");
            return ExitCode::from(1);
        }
    };
    println!("lfc-router ready {}", session.zid());
    while !transport::shutdown_requested() {
        std::thread::sleep(Duration::from_millis(100));
    }
    transport::close_session(session);
    ExitCode::SUCCESS
}
