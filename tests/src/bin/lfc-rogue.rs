//! `lfc-rogue`: an attacker for the access-control test (tests/tests/acl.rs; docs/deploy.md).
//!
//! Publishes valid-looking `GovernorCommand`s for one area, built with the proto crate (role
//! Controller, the area's number, `seq` far above anything the real controller reaches, a
//! distinguishable `mu_pu`, default 0.9), in two ways at once:
//!
//! - blind: at `--rate-hz`, for steps cycling through `0..--steps`;
//! - replying: it subscribes to the area's measurements and answers each at once (a racing
//!   controller), if it is allowed to see them.
//!
//! With `--zenoh-config` it uses a deployment node's configuration (e.g. a stolen
//! `controller-2.json5`: a valid certificate of another area) and switches that config's own
//! `access_control` off, as an attacker editing the file would. On SIGINT/SIGTERM or after
//! `--duration-s` it prints one JSON line with what it did: `{"puts":..,"replies":..,
//! "measurements_seen":..,"matched":..}` (`matched`: whether Zenoh ever reported a subscriber
//! for its command key). With `--query-clock` it also asks the coordinator's clock queryable
//! for the run's `Start` (as a restarted controller does) until it gets one, and reports
//! `"start_fetched"`.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use proto::keys::{self, RunId};
use proto::{GovernorCommand, Header, Measurement, MessageKind, Role};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(Parser)]
#[command(
    name = "lfc-rogue",
    about = "Rogue publisher of governor commands (tests only)"
)]
struct Cli {
    #[arg(long)]
    run_id: String,
    /// 1-based area to attack.
    #[arg(long, default_value_t = 1)]
    area: u16,
    #[arg(long, default_value_t = 0.9)]
    mu: f64,
    /// Blind command rate.
    #[arg(long, default_value_t = 2000.0)]
    rate_hz: f64,
    /// Blind commands cycle through steps 0..steps.
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    #[arg(long, default_value_t = 0.01)]
    step_s: f64,
    /// Stop after this long.
    #[arg(long, default_value_t = 120.0)]
    duration_s: f64,
    /// Do not answer measurements (blind flooding only).
    #[arg(long)]
    no_reply: bool,
    /// Also query the clock for the run's Start, every 300 ms until one arrives.
    #[arg(long)]
    query_clock: bool,
    /// Written once the session is open and the publisher and subscriber are declared (or the
    /// session was refused): the test starts the nodes after every rogue is in place.
    #[arg(long)]
    ready_file: Option<std::path::PathBuf>,
    #[command(flatten)]
    zenoh: transport::ZenohArgs,
}

fn main() {
    transport::init_tracing("lfc_rogue");
    transport::install_signal_handlers();
    let cli = Cli::parse();
    let run = RunId::new(cli.run_id.clone()).expect("run id");
    let mut config = transport::build_config(&cli.zenoh).expect("zenoh config");
    if cli.zenoh.zenoh_config.is_some() {
        // The attacker's own process: its copy of the config need not restrain it.
        config
            .insert_json5("access_control/enabled", "false")
            .expect("acl off");
    }
    let ready = |what: &str| {
        if let Some(path) = &cli.ready_file {
            std::fs::write(path, what).expect("ready file");
        }
    };
    let session = match transport::open_session_with(config) {
        Ok(s) => s,
        Err(e) => {
            ready("refused");
            // E.g. no client certificate: the router refused the TLS handshake.
            println!(
                "{}",
                serde_json::json!({"connected": false, "error": e.to_string(), "puts": 0,
                                   "replies": 0, "measurements_seen": 0, "matched": false})
            );
            return;
        }
    };
    let key = keys::command(&run, cli.area);
    let publisher = Arc::new(
        session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .expect("publisher"),
    );
    let seq = Arc::new(AtomicU64::new(1 << 40));
    let puts = Arc::new(AtomicU64::new(0));
    let replies = Arc::new(AtomicU64::new(0));
    let seen = Arc::new(AtomicU64::new(0));
    let matched = Arc::new(AtomicBool::new(false));
    let area = cli.area;
    let mu = cli.mu;
    let command = move |seq: u64, step: u64, step_s: f64, meas_seq: u64, wall: u64| {
        proto::encode(&GovernorCommand {
            header: Header::new(
                MessageKind::GovernorCommand,
                Role::Controller,
                area,
                seq,
                step,
                step as f64 * step_s,
            ),
            mu_pu: mu,
            measurement_step: step,
            measurement_seq: meas_seq,
            measurement_sent_wall_ns: wall,
        })
    };
    let _sub = if cli.no_reply {
        None
    } else {
        let (p, s, r, n) = (
            Arc::clone(&publisher),
            Arc::clone(&seq),
            Arc::clone(&replies),
            Arc::clone(&seen),
        );
        let step_s = cli.step_s;
        Some(
            session
                .declare_subscriber(keys::measurement(&run, cli.area))
                .callback(move |sample| {
                    n.fetch_add(1, Ordering::Relaxed);
                    if let Ok(m) = proto::decode::<Measurement>(&sample.payload().to_bytes()) {
                        let bytes = command(
                            s.fetch_add(1, Ordering::Relaxed),
                            m.header.step,
                            step_s,
                            m.header.seq,
                            m.sent_wall_ns,
                        );
                        if p.put(bytes).wait().is_ok() {
                            r.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                })
                .wait()
                .expect("subscriber"),
        )
    };
    ready("connected");
    let start_fetched = Arc::new(AtomicBool::new(false));
    let _querier = cli.query_clock.then(|| {
        let (session, fetched, key) = (
            session.clone(),
            Arc::clone(&start_fetched),
            keys::clock(&run),
        );
        let duration = Duration::from_secs_f64(cli.duration_s);
        std::thread::spawn(move || {
            let started = Instant::now();
            while !transport::shutdown_requested() && started.elapsed() < duration {
                let rc = transport::fetch_latest::<proto::RunControl>(
                    &session,
                    &key,
                    Duration::from_millis(300),
                );
                if rc.is_some_and(|rc| matches!(rc.command, proto::RunCommand::Start { .. })) {
                    fetched.store(true, Ordering::Relaxed);
                    return;
                }
                std::thread::sleep(Duration::from_millis(300));
            }
        })
    });
    let started = Instant::now();
    let period = Duration::from_secs_f64(1.0 / cli.rate_hz.max(1.0));
    let mut next = Instant::now();
    let mut step = 0u64;
    while !transport::shutdown_requested() && started.elapsed().as_secs_f64() < cli.duration_s {
        let bytes = command(
            seq.fetch_add(1, Ordering::Relaxed),
            step,
            cli.step_s,
            step,
            transport::wall_ns(),
        );
        if publisher.put(bytes).wait().is_ok() {
            puts.fetch_add(1, Ordering::Relaxed);
        }
        step = (step + 1) % cli.steps.max(1);
        if puts.load(Ordering::Relaxed).is_multiple_of(256)
            && publisher
                .matching_status()
                .wait()
                .map(|m| m.matching())
                .unwrap_or(false)
        {
            matched.store(true, Ordering::Relaxed);
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "connected": true,
            "puts": puts.load(Ordering::Relaxed),
            "replies": replies.load(Ordering::Relaxed),
            "measurements_seen": seen.load(Ordering::Relaxed),
            "matched": matched.load(Ordering::Relaxed),
            "start_fetched": start_fetched.load(Ordering::Relaxed),
            "wall_s": started.elapsed().as_secs_f64(),
        })
    );
    drop(_sub);
    let _ = session.close().wait();
}
