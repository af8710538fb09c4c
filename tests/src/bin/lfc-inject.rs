//! `lfc-inject`: fault injector for the fault tests (tests/tests/faults.rs).
//!
//! Publishes, round robin over every data and control key of a run (`area/<i>/meas`, `cmd`,
//! `freq`, `disturbance/<i>`, `clock`, `status/plant/<i>`, `status/controller/<i>`), payloads that
//! must all be counted and dropped by their receivers: random bytes, truncated valid messages,
//! another wire version, NaN and infinite values, out-of-range values, headers that do not
//! match their key. Nothing it sends is a valid message.
//!
//! `--pose-as-controller AREA` also stands in for that area's controller (liveliness token and
//! `Ready`/`Running` statuses, as an external controller would), answering each measurement with a
//! command whose header is valid but whose mu is NaN, infinite or out of range: the plant must
//! refuse every one and fall back to mu = 0 after its command timeout.
//!
//! Ends after `--duration-s` or on SIGINT/SIGTERM and prints one JSON line with its counts.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::Parser;
use proto::keys::{self, RunId};
use proto::{
    DisturbanceBlock, DisturbanceSample, FrequencyShare, GovernorCommand, Header, Measurement,
    MeasurementBlock, MessageKind, NodeCounters, NodeState, NodeStatus, Role, RunCommand,
    RunControl,
};
use zenoh::Wait;

#[derive(Parser)]
#[command(
    name = "lfc-inject",
    about = "Publishes malformed messages on every key (tests only)"
)]
struct Cli {
    #[arg(long)]
    run_id: String,
    #[arg(long, default_value_t = 4)]
    areas: u16,
    /// Malformed messages per second, over all keys.
    #[arg(long, default_value_t = 500.0)]
    rate_hz: f64,
    #[arg(long, default_value_t = 60.0)]
    duration_s: f64,
    /// Stand in for this area's controller, answering with invalid commands only.
    #[arg(long)]
    pose_as_controller: Option<u16>,
    #[command(flatten)]
    zenoh: transport::ZenohArgs,
}

fn header(kind: MessageKind, role: Role, area: u16, seq: u64, step: u64) -> Header {
    Header::new(kind, role, area, seq, step, step as f64 * 0.01)
}

/// A deterministic byte generator (no dependency on rand).
struct Bytes(u64);

impl Bytes {
    fn next(&mut self) -> u64 {
        self.0 = transport::channel::splitmix64(self.0);
        self.0
    }
    fn vec(&mut self, max: usize) -> Vec<u8> {
        let n = (self.next() as usize) % max;
        (0..n).map(|_| self.next() as u8).collect()
    }
}

/// A recording block of two measurements of `area` whose states are all `value`.
fn record_block(area: u16, seq: u64, step: u64, value: f64) -> MeasurementBlock {
    let meas = |k: u64| Measurement {
        header: header(
            MessageKind::Measurement,
            Role::Plant,
            area,
            seq + k,
            step + k,
        ),
        state: [value; 7],
        sent_wall_ns: 0,
        applied_command_pu: value,
        command_status: Default::default(),
    };
    MeasurementBlock {
        header: header(MessageKind::MeasurementBlock, Role::Plant, area, seq, step),
        measurements: vec![meas(0), meas(1)],
    }
}

/// The `variant`-th bad payload for `key` of `kind` in `area`.
fn bad_payload(kind: &str, area: u16, variant: u64, seq: u64, rng: &mut Bytes) -> Vec<u8> {
    let step = seq % 1000;
    let valid: Vec<u8> = match kind {
        "meas" => proto::encode(&Measurement {
            header: header(MessageKind::Measurement, Role::Plant, area, seq, step),
            state: [0.0; 7],
            sent_wall_ns: 0,
            applied_command_pu: 0.0,
            command_status: Default::default(),
        }),
        "cmd" => proto::encode(&GovernorCommand {
            header: header(
                MessageKind::GovernorCommand,
                Role::Controller,
                area,
                seq,
                step,
            ),
            mu_pu: 0.0,
            measurement_step: step,
            measurement_seq: seq,
            measurement_sent_wall_ns: 0,
        }),
        "freq" => proto::encode(&FrequencyShare {
            header: header(MessageKind::FrequencyShare, Role::Plant, area, seq, step),
            frequency_pu: 0.0,
            angle_pu_s: 0.0,
        }),
        "disturbance" => proto::encode(&DisturbanceBlock {
            header: header(
                MessageKind::DisturbanceBlock,
                Role::Coordinator,
                area,
                seq,
                0,
            ),
            first_step: 0,
            samples: vec![DisturbanceSample::default(); 4],
        }),
        "record" => proto::encode(&record_block(area, seq, step, 0.0)),
        "clock" => proto::encode(&RunControl {
            header: header(MessageKind::RunControl, Role::Coordinator, 0, seq, 0),
            command: RunCommand::Start {
                end_step: 10,
                step_s: 0.01,
                speed_factor: 0.0,
            },
        }),
        _ => proto::encode(&NodeStatus {
            header: header(MessageKind::NodeStatus, Role::Plant, area, seq, step),
            state: NodeState::Failed,
            counters: NodeCounters::default(),
            process: Default::default(),
        }),
    };
    match variant % 6 {
        // Random bytes.
        0 => rng.vec(96),
        // Truncated.
        1 => valid[..valid.len() / 2].to_vec(),
        // Another wire version (the version is the first postcard varint).
        2 => {
            let mut v = valid.clone();
            v[0] = 1;
            v
        }
        // Trailing garbage.
        3 => {
            let mut v = valid.clone();
            v.extend_from_slice(&[0xff, 0x00, 0x13]);
            v
        }
        // NaN / infinite / out-of-range values in an otherwise valid message.
        4 | 5 => {
            let bad = if variant % 6 == 4 {
                f64::NAN
            } else {
                f64::INFINITY
            };
            match kind {
                "meas" => proto::encode(&Measurement {
                    header: header(MessageKind::Measurement, Role::Plant, area, seq, step),
                    state: [bad; 7],
                    sent_wall_ns: 0,
                    applied_command_pu: bad,
                    command_status: Default::default(),
                }),
                "cmd" => proto::encode(&GovernorCommand {
                    header: header(
                        MessageKind::GovernorCommand,
                        Role::Controller,
                        area,
                        seq,
                        step,
                    ),
                    mu_pu: if variant % 12 == 5 { 1e9 } else { bad },
                    measurement_step: step,
                    measurement_seq: seq,
                    measurement_sent_wall_ns: 0,
                }),
                "freq" => proto::encode(&FrequencyShare {
                    header: header(MessageKind::FrequencyShare, Role::Plant, area, seq, step),
                    frequency_pu: bad,
                    angle_pu_s: bad,
                }),
                "disturbance" => proto::encode(&DisturbanceBlock {
                    header: header(
                        MessageKind::DisturbanceBlock,
                        Role::Coordinator,
                        area,
                        seq,
                        0,
                    ),
                    first_step: 0,
                    samples: vec![
                        DisturbanceSample {
                            load_pu: bad,
                            pv_input_pu: bad,
                            wind_input_pu: bad,
                        };
                        4
                    ],
                }),
                "record" => proto::encode(&record_block(area, seq, step, bad)),
                "clock" => proto::encode(&RunControl {
                    header: header(MessageKind::RunControl, Role::Coordinator, 0, seq, 0),
                    command: RunCommand::Start {
                        end_step: 10,
                        step_s: bad,
                        speed_factor: bad,
                    },
                }),
                // A header that does not match its key (a plant status claiming area 999).
                _ => proto::encode(&NodeStatus {
                    header: header(MessageKind::NodeStatus, Role::Plant, 999, seq, step),
                    state: NodeState::Failed,
                    counters: NodeCounters {
                        latency_p50_s: bad,
                        ..Default::default()
                    },
                    process: Default::default(),
                }),
            }
        }
        _ => unreachable!(),
    }
}

fn main() {
    transport::init_tracing("lfc_inject");
    transport::install_signal_handlers();
    let cli = Cli::parse();
    if let Err(e) = run(&cli) {
        eprintln!("lfc-inject: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let run = RunId::new(cli.run_id.clone()).map_err(|e| anyhow::anyhow!("run id: {e}"))?;
    let session = transport::open_session(&cli.zenoh)?;
    let mut targets: Vec<(String, &'static str, u16)> = Vec::new();
    for area in 1..=cli.areas {
        targets.push((keys::measurement(&run, area), "meas", area));
        targets.push((keys::command(&run, area), "cmd", area));
        targets.push((keys::frequency(&run, area), "freq", area));
        targets.push((keys::disturbance(&run, area), "disturbance", area));
        targets.push((keys::record(&run, area), "record", area));
        targets.push((keys::status(&run, Role::Plant, area), "status", area));
        targets.push((keys::status(&run, Role::Controller, area), "status", area));
    }
    targets.push((keys::clock(&run), "clock", 0));
    let puts = Arc::new(AtomicU64::new(0));
    let answers = Arc::new(AtomicU64::new(0));

    // Standing in for a controller: token, statuses, invalid answers to every measurement.
    let mut _token = None;
    let mut _answer_sub = None;
    let mut status_pub = None;
    if let Some(area) = cli.pose_as_controller {
        _token = Some(transport::declare_token(
            &session,
            &keys::alive(&run, Role::Controller, area),
        )?);
        status_pub = Some(
            session
                .declare_publisher(keys::status(&run, Role::Controller, area))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
        let cmd_pub = session
            .declare_publisher(keys::command(&run, area))
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let answers = answers.clone();
        let seq = AtomicU64::new(transport::wall_ns() / 1000);
        _answer_sub = Some(
            session
                .declare_subscriber(keys::measurement(&run, area))
                .callback(move |sample| {
                    let Ok(m) = proto::decode::<Measurement>(&sample.payload().to_bytes()) else {
                        return;
                    };
                    let n = answers.fetch_add(1, Ordering::Relaxed);
                    let s = seq.fetch_add(1, Ordering::Relaxed);
                    let mu =
                        [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e6, -50.0][(n % 5) as usize];
                    let reply = GovernorCommand::reply_to(&m, Role::Controller, s, mu);
                    let _ = cmd_pub.put(proto::encode(&reply)).wait();
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
    }

    let publishers: Vec<_> = targets
        .iter()
        .map(|(key, _, _)| session.declare_publisher(key.clone()).wait())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rng = Bytes(0x5eed);
    let period = Duration::from_secs_f64(1.0 / cli.rate_hz.max(1.0));
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(cli.duration_s);
    let mut next = start;
    let mut next_status = start;
    let mut n: u64 = 0;
    while Instant::now() < end && !transport::shutdown_requested() {
        let t = n as usize % targets.len();
        let (_, kind, area) = &targets[t];
        let variant = n / targets.len() as u64;
        let payload = bad_payload(kind, *area, variant, 1 + n, &mut rng);
        if publishers[t].put(payload).wait().is_ok() {
            puts.fetch_add(1, Ordering::Relaxed);
        }
        n += 1;
        if let (Some(p), Some(area)) = (&status_pub, cli.pose_as_controller) {
            if Instant::now() >= next_status {
                next_status += Duration::from_millis(100);
                let status = NodeStatus {
                    header: header(MessageKind::NodeStatus, Role::Controller, area, n, 0),
                    state: NodeState::Running,
                    counters: NodeCounters::default(),
                    process: Default::default(),
                };
                let _ = p.put(proto::encode(&status)).wait();
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "puts": puts.load(Ordering::Relaxed),
            "invalid_answers": answers.load(Ordering::Relaxed),
            "keys": targets.len(),
        })
    );
    drop(session);
    Ok(())
}
