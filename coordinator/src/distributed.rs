//! `coordinator run`: the scenario as separate node processes over Zenoh.
//!
//! The coordinator starts one plant and one controller process per area (or attaches to nodes
//! started elsewhere), waits until every node is ready, publishes each area's whole disturbance
//! schedule as blocks tagged with their steps, then `Start`. From there the data drive the steps
//! (lockstep) or the plants' wall clocks do (realtime); the coordinator only listens: it records
//! the run into MCAP (`runtime.record`: by default the plants' measurement blocks in lockstep,
//! every message on `lfc/<run>/**` in realtime), rebuilds the time series from the plants'
//! measurements, and ends the run when every plant has reported its last step.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use controller_node::runtime::ControllerNodeConfig;
use controller_node::ControllerConfig;
use plant_node::runtime::PlantNodeConfig;
use proto::keys::{self, KeyKind, RunId};
use proto::{
    ChannelKind, CommandStatus, DisturbanceBlock, DisturbanceSample, Header, Measurement,
    MessageKind, NodeState, NodeStatus, Role, RunCommand, RunControl, StopReason,
    MAX_DISTURBANCE_SAMPLES,
};
use serde_json::json;
use transport::{TypedPublisher, ZenohArgs};
use zenoh::Wait;

use crate::clock_skew::clock_skew;
use crate::departures::{Departure, Departures, How};
use crate::launch::{self, node_binary, Children};
use crate::record::{Recorder, RunMetadata};
use crate::scenario::{CpuAffinity, LinkSetting, RecordSelection, Scenario};
use crate::trace::RunTrace;

/// How often the listening loop checks liveliness, child processes and the end of the run.
const HOUSEKEEPING_PERIOD: Duration = Duration::from_millis(10);

/// Realtime: the areas' clock skew (`clock_skew`) beyond which the run warns: half a second
/// of simulated time at the default step, beyond what the plants' neighbour lead allows
/// across the paper's grid at speed 20 (2 x 10 steps plus a share's delivery).
pub const AREA_CLOCK_SKEW_WARN_STEPS: u64 = 50;

/// Longest command delay (in steps) the loop-delay check of a realtime run simulates.
pub const LOOP_DELAY_MARGIN_LIMIT_STEPS: u32 = 64;

/// Largest scenario (areas x steps) whose delay margin a realtime run computes after it ends:
/// the search makes about ten in-process runs, some 0.2 us per area-step each, so this bounds
/// the wait at about 10 s (the 4-area paper scenario is 160,000). Larger ones report the margin
/// as skipped; `coordinator margin` computes it on its own.
pub const LOOP_DELAY_MARGIN_MAX_AREA_STEPS: u64 = 5_000_000;

/// What a realtime run's measured latency means for its controller: the measurement-to-command
/// latency percentiles in steps of command delay, beside the controller's delay margin on this
/// scenario (in-process, a constant delay on the command channel: `compare::delay_margin`; of
/// the configured law, which an outside controller is taken to implement).
/// A realtime plant applies at each tick the newest command it holds, so a command that took
/// L wall seconds after x(k) left is applied from step k + 1 + floor(L / period): the loop has
/// one step of delay even when L is zero, as in the in-process model with one step of delay.
/// Warns when the p99 delay is beyond the margin: the run then measures a loop outside its
/// design (lower the speed factor, or this is the experiment). `speed` is the speed the plants
/// stepped at (the achieved one when they could not keep the requested pace).
fn loop_delay(
    scenario: &Scenario,
    controller: &ControllerConfig,
    speed: f64,
    latency_s: &serde_json::Value,
    max_area_steps: u64,
) -> serde_json::Value {
    let period_s = scenario.step_s() / speed;
    let steps = |key: &str| {
        latency_s[key]
            .as_f64()
            .map(|l| 1 + (l / period_s).floor() as u64)
    };
    let (p50, p99, p999) = (
        steps("p50_max_over_areas"),
        steps("p99_max_over_areas"),
        steps("p999_max_over_areas"),
    );
    let started = Instant::now();
    let area_steps = scenario.area_count() as u64 * scenario.steps;
    let margin = if area_steps <= max_area_steps {
        crate::compare::delay_margin(scenario, controller, LOOP_DELAY_MARGIN_LIMIT_STEPS)
    } else {
        Err(anyhow::anyhow!(
            "skipped: {area_steps} area-steps per simulation, above {max_area_steps} \
             (`coordinator margin` computes it)"
        ))
    };
    let margin_compute_s = started.elapsed().as_secs_f64();
    let (stable_steps, margin_error) = match &margin {
        Ok(m) => (m.stable_steps, None),
        Err(e) => (None, Some(format!("{e:#}"))),
    };
    // No margin found below the limit: stable at every delay tried.
    let beyond_limit = margin.as_ref().is_ok_and(|m| m.unstable_steps.is_none());
    let p99_within = match (p99, stable_steps) {
        (Some(d), Some(m)) => Some(beyond_limit || d <= u64::from(m)),
        (Some(_), None) if margin.is_ok() => Some(false),
        _ => None,
    };
    if p99_within == Some(false) {
        let margin = match stable_steps {
            Some(m) => format!("is stable in-process with at most {m} steps of it"),
            None => "is not stable in-process even with one step of it".to_string(),
        };
        tracing::warn!(
            "the p99 measurement-to-command latency is {} steps of command delay at speed \
             {speed}; {} {margin} on this scenario: the loop ran outside its delay margin (a \
             lower speed factor shortens the delay in steps)",
            p99.unwrap_or(0),
            controller.label(scenario.area_count()),
        );
    }
    json!({
        "control_period_wall_s": period_s,
        "command_delay_steps_p50": p50,
        "command_delay_steps_p99": p99,
        "command_delay_steps_p999": p999,
        "delay_margin_steps": stable_steps,
        "delay_margin_beyond_limit": beyond_limit,
        "delay_margin_limit_steps": LOOP_DELAY_MARGIN_LIMIT_STEPS,
        "delay_margin_error": margin_error,
        // In-process runs of the scenario with a constant command delay, bisected.
        "delay_margin_simulations": margin.as_ref().map_or(0, |m| m.evaluations),
        "delay_margin_compute_s": margin_compute_s,
        "p99_within_delay_margin": p99_within,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeMode {
    Lockstep,
    Realtime,
}

impl TimeMode {
    pub fn name(self) -> &'static str {
        match self {
            TimeMode::Lockstep => "lockstep",
            TimeMode::Realtime => "realtime",
        }
    }
}

pub struct RunOptions {
    pub mode: TimeMode,
    pub speed_factor: f64,
    pub controller: ControllerConfig,
    pub out: PathBuf,
    /// Drive nodes started elsewhere (with configs from `out/nodes/`) instead of spawning them.
    pub attach: bool,
    /// Nodes (e.g. "controller-1") that an outside process provides: not spawned, waited for.
    pub external: Vec<String>,
    pub zenoh: ZenohArgs,
    pub bin_dir: Option<PathBuf>,
    pub run_id: Option<String>,
    /// Give up when no progress is seen for this long.
    pub stall_timeout_s: f64,
}

pub struct RunOutcome {
    pub trace: RunTrace,
    pub nodes: serde_json::Value,
    pub transport: serde_json::Value,
    pub interrupted: bool,
    pub recording: PathBuf,
}

struct Incoming {
    key: String,
    payload: Vec<u8>,
    wall_ns: u64,
}

#[derive(Default, Clone)]
struct NodeReport {
    ready: bool,
    finished: bool,
    failed: bool,
    status: Option<NodeStatus>,
    pid: Option<u32>,
    /// The CPU the node was pinned to (only nodes this coordinator spawned are pinned).
    cpu: Option<usize>,
    /// The node's scheduling class when the run started: read from /proc for the nodes this
    /// coordinator spawned, else as the node reported it in its status.
    scheduling: Option<transport::sched::Policy>,
}

fn node_name(role: Role, area: usize) -> String {
    format!("{}-{}", role.key_segment(), area)
}

/// How long a node's statuses may come only in another wire format version before the run is
/// refused. Not at once: anything that can put on a status key (the fault test's injector, a
/// stray process) could then refuse a run whose real node was a moment from its first status.
const FOREIGN_VERSION_GRACE: Duration = Duration::from_secs(5);

/// The node and the wire format version of a status this coordinator cannot read because it
/// is of another version. The version leads every header in every version, so it can be read
/// from a node whose messages cannot.
///
/// Kept out of the run loop's message handler: that code carries the PGO profile's counts
/// (pgo/README.md), which an edit to it would lose.
fn foreign_status_version(msg: &Incoming) -> Option<(String, u16)> {
    let (_, KeyKind::Status { role, index }) = keys::parse_key_with_run(&msg.key)? else {
        return None;
    };
    match proto::decode_header(&msg.payload) {
        Err(proto::DecodeError::UnsupportedVersion { got }) if role != Role::Coordinator => {
            Some((node_name(role, index as usize), got))
        }
        _ => None,
    }
}

/// Why the run is refused, if a node not yet ready has been heard only in another wire format
/// version (none of its statuses readable) for [`FOREIGN_VERSION_GRACE`].
fn foreign_version_refusal(
    foreign: &BTreeMap<String, (u16, Instant)>,
    reports: &BTreeMap<String, NodeReport>,
) -> Option<String> {
    foreign.iter().find_map(|(name, (got, since))| {
        let heard = reports.get(name);
        let readable = heard.is_some_and(|r| r.status.is_some() || r.ready);
        (!readable && since.elapsed() >= FOREIGN_VERSION_GRACE).then(|| {
            format!(
                "{name} speaks wire format version {got}, this coordinator version {}: every \
                 node of a run must be built from the same version (docs/wire-format.md, \
                 \"Versioning\")",
                proto::FORMAT_VERSION
            )
        })
    })
}

/// What a node's departure means for the run, judged once everything it sent has been read
/// (departures.rs). A node that had finished just left. A controller that had not is an event:
/// its plant falls back on its own (command timeout), the run goes on and a restarted controller
/// rejoins. A plant that had not ends the run, unless every one of its steps was read.
fn judge_departure(
    departure: Departure,
    reports: &BTreeMap<String, NodeReport>,
    last_step: u64,
    node_events: &mut Vec<serde_json::Value>,
    failure: &mut Option<String>,
    logs: &Path,
) {
    let Departure {
        node,
        how,
        at_s,
        plant_step,
        ..
    } = departure;
    if reports.get(&node).is_some_and(|r| r.finished) {
        return;
    }
    let what = match &how {
        How::LivelinessLost => "disappeared (liveliness lost)".to_string(),
        How::Exited(status) => format!("exited ({status})"),
    };
    let event = match &how {
        How::LivelinessLost => json!({
            "node": node,
            "event": "lost",
            "wall_s": at_s,
            "plant_step": plant_step,
        }),
        How::Exited(status) => json!({
            "node": node,
            "event": "exited",
            "status": status,
            "wall_s": at_s,
            "plant_step": plant_step,
        }),
    };
    if node.starts_with("controller-") {
        tracing::warn!(
            "{node} {what} at {at_s:.3} s of the run (plant at {})",
            plant_at(plant_step)
        );
        node_events.push(event);
    } else if plant_step == Some(last_step) {
        tracing::warn!(
            "{node} {what} at {at_s:.3} s of the run without a Finished status; every step of it \
             was read"
        );
        node_events.push(event);
    } else {
        failure.get_or_insert(match how {
            How::LivelinessLost => {
                format!(
                    "{node} {what} at {at_s:.3} s of the run (plant at {})",
                    plant_at(plant_step)
                )
            }
            How::Exited(_) => format!(
                "{node} {what} during the run (plant at {}); see {}",
                plant_at(plant_step),
                logs.display()
            ),
        });
    }
}

/// Writes the per-node configuration files of a run; returns (plant, controller) paths per area.
pub fn write_node_configs(
    scenario: &Scenario,
    controller: &ControllerConfig,
    run_id: &str,
    mode: TimeMode,
    dir: &Path,
) -> Result<Vec<(PathBuf, PathBuf)>> {
    write_node_configs_with_outside(scenario, controller, run_id, mode, dir, &[])
}

/// [`write_node_configs`] for a run in which the nodes named in `outside` ("plant-2", ...) are
/// outside processes. A realtime controller whose plant is one answers on its node thread: its
/// commands go to a process that need not drain its link while it runs (a slow HIL client's
/// callback holds its receive path), and a put blocked in a callback would block this
/// controller's only I/O thread. A lockstep plant paces its controller whoever wrote it.
pub fn write_node_configs_with_outside(
    scenario: &Scenario,
    controller: &ControllerConfig,
    run_id: &str,
    mode: TimeMode,
    dir: &Path,
    outside: &[String],
) -> Result<Vec<(PathBuf, PathBuf)>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = Vec::new();
    let runtime = &scenario.file.runtime;
    // Nodes that handle messages in callbacks publish batched (a callback never waits for a
    // queue slot; see `transport::Shared`).
    let lockstep = mode == TimeMode::Lockstep;
    let in_callbacks = runtime.dispatch.in_callbacks();
    // (run_distributed resolves `auto` with its outside plants before it gets here.)
    let record = runtime.record.resolve(lockstep, false);
    let scheduling = runtime.scheduling.resolve(runtime.fifo_priority);
    for (i, model) in scenario.system.model.areas.iter().enumerate() {
        let plant = PlantNodeConfig {
            run_id: run_id.to_string(),
            area: i,
            model: model.clone(),
            step_s: scenario.step_s(),
            nonlinear: scenario.file.nonlinear.clone(),
            startup_timeout_s: 60.0,
            channels: scenario.file.impairments.for_area(i),
            resilience: scenario.file.resilience.clone(),
            record_blocks: record == RecordSelection::Blocks,
            lockstep_in_callbacks: in_callbacks,
            realtime_in_callbacks: in_callbacks,
            recorder_window_steps: runtime.dispatch.recorder_window_steps(record, lockstep),
            batched_puts: in_callbacks,
            scheduling,
        };
        let ctrl = ControllerNodeConfig {
            run_id: run_id.to_string(),
            area: i,
            nominal: model.clone(),
            // Its own area's law, resolved: a node never sees another area's table.
            controller: controller
                .for_area(i)
                .map_err(|e| anyhow::anyhow!("{}: {e}", scenario.source))?,
            step_s: scenario.step_s(),
            startup_timeout_s: 60.0,
            channels: scenario.file.impairments.for_area(i),
            resilience: scenario.file.resilience.clone(),
            lockstep_in_callbacks: in_callbacks,
            realtime_in_callbacks: in_callbacks
                && !outside.contains(&node_name(Role::Plant, i + 1)),
            batched_puts: in_callbacks,
            scheduling,
        };
        let p = dir.join(format!("plant-{}.json", i + 1));
        let c = dir.join(format!("controller-{}.json", i + 1));
        write_whole(&p, &serde_json::to_string_pretty(&plant)?)?;
        write_whole(&c, &serde_json::to_string_pretty(&ctrl)?)?;
        out.push((p, c));
    }
    Ok(out)
}

/// Writes a file under a temporary name and renames it into place: a node started by hand
/// (`--attach`) or by a script the moment the file appears never reads half of it.
fn write_whole(path: &Path, contents: &str) -> Result<()> {
    let partial = path.with_extension("json.partial");
    std::fs::write(&partial, contents).with_context(|| format!("writing {}", partial.display()))?;
    std::fs::rename(&partial, path)
        .with_context(|| format!("renaming {} to {}", partial.display(), path.display()))?;
    Ok(())
}

/// The longest path a Unix socket may have (`sun_path` is 108 bytes with the terminating NUL).
const UNIX_SOCKET_PATH_MAX: usize = 107;

/// `runtime.link` for a run: the directory for its Unix sockets, or `None` for TCP. Unix sockets
/// only where the coordinator chooses the Zenoh configuration (`chosen_here`: no
/// `--zenoh-config`, `--listen` or `--connect`) and starts every node itself, and where the
/// sockets' paths under `dir` fit.
fn resolve_link(
    setting: LinkSetting,
    chosen_here: bool,
    starts_every_node: bool,
    dir: PathBuf,
) -> Result<Option<PathBuf>> {
    // The longest socket name of a run: `controller-<area>.sock` with a 5-digit area.
    let longest = dir.join("controller-65535.sock").as_os_str().len();
    match setting {
        LinkSetting::Tcp => Ok(None),
        LinkSetting::Auto if !(chosen_here && starts_every_node) => Ok(None),
        LinkSetting::Auto if longest > UNIX_SOCKET_PATH_MAX => {
            tracing::warn!(
                "runtime.link = \"auto\": the run's socket paths under {} would be {longest} bytes, \
                 more than the {UNIX_SOCKET_PATH_MAX} a Unix socket allows; using TCP (set TMPDIR \
                 to a shorter directory for Unix sockets)",
                dir.display()
            );
            Ok(None)
        }
        LinkSetting::Unix if !chosen_here => bail!(
            "runtime.link = \"unix\" needs the coordinator to choose the Zenoh configuration: \
             drop --zenoh-config, --listen and --connect, or set runtime.link to \"tcp\" or \"auto\""
        ),
        LinkSetting::Unix if !starts_every_node => bail!(
            "runtime.link = \"unix\" is for runs whose nodes the coordinator starts itself: with \
             --attach or --external, set runtime.link to \"tcp\" or \"auto\""
        ),
        LinkSetting::Unix if longest > UNIX_SOCKET_PATH_MAX => bail!(
            "runtime.link = \"unix\": the run's socket paths under {} would be {longest} bytes, \
             more than the {UNIX_SOCKET_PATH_MAX} a Unix socket allows (set TMPDIR to a shorter \
             directory, or runtime.link to \"tcp\")",
            dir.display()
        ),
        LinkSetting::Auto | LinkSetting::Unix => Ok(Some(dir)),
    }
}

/// A fresh directory for the Unix sockets of a run with id `run_id`: the coordinator's pid and
/// a count of this process's runs (tests and studies run several) keep concurrent runs apart.
fn socket_dir_path(run_id: &str) -> PathBuf {
    static RUNS_IN_THIS_PROCESS: std::sync::atomic::AtomicU32 =
        std::sync::atomic::AtomicU32::new(0);
    let nth = RUNS_IN_THIS_PROCESS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    std::env::temp_dir().join(format!("lfc-{}-{nth}-{run_id}", std::process::id()))
}

pub fn run_distributed(scenario: &Scenario, opts: &RunOptions) -> Result<RunOutcome> {
    // From here on `record` says what this run records (`auto` resolved for its time mode);
    // the summary also gives the setting.
    let record_setting = scenario.file.runtime.record;
    let mut resolved = scenario.clone();
    let external_plant = opts.external.iter().any(|name| name.starts_with("plant-"));
    resolved.file.runtime.record =
        record_setting.resolve(opts.mode == TimeMode::Lockstep, external_plant);
    let scenario = &resolved;
    let n = scenario.area_count();
    let steps = scenario.steps;
    // Nodes this run starts connect to the coordinator's --listen when it chose the
    // configuration, and to --connect when a file did (it may listen on 0.0.0.0 or port 0, so
    // no address of the coordinator's can be derived from it). With neither they would wait
    // for a Start that never reaches them, and the run would fail only after startup_timeout_s.
    let spawns_nodes = !opts.attach && opts.external.len() < 2 * n;
    // The states as they arrive and the trace assembled from them, and the in-process margin
    // check's simulation afterwards: about two traces at a time; in realtime also each
    // plant's send time of each step (`sent_walls`, for the clock skew).
    let sent_wall_bytes = if opts.mode == TimeMode::Realtime {
        std::mem::size_of::<u64>() as u64
    } else {
        0
    };
    crate::trace::check_trace_fits(scenario.steps, n, 2, sent_wall_bytes)
        .map_err(anyhow::Error::msg)?;
    if let Some(path) = &opts.zenoh.zenoh_config {
        if spawns_nodes && opts.zenoh.connect.is_empty() {
            anyhow::bail!(
                "--zenoh-config {}: the nodes this run starts need an endpoint to connect to: \
                 give --connect ENDPOINT (e.g. the router's), or start them yourself (--attach)",
                path.display()
            );
        }
    }
    let run_id = opts.run_id.clone().unwrap_or_else(|| {
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        format!("r{}-{}", std::process::id(), t)
    });
    let run = RunId::new(run_id.clone()).map_err(|e| anyhow::anyhow!("run id {run_id}: {e}"))?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating the output directory {}", opts.out.display()))?;
    let logs = opts.out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    let configs = write_node_configs_with_outside(
        scenario,
        &opts.controller,
        &run_id,
        opts.mode,
        &opts.out.join("nodes"),
        &opts.external,
    )?;

    // The coordinator takes the nodes' class too, before its session exists, one priority
    // below them under "fifo": in realtime it records every message, and a recorder left
    // behind real-time nodes would block their puts, but at the nodes' own priority its work
    // (recording, compressing) ran to completion ahead of ticks and hops, and the p99.9
    // measurement-to-command latency at 1 kHz was 22-26 ms instead of 1.4-1.5 ms one below
    // (docs/benchmarks.md). Spawned nodes start in the coordinator's class and then apply
    // their own.
    let runtime = &scenario.file.runtime;
    let coordinator_policy = transport::sched::apply(
        runtime
            .scheduling
            .resolve_for_coordinator(runtime.fifo_priority),
    )
    .context("runtime.scheduling: setting the coordinator's scheduling class")?;

    // The coordinator's own session listens where the nodes connect: on a Unix socket of the
    // run's own directory or on a free loopback port (`runtime.link`). The directory outlives
    // the session (declared before it, dropped after) and goes on every exit path.
    let socket_dir = resolve_link(
        scenario.file.runtime.link,
        opts.zenoh.zenoh_config.is_none()
            && opts.zenoh.listen.is_empty()
            && opts.zenoh.connect.is_empty(),
        !opts.attach && opts.external.is_empty(),
        socket_dir_path(&run_id),
    )?
    .map(|dir| {
        // Coordinators killed by SIGKILL could not remove theirs; the next run does.
        if let Some(parent) = dir.parent() {
            transport::SocketDir::remove_stale(parent, "lfc-");
        }
        transport::SocketDir::create(&dir)
            .with_context(|| format!("runtime.link = \"unix\": creating {}", dir.display()))
    })
    .transpose()?;
    let mut zenoh = opts.zenoh.clone();
    if zenoh.zenoh_config.is_none() && zenoh.listen.is_empty() {
        zenoh.listen = vec![match &socket_dir {
            Some(dir) => dir.endpoint("coordinator"),
            None => format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?),
        }];
    }
    let session = transport::open_session(&zenoh).context("opening the coordinator's session")?;
    let (tx, rx) = mpsc::channel::<Incoming>();
    let subscribed: Vec<String> = match scenario.file.runtime.record {
        // (`auto` was resolved above; were it not, recording everything is the safe reading.)
        RecordSelection::All | RecordSelection::Auto => vec![keys::all(&run)],
        RecordSelection::Measurements => (1..=n as u16)
            .map(|area| keys::measurement(&run, area))
            .chain([keys::all_status(&run)])
            .collect(),
        RecordSelection::Blocks => (1..=n as u16)
            .map(|area| keys::record(&run, area))
            .chain([keys::all_status(&run)])
            .collect(),
    };
    let mut _subscribers = Vec::new();
    for key in &subscribed {
        let tx = tx.clone();
        _subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let _ = tx.send(Incoming {
                        key: sample.key_expr().as_str().to_string(),
                        payload: sample.payload().to_bytes().to_vec(),
                        wall_ns: transport::wall_ns(),
                    });
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?,
        );
    }
    drop(tx);
    let (live_tx, live_rx) = mpsc::channel::<(String, bool)>();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys::all_alive(&run))
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == zenoh::sample::SampleKind::Put;
            let _ = live_tx.send((sample.key_expr().as_str().to_string(), alive));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("watching liveliness: {e}"))?;
    let _token = transport::declare_token(&session, &keys::alive(&run, Role::Coordinator, 0))?;

    let mut recorder = Recorder::create(
        &opts.out.join("run.mcap"),
        RunMetadata {
            run_id: run_id.clone(),
            scenario_name: scenario.name().to_string(),
            // Complete (defaults written out), as scenario.resolved.toml beside the summary.
            scenario_toml: scenario.complete_toml(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            mode: opts.mode.name().to_string(),
            extra: BTreeMap::from([
                ("controller".to_string(), opts.controller.label(n)),
                ("areas".to_string(), n.to_string()),
                (
                    "record".to_string(),
                    scenario.file.runtime.record.name().to_string(),
                ),
                ("steps".to_string(), steps.to_string()),
                (
                    "git_commit".to_string(),
                    crate::provenance::GIT_COMMIT.to_string(),
                ),
            ]),
        },
    )?;

    let mut children = Children::default();
    let mut reports: BTreeMap<String, NodeReport> = BTreeMap::new();
    let connect: Vec<String> = if opts.zenoh.zenoh_config.is_none() {
        zenoh.listen.clone()
    } else {
        opts.zenoh.connect.clone()
    };
    let node_zenoh = ZenohArgs {
        zenoh_config: None,
        connect,
        listen: vec![],
    };
    // Attached nodes are placed by whoever starts them (and so are external ones).
    let cpu_affinity = scenario
        .file
        .runtime
        .cpu_affinity
        .resolved(opts.mode == TimeMode::Lockstep);
    let area_cpus = match cpu_affinity {
        CpuAffinity::Areas if !opts.attach => launch::area_cpus(n, &launch::allowed_cpus()),
        _ => vec![None; n],
    };
    for (i, (plant_cfg, ctrl_cfg)) in configs.iter().enumerate() {
        let area = i + 1;
        for (role, bin, cfg) in [
            (Role::Plant, "plant-node", plant_cfg),
            (Role::Controller, "controller-node", ctrl_cfg),
        ] {
            let name = node_name(role, area);
            let mut report = NodeReport::default();
            if !opts.attach && !opts.external.contains(&name) {
                let mut args = vec![
                    "--area".to_string(),
                    area.to_string(),
                    "--config".to_string(),
                    cfg.display().to_string(),
                ];
                args.extend(node_zenoh.to_cli_args());
                if let Some(dir) = &socket_dir {
                    args.extend(["--listen".to_string(), dir.endpoint(&name)]);
                }
                let pid = children.spawn(
                    &name,
                    role.key_segment(),
                    area,
                    &node_binary(opts.bin_dir.as_deref(), bin),
                    &args,
                    &logs.join(format!("{name}.log")),
                    area_cpus[i],
                )?;
                report.pid = Some(pid);
                report.cpu = area_cpus[i];
            }
            reports.insert(name, report);
        }
    }
    if opts.attach || !opts.external.is_empty() {
        eprintln!(
            "attach mode: start the nodes with their configs in {} and --connect {}",
            opts.out.join("nodes").display(),
            node_zenoh.connect.join(",")
        );
    }

    let mut trace_states: Vec<Vec<Option<[f64; 7]>>> = vec![vec![None; steps as usize + 1]; n];
    // What each plant applied over step k (from its measurement of step k + 1).
    let mut trace_applied: Vec<Vec<Option<(f64, CommandStatus)>>> =
        vec![vec![None; steps as usize + 1]; n];
    // By key kind, named only for the summary: a name per message was an allocation per message.
    let mut channel_counts: std::collections::HashMap<KeyKind, u64> = Default::default();
    let mut last_step_seen = vec![None::<u64>; n];
    // Each plant's send times of x(0) and x(steps), by its own clock.
    let mut stepping_ns = vec![(None::<u64>, None::<u64>); n];
    // Realtime only: each plant's send time of each step, for how far the areas' clocks
    // drifted apart (`clock_skew`).
    let mut sent_walls: Vec<Vec<u64>> = if opts.mode == TimeMode::Realtime {
        vec![vec![0; steps as usize + 1]; n]
    } else {
        Vec::new()
    };
    let stall = Duration::from_secs_f64(opts.stall_timeout_s);
    let mut last_progress = Instant::now();
    let mut interrupted = false;
    let mut failure: Option<String> = None;

    // The first failure to write the recording (a full disk, say): the run then stops as a
    // failed run and still writes its summary and trace, which need no more than memory.
    let record_failure: std::cell::RefCell<Option<String>> = Default::default();
    let recording_path = opts.out.join("run.mcap");
    let note_record_failure = |e: &dyn std::fmt::Display| {
        record_failure.borrow_mut().get_or_insert_with(|| {
            format!("writing the recording {}: {e}", recording_path.display())
        });
    };
    let mut handle = |msg: Incoming,
                      recorder: &mut Recorder,
                      reports: &mut BTreeMap<String, NodeReport>,
                      last_step_seen: &mut Vec<Option<u64>>|
     -> Result<bool> {
        let kind = keys::parse_key_with_run(&msg.key).map(|(_, kind)| kind);
        // A block is recorded as its measurements, on the meas channel.
        let block = match kind {
            Some(KeyKind::Record { .. }) => {
                match recorder.record_block(&msg.key, &msg.payload, msg.wall_ns) {
                    Ok(block) => block,
                    Err(e) => {
                        note_record_failure(&e);
                        // Not recorded, still traced.
                        proto::decode::<proto::MeasurementBlock>(&msg.payload)
                            .map(|b| b.measurements)
                            .unwrap_or_default()
                    }
                }
            }
            _ => {
                if let Err(e) = recorder.record(&msg.key, &msg.payload, msg.wall_ns) {
                    note_record_failure(&e);
                }
                Vec::new()
            }
        };
        let Some(kind) = kind else {
            return Ok(false);
        };
        *channel_counts.entry(kind).or_default() += 1;
        let mut trace_measurement = |area: u16, m: &Measurement| -> bool {
            let i = area as usize - 1;
            let k = m.header.step as usize;
            if i < n && k <= steps as usize && m.header.area == area {
                if let Some(w) = sent_walls.get_mut(i) {
                    w[k] = m.sent_wall_ns;
                }
                if k == 0 {
                    stepping_ns[i].0 = Some(m.sent_wall_ns);
                } else if last_step_seen[i].is_none_or(|newest| k as u64 >= newest) {
                    // The newest step so far: x(steps) in the end, unless the run ends early.
                    stepping_ns[i].1 = Some(m.sent_wall_ns);
                }
                crate::trace::note_measurement(
                    &mut trace_states,
                    &mut trace_applied,
                    last_step_seen,
                    i,
                    k,
                    m.state,
                    m.applied_command_pu,
                    m.command_status,
                );
                true
            } else {
                false
            }
        };
        match kind {
            KeyKind::Measurement { area } => {
                if let Ok(m) = proto::decode::<Measurement>(&msg.payload) {
                    return Ok(trace_measurement(area, &m));
                }
            }
            KeyKind::Record { area } => {
                let mut progressed = false;
                for m in &block {
                    progressed |= trace_measurement(area, m);
                }
                return Ok(progressed);
            }
            KeyKind::Status { role, index } => {
                if let Ok(s) = proto::decode::<NodeStatus>(&msg.payload) {
                    if role != Role::Coordinator {
                        let r = reports.entry(node_name(role, index as usize)).or_default();
                        match s.state {
                            NodeState::Ready | NodeState::Running => r.ready = true,
                            NodeState::Finished => r.finished = true,
                            NodeState::Failed => r.failed = true,
                            NodeState::Starting => {}
                        }
                        r.status = Some(s);
                    }
                }
            }
            _ => {}
        }
        Ok(false)
    };

    // 1. Wait for every node to be ready.
    let mut foreign_versions: BTreeMap<String, (u16, Instant)> = BTreeMap::new();
    let ready_deadline = Instant::now()
        + Duration::from_secs(if opts.attach || !opts.external.is_empty() {
            600
        } else {
            60
        });
    loop {
        if transport::shutdown_requested() {
            interrupted = true;
            break;
        }
        if reports.values().all(|r| r.ready) {
            break;
        }
        for (name, status) in children.poll() {
            failure = Some(format!(
                "{name} exited before the run started ({status}); see {}",
                logs.display()
            ));
        }
        if failure.is_some() {
            break;
        }
        failure = foreign_version_refusal(&foreign_versions, &reports);
        if failure.is_some() {
            break;
        }
        if Instant::now() > ready_deadline {
            let missing: Vec<&String> = reports
                .iter()
                .filter(|(_, r)| !r.ready)
                .map(|(k, _)| k)
                .collect();
            failure = Some(format!("nodes not ready in time: {missing:?}"));
            break;
        }
        if let Ok(msg) = rx.recv_timeout(Duration::from_millis(50)) {
            if let Some((name, got)) = foreign_status_version(&msg) {
                foreign_versions
                    .entry(name)
                    .or_insert((got, Instant::now()));
            }
            handle(msg, &mut recorder, &mut reports, &mut last_step_seen)?;
        }
    }
    // Tokens seen before Start are the run's starting line-up, not joins: without this the first
    // housekeeping reported every controller as "(re)joined" at 0.02 s.
    let mut alive_nodes = std::collections::HashSet::new();
    // Whether the token of `key` changed state (a token announced twice is not a second join).
    let note_liveliness =
        |alive_nodes: &mut std::collections::HashSet<String>, key: &str, alive: bool| {
            if alive {
                alive_nodes.insert(key.to_string())
            } else {
                alive_nodes.remove(key)
            }
        };
    while let Ok((key, alive)) = live_rx.try_recv() {
        note_liveliness(&mut alive_nodes, &key, alive);
    }
    // A node sets its class before it opens its session, so a ready node has it. A node this
    // coordinator did not start (attached, on another host, a client) says it in its status.
    for r in reports.values_mut() {
        r.scheduling = match r.pid {
            Some(pid) => transport::sched::policy_of(pid as i32),
            None => r.status.as_ref().and_then(|s| reported_policy(&s.process)),
        };
    }

    let mut clock = TypedPublisher::<RunControl>::declare(
        &session,
        &keys::clock(&run),
        std::sync::Arc::new(Default::default()),
    )?;
    // A node that joins late (a restarted controller) fetches the Start from here.
    let start_served = std::sync::Arc::new(std::sync::Mutex::new(None::<Vec<u8>>));
    let _start_queryable =
        transport::serve_latest(&session, &keys::clock(&run), start_served.clone())?;
    let speed = match opts.mode {
        TimeMode::Lockstep => 0.0,
        TimeMode::Realtime => opts.speed_factor,
    };
    let started = Instant::now();
    if failure.is_none() && !interrupted {
        // 2. Disturbances ahead of use, tagged with their steps, then Start.
        let sent = std::sync::Arc::new(Default::default());
        let mut seq = 0u64;
        for i in 0..n {
            let mut publisher = TypedPublisher::<DisturbanceBlock>::declare(
                &session,
                &keys::disturbance(&run, i as u16 + 1),
                std::sync::Arc::clone(&sent),
            )?;
            let mut first = 0u64;
            while first <= steps {
                let last = (first + MAX_DISTURBANCE_SAMPLES as u64 - 1).min(steps);
                let samples = (first..=last)
                    .map(|k| {
                        let d = scenario.disturbances.at_step(i, k);
                        DisturbanceSample {
                            load_pu: d.load_pu,
                            pv_input_pu: d.pv_input_pu,
                            wind_input_pu: d.wind_input_pu,
                        }
                    })
                    .collect();
                let block = DisturbanceBlock {
                    header: Header::new(
                        MessageKind::DisturbanceBlock,
                        Role::Coordinator,
                        i as u16 + 1,
                        publisher.next_seq(),
                        first,
                        first as f64 * scenario.step_s(),
                    ),
                    first_step: first,
                    samples,
                };
                publisher.put(&block)?;
                seq += 1;
                first = last + 1;
            }
        }
        tracing::info!("published {seq} disturbance blocks");
        let start = RunControl {
            header: Header::new(
                MessageKind::RunControl,
                Role::Coordinator,
                0,
                clock.next_seq(),
                0,
                0.0,
            ),
            command: RunCommand::Start {
                end_step: steps,
                step_s: scenario.step_s(),
                speed_factor: speed,
            },
        };
        *start_served.lock().unwrap_or_else(|p| p.into_inner()) = Some(proto::encode(&start));
        clock.put(&start)?;
    }

    // 3. Listen until every plant has reported its last step and every node has finished.
    let progress = indicatif::ProgressBar::new(steps);
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        progress.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut done_at: Option<Instant> = None;
    let mut last_housekeeping = Instant::now();
    // Lockstep plants stepping in callbacks under a recording of per-step messages stay within
    // a window of what is recorded (scenario::RECORDER_WINDOW_STEPS): tell them how far it is.
    let recorder_window_steps = scenario.file.runtime.dispatch.recorder_window_steps(
        scenario.file.runtime.record,
        opts.mode == TimeMode::Lockstep,
    );
    let pacing = recorder_window_steps > 0;
    let mut recorded_sent = 0u64;
    let mut recorded_sent_at = Instant::now();
    let mut recorded_messages = 0u64;
    // Controllers lost and rejoined during the run (the run goes on without them).
    let mut node_events: Vec<serde_json::Value> = Vec::new();
    let mut departures = Departures::default();
    while failure.is_none() && !interrupted {
        if transport::shutdown_requested() {
            interrupted = true;
            break;
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(first) => {
                // Everything queued, then the housekeeping below at most every 10 ms: per
                // message it cost a wait4 per child (96 syscalls per lockstep step).
                let mut msg = Some(first);
                let mut progressed = false;
                while let Some(m) = msg.take() {
                    progressed |= handle(m, &mut recorder, &mut reports, &mut last_step_seen)?;
                    if last_housekeeping.elapsed() < HOUSEKEEPING_PERIOD {
                        msg = rx.try_recv().ok();
                        if msg.is_none() {
                            departures.caught_up(Instant::now());
                        }
                    }
                }
                if progressed {
                    last_progress = Instant::now();
                    let min = last_step_seen
                        .iter()
                        .map(|s| s.unwrap_or(0))
                        .min()
                        .unwrap_or(0);
                    progress.set_position(min);
                    if pacing && min >= recorded_sent + crate::scenario::RECORDED_EVERY_STEPS {
                        recorded_sent = min;
                        recorded_sent_at = Instant::now();
                        recorded_messages += 1;
                        publish_recorded(&session, &mut clock, min, scenario.step_s())?;
                    }
                }
                let all_steps = last_step_seen.iter().all(|s| *s == Some(steps));
                if last_housekeeping.elapsed() < HOUSEKEEPING_PERIOD && !all_steps {
                    continue;
                }
            }
            // Idle: push the open chunk to disk so a crash now loses nothing received.
            Err(mpsc::RecvTimeoutError::Timeout) => {
                departures.caught_up(Instant::now());
                if let Err(e) = recorder.flush() {
                    note_record_failure(&e);
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => bail!("subscriber closed"),
        }
        last_housekeeping = Instant::now();
        if let Some(f) = record_failure.borrow().as_ref() {
            failure.get_or_insert_with(|| f.clone());
        }
        // Recorded is dropped rather than waited for on a full link, so say it again while
        // the plants may be waiting for it.
        if pacing && recorded_sent > 0 && recorded_sent_at.elapsed() >= RECORDED_REPEAT {
            recorded_sent_at = Instant::now();
            recorded_messages += 1;
            publish_recorded(&session, &mut clock, recorded_sent, scenario.step_s())?;
        }
        while let Ok((key, alive)) = live_rx.try_recv() {
            if !note_liveliness(&mut alive_nodes, &key, alive) {
                continue;
            }
            let Some((_, KeyKind::Alive { role, index })) = keys::parse_key_with_run(&key) else {
                continue;
            };
            if role == Role::Coordinator {
                continue;
            }
            let name = node_name(role, index as usize);
            let finished = reports.get(&name).is_some_and(|r| r.finished);
            let plant_step = last_step_seen.get(index as usize - 1).copied().flatten();
            let at_s = started.elapsed().as_secs_f64();
            if alive {
                if role == Role::Controller && !finished {
                    tracing::warn!(
                        "{name} (re)joined at {at_s:.3} s of the run (plant at {})",
                        plant_at(plant_step)
                    );
                    node_events.push(json!({
                        "node": name,
                        "event": "joined",
                        "wall_s": at_s,
                        "plant_step": plant_step,
                    }));
                }
            } else if !finished {
                departures.note(Departure {
                    node: name,
                    how: How::LivelinessLost,
                    seen: Instant::now(),
                    at_s,
                    plant_step,
                });
            }
        }
        for (name, status) in children.poll() {
            let finished = reports.get(&name).is_some_and(|r| r.finished);
            if finished && !status.success() {
                failure.get_or_insert(format!(
                    "{name} exited during the run ({status}); see {}",
                    logs.display()
                ));
            } else if !finished {
                let plant_step = name
                    .rsplit('-')
                    .next()
                    .and_then(|a| a.parse::<usize>().ok())
                    .and_then(|area| last_step_seen.get(area.wrapping_sub(1)).copied().flatten());
                departures.note(Departure {
                    node: name,
                    how: How::Exited(status.to_string()),
                    seen: Instant::now(),
                    at_s: started.elapsed().as_secs_f64(),
                    plant_step,
                });
            }
        }
        // A node that left is judged once everything it sent has been read (departures.rs):
        // had it finished, its Finished is among that.
        for departure in departures.ready(Instant::now()) {
            judge_departure(
                departure,
                &reports,
                steps,
                &mut node_events,
                &mut failure,
                &logs,
            );
        }
        let all_steps = last_step_seen.iter().all(|s| *s == Some(steps));
        if all_steps && done_at.is_none() {
            done_at = Some(Instant::now());
        }
        let all_finished = reports.values().all(|r| r.finished);
        if all_steps
            && (all_finished || done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(3)))
        {
            // Drain what is still queued (final statuses) before stopping, for a bounded time:
            // a node that keeps publishing must not keep the run open.
            let drain_until = Instant::now() + Duration::from_millis(500);
            while Instant::now() < drain_until {
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(msg) => {
                        handle(msg, &mut recorder, &mut reports, &mut last_step_seen)?;
                    }
                    Err(_) => break,
                }
            }
            break;
        }
        if last_progress.elapsed() > stall {
            failure = Some(format!(
                "no progress for {:.0} s; plants at {}",
                stall.as_secs_f64(),
                last_step_seen
                    .iter()
                    .enumerate()
                    .map(|(i, k)| format!("area {}: {}", i + 1, plant_at(*k)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    progress.finish_and_clear();
    // The loop drained the data channel on its way out: what still waits can be judged now.
    if failure.is_none() && !interrupted {
        for departure in departures.ready(Instant::now() + crate::departures::MAX_WAIT) {
            judge_departure(
                departure,
                &reports,
                steps,
                &mut node_events,
                &mut failure,
                &logs,
            );
        }
    }
    // Joins are noted at once, departures when judged: in the order they happened.
    node_events.sort_by(|a, b| {
        a["wall_s"]
            .as_f64()
            .partial_cmp(&b["wall_s"].as_f64())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let reason = if interrupted {
        StopReason::Interrupted
    } else if failure.is_some() {
        StopReason::NodeFailed
    } else {
        StopReason::Completed
    };
    let _ = clock.put(&RunControl {
        header: Header::new(
            MessageKind::RunControl,
            Role::Coordinator,
            0,
            clock.next_seq(),
            steps,
            0.0,
        ),
        command: RunCommand::Stop { reason },
    });
    if interrupted && children.nodes.iter().any(|n| n.exit.is_none()) {
        tracing::info!(
            "interrupted: waiting up to 5 s for the nodes to leave (signal again to kill them \
             now; the recording and summary are written either way)"
        );
    }
    children.stop_all(Duration::from_secs(5));
    let drain_until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < drain_until {
        let Ok(msg) = rx.try_recv() else { break };
        let _ = handle(msg, &mut recorder, &mut reports, &mut last_step_seen);
    }
    let record_stats = match recorder.finish() {
        Ok(stats) => stats,
        Err(e) => {
            note_record_failure(&e);
            Default::default()
        }
    };
    if let Some(f) = record_failure.borrow().as_ref() {
        tracing::warn!("{f}: the recording is incomplete; the summary and trace are kept");
        failure.get_or_insert_with(|| f.clone());
    }
    let wall = started.elapsed().as_secs_f64();
    // How long the stepping itself took: from x(0) to x(steps) (to the newest x(k) of a run
    // that ended early) of each plant by its own clock
    // (one clock per span, so hosts need not agree), the longest over areas. The coordinator's
    // wall also holds the end of the run (Stop, the nodes' exits, closing the recording: 0.26 s
    // of a 7.3 s lockstep paper run, 2026-12-24) and, in realtime, whatever it lags its data.
    let stepping_wall_s = stepping_ns
        .iter()
        .map(|span| match *span {
            (Some(first), Some(last)) if last > first => Some((last - first) as f64 * 1e-9),
            _ => None,
        })
        .collect::<Option<Vec<f64>>>()
        .and_then(|spans| spans.into_iter().reduce(f64::max));
    let stepping_or_wall = stepping_wall_s.unwrap_or(wall);
    let per_s = |count: f64, over: f64| if over > 0.0 { count / over } else { 0.0 };
    // The steps every plant took: the planned ones unless the run ended early, when rates over
    // the planned steps would claim steps never run.
    let steps_run = last_step_seen
        .iter()
        .map(|s| s.unwrap_or(0))
        .min()
        .unwrap_or(0)
        .min(steps);
    let effective = per_s(steps_run as f64 * scenario.step_s(), stepping_or_wall);

    // The process of a node this coordinator started (None: attached, external, remote).
    let spawned = |name: &str| children.nodes.iter().find(|p| p.name == name);
    let nodes: Vec<serde_json::Value> = reports
        .iter()
        .map(|(name, r)| {
            let proc = spawned(name);
            json!({
                "name": name,
                "role": name.split('-').next().unwrap_or(""),
                "area": name.rsplit('-').next().and_then(|a| a.parse::<usize>().ok()),
                "pid": r.pid,
                "cpu": r.cpu,
                "scheduling": r.scheduling.map(|p| json!({"policy": p.name(), "priority": p.priority})),
                // The node's own figures from its last status (any host).
                "process": r.status.as_ref().map(|s| process_json(&s.process)),
                // The kernel's, when this coordinator started and reaped the node: complete.
                "process_at_exit": proc.and_then(|p| p.usage_at_exit).map(|u| json!({
                    "peak_rss_mb": u.peak_rss_kib as f64 / 1024.0,
                    "cpu_user_s": u.cpu_user_s,
                    "cpu_system_s": u.cpu_system_s,
                })),
                "exit_status": proc.and_then(|p| p.exit).map(|s| s.code()),
                // A node killed by a signal has no exit code: which signal it was.
                "exit_signal": proc.and_then(|p| p.exit).and_then(|s| {
                    use std::os::unix::process::ExitStatusExt;
                    s.signal()
                }),
                "state": r.status.as_ref().map(|s| format!("{:?}", s.state)),
                "counters": r.status.as_ref().map(|s| counters_json(&s.counters, s.header.role)),
            })
        })
        .collect();
    let plants: Vec<&NodeStatus> = reports
        .iter()
        .filter(|(k, _)| k.starts_with("plant"))
        .filter_map(|(_, r)| r.status.as_ref())
        .collect();
    let max_of =
        |f: &dyn Fn(&NodeStatus) -> f64| plants.iter().map(|s| f(s)).fold(0.0f64, f64::max);
    let sum_of = |f: &dyn Fn(&NodeStatus) -> u64| {
        reports
            .values()
            .filter_map(|r| r.status.as_ref())
            .map(f)
            .sum::<u64>()
    };
    let (record, dispatch) = (scenario.file.runtime.record, scenario.file.runtime.dispatch);
    let lockstep = opts.mode == TimeMode::Lockstep;
    let costs: Vec<NodeCost> = reports
        .iter()
        .filter_map(|(name, r)| {
            let at_exit = spawned(name).and_then(|p| p.usage_at_exit);
            NodeCost::of(at_exit, r.status.as_ref().map(|s| &s.process))
        })
        .collect();
    let reported: Vec<&proto::ProcessReport> = reports
        .values()
        .filter_map(|r| r.status.as_ref())
        .map(|s| &s.process)
        .filter(|p| p.peak_rss_kib > 0)
        .collect();
    let mut transport = json!({
        // The key prefix lfc/<run_id>/ of every message: what names the run on a shared router.
        "run_id": run_id,
        "cost": cost_json(&costs, &reported, n, steps_run as f64 * scenario.step_s()),
        "recorded_messages": record_stats.messages,
        "recorded_undecodable": record_stats.undecodable,
        "messages_per_channel": channel_counts
            .iter()
            .map(|(kind, count)| (kind.to_string(), *count))
            .collect::<BTreeMap<String, u64>>(),
        "messages_sent": sum_of(&|s| s.counters.messages_sent),
        "messages_received": sum_of(&|s| s.counters.messages_received),
        "decode_errors": sum_of(&|s| s.counters.decode_errors),
        "rejected": sum_of(&|s| s.counters.rejected),
        "stale": sum_of(&|s| s.counters.stale),
        "deadline_overruns": sum_of(&|s| s.counters.deadline_overruns),
        "latency_measurement_to_command_s": {
            "p50_max_over_areas": max_of(&|s| s.counters.latency_p50_s),
            "p99_max_over_areas": max_of(&|s| s.counters.latency_p99_s),
            "p999_max_over_areas": max_of(&|s| s.counters.latency_p999_s),
        },
        "jitter_p99_max_over_areas_s": max_of(&|s| s.counters.jitter_p99_s),
        "wall_s": wall,
        // By the plants' clocks (null when a plant's x(0) or x(steps) was not seen: then the
        // rates below are over the coordinator's wall).
        "stepping_wall_s": stepping_wall_s,
        "control_steps_per_s": per_s(steps_run as f64, stepping_or_wall),
        // The figure of every report before 2026-12-24.
        "control_steps_per_s_over_coordinator_wall": per_s(steps_run as f64, wall),
        "node_events": node_events,
        "record": record.name(),
        "record_setting": record_setting.name(),
        // The links between the coordinator and the nodes it started: "unix" or "tcp", or
        // "configured" where --zenoh-config or --listen chose them.
        "link": match (&socket_dir, opts.zenoh.zenoh_config.is_some() || !opts.zenoh.listen.is_empty()) {
            (Some(_), _) => "unix",
            (None, false) => "tcp",
            (None, true) => "configured",
        },
        "link_setting": scenario.file.runtime.link.name(),
        "dispatch": {
            "setting": dispatch.name(),
            // Where the spawned nodes handle their per-step messages in this run: in the
            // callbacks, lockstep plants step and realtime plants take their inputs (a
            // realtime step stays on the node thread, at its deadline); controllers answer.
            "plants_in_callbacks": dispatch.in_callbacks(),
            "controllers_in_callbacks": dispatch.in_callbacks(),
            "plants_step_in_callbacks": lockstep && dispatch.in_callbacks(),
            // Realtime controllers of outside plants answer on their node threads.
            "controllers_on_node_threads": if !lockstep && dispatch.in_callbacks() {
                opts.external
                    .iter()
                    .filter_map(|name| name.strip_prefix("plant-"))
                    .map(|area| format!("controller-{area}"))
                    .filter(|name| !opts.external.contains(name))
                    .collect::<Vec<_>>()
            } else {
                Vec::new()
            },
            // The plants stay this many steps within what is recorded (0: not paced), told by
            // this many `Recorded` messages.
            "recorder_window_steps": recorder_window_steps,
            "recorded_acknowledgements": recorded_messages,
        },
        "cpu_affinity": cpu_affinity.name(),
        "area_cpus": area_cpus,
        "scheduling": {
            "setting": scenario.file.runtime.scheduling.name(),
            "fifo_priority": scenario.file.runtime.fifo_priority,
            "coordinator": coordinator_policy.name(),
            "coordinator_priority": coordinator_policy.priority,
            // The spawned nodes' classes when the run started (attached nodes are not seen).
            "nodes_fifo": reports.values().filter(|r| r.scheduling.is_some_and(|p| p.is_fifo())).count(),
            "nodes_normal": reports.values().filter(|r| r.scheduling.is_some_and(|p| p == transport::sched::Policy::NORMAL)).count(),
        },
        "speed_factor": speed,
        // Realtime plants slip their schedule after an overrun instead of catching up, so the
        // achieved ratio of simulated to wall time (the plants' stepping wall, above) can be
        // below the requested speed factor.
        "effective_speed_factor": effective,
        // Where the coordinator ran (the spawned nodes too, unless some were attached or
        // external): the same run on another host is another measurement.
        "coordinator_machine": crate::machine::Machine::probe(),
    });
    if let Some(skew) = clock_skew(&sent_walls) {
        let step_s = scenario.step_s();
        transport["area_clock_skew"] = json!({
            "max_steps": skew.max_steps,
            "max_simulated_s": skew.max_steps as f64 * step_s,
            "p99_steps": skew.p99_steps,
            // What the plants hold themselves to between neighbours.
            "neighbour_lead_bound_steps": plant_node::runtime::max_neighbour_lead_steps(
                scenario.step_s() / speed
            ),
            // From the plants' own send times: one host, or synchronised clocks.
            "from": "the plants' wall clocks",
        });
        if skew.max_steps > AREA_CLOCK_SKEW_WARN_STEPS {
            tracing::warn!(
                "the areas' simulated clocks were up to {} steps ({:.3} s) apart: events and \
                 tie-line shares met across areas up to that far from their simulated time \
                 (a lower speed factor keeps them together)",
                skew.max_steps,
                skew.max_steps as f64 * step_s
            );
        }
    }
    if lockstep {
        // No deadlines, no pace: a lockstep run has no overruns, jitter or speed factor to
        // report, and a 0 would read as a measurement.
        for key in [
            "deadline_overruns",
            "jitter_p99_max_over_areas_s",
            "speed_factor",
        ] {
            transport[key] = serde_json::Value::Null;
        }
    }
    if opts.mode == TimeMode::Realtime {
        // A plant that could not keep the requested pace stepped at the achieved one, and a
        // latency counts in the steps it actually took: the mean achieved period, not the
        // requested (the same while the plants keep up).
        let stepped_speed = if effective > 0.0 && effective < speed {
            effective
        } else {
            speed
        };
        transport["loop_delay"] = loop_delay(
            scenario,
            &opts.controller,
            stepped_speed,
            &transport["latency_measurement_to_command_s"],
            LOOP_DELAY_MARGIN_MAX_AREA_STEPS,
        );
    }
    if opts.mode == TimeMode::Realtime && coordinator_policy.is_fifo() && effective < 0.9 * speed {
        tracing::warn!(
            "the run reached speed {effective:.2} of {speed}: the machine was saturated, and \
             under runtime.scheduling = \"fifo\" a saturated machine stalls the loop (real-time \
             throttling, a starved recorder); lower the speed factor or use \"inherit\""
        );
    }

    let areas = crate::trace::rebuild_areas(
        &scenario.disturbances,
        &trace_states,
        &trace_applied,
        &last_step_seen,
        steps,
    );
    let len = areas.first().map_or(0, |a| a.states.len());
    let trace = RunTrace {
        scenario: scenario.name().to_string(),
        controller: opts.controller.label(n),
        area_controllers: crate::sim::kind_names(&opts.controller, n),
        step_s: scenario.step_s(),
        time_s: (0..len).map(|k| k as f64 * scenario.step_s()).collect(),
        areas,
        network: (1..=n)
            .map(|a| {
                let counters = |role| {
                    reports
                        .get(&node_name(role, a))
                        .and_then(|r| r.status.as_ref())
                        .map(|s| s.counters)
                        .unwrap_or_default()
                };
                crate::trace::area_network(
                    &counters(Role::Plant),
                    &counters(Role::Controller),
                    &trace_applied[a - 1],
                )
            })
            .collect(),
    };
    if let Some(f) = failure {
        // Results so far are still written by the caller through the error path.
        return Err(RunFailed {
            message: f,
            outcome: Box::new(RunOutcome {
                trace,
                nodes: serde_json::Value::Array(nodes),
                transport,
                interrupted,
                recording: opts.out.join("run.mcap"),
            }),
        }
        .into());
    }
    Ok(RunOutcome {
        trace,
        nodes: serde_json::Value::Array(nodes),
        transport,
        interrupted,
        recording: opts.out.join("run.mcap"),
    })
}

/// A run that ended early; carries what was recorded so the caller can still write it.
#[derive(Debug)]
pub struct RunFailed {
    pub message: String,
    pub outcome: Box<RunOutcome>,
}

impl std::fmt::Debug for RunOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOutcome")
            .field("steps", &self.trace.len())
            .field("interrupted", &self.interrupted)
            .finish()
    }
}

impl std::fmt::Display for RunFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for RunFailed {}

/// A node's reported class, as the coordinator's own reading of a child would give it.
fn reported_policy(p: &proto::ProcessReport) -> Option<transport::sched::Policy> {
    (p.scheduling != proto::SchedulingClass::Unknown).then_some(transport::sched::Policy {
        class: p.scheduling,
        priority: i32::from(p.priority),
    })
}

fn process_json(p: &proto::ProcessReport) -> serde_json::Value {
    json!({
        "scheduling": p.scheduling.name(),
        "priority": p.priority,
        "peak_rss_mb": p.peak_rss_kib as f64 / 1024.0,
        "cpu_user_s": p.cpu_user_s,
        "cpu_system_s": p.cpu_system_s,
    })
}

/// One node's cost: the kernel's figures at exit where this coordinator reaped it, else the
/// node's own last report (attached, external and remote nodes).
#[derive(Clone, Copy, Debug, PartialEq)]
struct NodeCost {
    peak_rss_kib: u64,
    cpu_s: f64,
    at_exit: bool,
}

impl NodeCost {
    fn of(
        at_exit: Option<launch::ExitUsage>,
        report: Option<&proto::ProcessReport>,
    ) -> Option<Self> {
        match (at_exit, report) {
            (Some(u), _) => Some(NodeCost {
                peak_rss_kib: u.peak_rss_kib,
                cpu_s: u.cpu_user_s + u.cpu_system_s,
                at_exit: true,
            }),
            // A report without figures (peak 0) is a client that could not read its own.
            (None, Some(p)) if p.peak_rss_kib > 0 => Some(NodeCost {
                peak_rss_kib: p.peak_rss_kib,
                cpu_s: p.cpu_user_s + p.cpu_system_s,
                at_exit: false,
            }),
            _ => None,
        }
    }
}

/// The run's cost: the largest peak RSS of a node, CPU seconds of all nodes, and that per area
/// per simulated second (the bench's figure, for any deployment).
fn cost_json(
    costs: &[NodeCost],
    reported: &[&proto::ProcessReport],
    areas: usize,
    simulated_s: f64,
) -> serde_json::Value {
    let cpu_s: f64 = costs.iter().map(|c| c.cpu_s).sum();
    let peak_kib = costs.iter().map(|c| c.peak_rss_kib).max().unwrap_or(0);
    json!({
        // What the nodes' last statuses say, for comparison: they miss what a node spends
        // closing its session.
        "reported_by_nodes": {
            "nodes": reported.len(),
            "peak_rss_max_node_mb":
                reported.iter().map(|p| p.peak_rss_kib).max().unwrap_or(0) as f64 / 1024.0,
            "cpu_s_nodes": reported.iter().map(|p| p.cpu_user_s + p.cpu_system_s).sum::<f64>(),
        },
        "nodes_reporting": costs.len(),
        // Of those, how many figures are the kernel's at exit (the rest: the node's last status).
        "nodes_at_exit": costs.iter().filter(|c| c.at_exit).count(),
        "peak_rss_max_node_mb": peak_kib as f64 / 1024.0,
        "cpu_s_nodes": cpu_s,
        "cpu_s_per_area_per_sim_s": if areas > 0 && simulated_s > 0.0 {
            cpu_s / (areas as f64 * simulated_s)
        } else {
            0.0
        },
    })
}

/// A node's counters. The wire's three latency percentiles mean measurement-to-command for a
/// plant and the time to compute a command for a controller, so a controller's are named
/// `compute_*` here.
fn counters_json(c: &proto::NodeCounters, role: Role) -> serde_json::Value {
    let mut v = json!({
        "messages_sent": c.messages_sent,
        "messages_received": c.messages_received,
        "decode_errors": c.decode_errors,
        "rejected": c.rejected,
        "stale": c.stale,
        "deadline_overruns": c.deadline_overruns,
        "fallbacks": c.fallbacks,
        "last_step": c.last_step,
        "jitter_p99_s": c.jitter_p99_s,
        "latency_p50_s": c.latency_p50_s,
        "latency_p99_s": c.latency_p99_s,
        "latency_p999_s": c.latency_p999_s,
        "fallback_episodes": c.fallback_episodes,
        // In `ChannelKind` order (measurement, command, frequency), each named.
        "channels": ChannelKind::ALL.iter().map(|k| {
            let mut v = crate::report::counters_json(&c.channels[k.index()]);
            v["channel"] = json!(k.name());
            v
        }).collect::<Vec<_>>(),
    });
    if role == Role::Controller {
        if let Some(map) = v.as_object_mut() {
            for p in ["p50", "p99", "p999"] {
                if let Some(x) = map.remove(&format!("latency_{p}_s")) {
                    map.insert(format!("compute_{p}_s"), x);
                }
            }
        }
    }
    v
}

/// How often the coordinator repeats its last `Recorded` while pacing lockstep plants.
const RECORDED_REPEAT: Duration = Duration::from_millis(50);

/// `RunCommand::Recorded { step }` on the clock key, dropped (not waited for) where a link is
/// full: the coordinator must never wait on a plant that may be waiting for it.
fn publish_recorded(
    session: &zenoh::Session,
    clock: &mut TypedPublisher<RunControl>,
    step: u64,
    step_s: f64,
) -> Result<()> {
    let message = RunControl {
        header: Header::new(
            MessageKind::RunControl,
            Role::Coordinator,
            0,
            clock.next_seq(),
            step,
            step as f64 * step_s,
        ),
        command: RunCommand::Recorded { step },
    };
    clock.put_or_drop(session, &message)?;
    Ok(())
}

/// `step N`, or `no step yet` before the plant's first measurement.
fn plant_at(step: Option<u64>) -> String {
    step.map_or_else(|| "no step yet".to_string(), |k| format!("step {k}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_node_heard_only_in_another_version_is_refused_after_the_grace_not_before() {
        let run = proto::keys::RunId::new("r1").unwrap();
        let status = |version: u8| {
            let mut payload = proto::encode(&NodeStatus {
                header: proto::Header::new(
                    proto::MessageKind::NodeStatus,
                    Role::Plant,
                    2,
                    0,
                    0,
                    0.0,
                ),
                state: NodeState::Ready,
                counters: Default::default(),
                process: Default::default(),
            });
            payload[0] = version;
            Incoming {
                key: keys::status(&run, Role::Plant, 2),
                payload,
                wall_ns: 0,
            }
        };
        let ours = proto::FORMAT_VERSION as u8;
        assert_eq!(foreign_status_version(&status(ours)), None);
        assert_eq!(
            foreign_status_version(&status(ours - 1)),
            Some(("plant-2".to_string(), (ours - 1) as u16))
        );
        // Another key's foreign payload is the subscribers' business, not a node's status.
        let mut meas = status(ours - 1);
        meas.key = keys::measurement(&run, 2);
        assert_eq!(foreign_status_version(&meas), None);

        let long_ago = Instant::now() - FOREIGN_VERSION_GRACE - Duration::from_millis(1);
        let foreign = |since| BTreeMap::from([("plant-2".to_string(), (2u16, since))]);
        let mut reports = BTreeMap::new();
        // Within the grace: not yet.
        assert_eq!(
            foreign_version_refusal(&foreign(Instant::now()), &reports),
            None
        );
        let refusal = foreign_version_refusal(&foreign(long_ago), &reports).unwrap();
        assert!(
            refusal.starts_with("plant-2 speaks wire format version 2"),
            "{refusal}"
        );
        // A readable status of the same node (the foreign one was someone else's put): no.
        reports.insert(
            "plant-2".to_string(),
            NodeReport {
                ready: true,
                ..Default::default()
            },
        );
        assert_eq!(foreign_version_refusal(&foreign(long_ago), &reports), None);
    }

    #[test]
    fn runtime_link_is_unix_only_for_a_run_the_coordinator_configures_and_starts_entirely() {
        let dir = || PathBuf::from("/tmp/lfc-1-0-r1");
        let (auto, tcp, unix) = (LinkSetting::Auto, LinkSetting::Tcp, LinkSetting::Unix);
        assert_eq!(resolve_link(auto, true, true, dir()).unwrap(), Some(dir()));
        assert_eq!(resolve_link(unix, true, true, dir()).unwrap(), Some(dir()));
        assert_eq!(resolve_link(tcp, true, true, dir()).unwrap(), None);
        // Someone else's nodes, or someone else's Zenoh configuration: TCP, and "unix" refused.
        for (chosen_here, starts_every_node) in [(false, true), (true, false), (false, false)] {
            assert_eq!(
                resolve_link(auto, chosen_here, starts_every_node, dir()).unwrap(),
                None
            );
            let e = resolve_link(unix, chosen_here, starts_every_node, dir()).unwrap_err();
            assert!(e.to_string().contains("runtime.link = \"unix\""), "{e}");
        }
        // Socket paths longer than a Unix socket's: TCP under "auto", an error under "unix".
        let deep = PathBuf::from(format!("/tmp/{}/lfc-1-0-r1", "d".repeat(90)));
        assert_eq!(resolve_link(auto, true, true, deep.clone()).unwrap(), None);
        let e = resolve_link(unix, true, true, deep).unwrap_err();
        assert!(e.to_string().contains("more than the 107"), "{e}");
    }

    #[test]
    fn the_loop_delay_is_counted_in_steps_and_the_margin_skipped_for_large_scenarios() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
        let scenario = Scenario::load(&path, &["time.duration_s=40".to_string()]).unwrap();
        let controller = scenario.file.controller.clone();
        // At speed 20 a period is 0.5 ms: 0.2 ms is the next step, 2.6 ms five steps later.
        let latency = json!({"p50_max_over_areas": 0.0002, "p99_max_over_areas": 0.0026,
                             "p999_max_over_areas": 0.02});
        let ld = loop_delay(&scenario, &controller, 20.0, &latency, u64::MAX);
        assert_eq!(ld["command_delay_steps_p50"], 1, "{ld}");
        assert_eq!(ld["command_delay_steps_p99"], 6, "{ld}");
        assert_eq!(ld["command_delay_steps_p999"], 41, "{ld}");
        let margin = ld["delay_margin_steps"].as_u64().expect("a margin");
        assert!((1..64).contains(&margin), "{ld}");
        assert_eq!(ld["p99_within_delay_margin"], 6 <= margin, "{ld}");
        // The same scenario above the size bound: no simulation, the margin said skipped.
        let ld = loop_delay(&scenario, &controller, 20.0, &latency, 1000);
        assert!(ld["delay_margin_steps"].is_null(), "{ld}");
        assert_eq!(ld["delay_margin_simulations"], 0, "{ld}");
        assert!(ld["p99_within_delay_margin"].is_null(), "{ld}");
        assert!(
            ld["delay_margin_error"]
                .as_str()
                .is_some_and(|e| e.starts_with("skipped")),
            "{ld}"
        );
    }

    fn report(peak_rss_kib: u64, cpu_user_s: f64) -> proto::ProcessReport {
        proto::ProcessReport {
            peak_rss_kib,
            cpu_user_s,
            cpu_system_s: 0.5,
            ..Default::default()
        }
    }

    #[test]
    fn a_node_costs_what_the_kernel_counted_at_exit_else_what_it_reported() {
        let exit = launch::ExitUsage {
            peak_rss_kib: 20_480,
            cpu_user_s: 3.0,
            cpu_system_s: 1.0,
        };
        let late = report(19_456, 2.5);
        let spawned = NodeCost::of(Some(exit), Some(&late)).unwrap();
        assert_eq!(
            (spawned.peak_rss_kib, spawned.cpu_s, spawned.at_exit),
            (20_480, 4.0, true)
        );
        let attached = NodeCost::of(None, Some(&late)).unwrap();
        assert_eq!(
            (attached.peak_rss_kib, attached.cpu_s, attached.at_exit),
            (19_456, 3.0, false)
        );
        // A client that could not read its own figures says 0: no cost rather than a wrong one.
        assert_eq!(NodeCost::of(None, Some(&report(0, 0.0))), None);
        assert_eq!(NodeCost::of(None, None), None);

        let cost = cost_json(&[spawned, attached], &[&late, &late], 2, 10.0);
        assert_eq!(cost["nodes_reporting"], 2);
        assert_eq!(cost["nodes_at_exit"], 1);
        assert_eq!(cost["peak_rss_max_node_mb"], 20.0);
        assert_eq!(cost["cpu_s_nodes"], 7.0);
        assert_eq!(cost["cpu_s_per_area_per_sim_s"], 0.35);
        assert_eq!(cost["reported_by_nodes"]["nodes"], 2);
        assert_eq!(cost["reported_by_nodes"]["peak_rss_max_node_mb"], 19.0);
        assert_eq!(cost["reported_by_nodes"]["cpu_s_nodes"], 6.0);
    }
}
