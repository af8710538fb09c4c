//! The networked controller node: one area's control law as its own process.
//!
//! Subscribes to its own area's measurement key and the clock only (plus the liveliness tokens
//! of the coordinator, for orphan protection, and of its own plant, to report `Ready` once the
//! direct link to it exists). Event-driven in both modes: on `Measurement(k)` with
//! `k < end_step` the measurement enters the emulated measurement channel and
//! `ControllerCore::command_for_step(k)` (the same call the simulator makes: stale detection,
//! hold or extrapolation, integrator freeze) gives mu, published with `GovernorCommand::reply_to`.
//! Channel ticks are steps in lockstep and wall nanoseconds in real time. A measurement of a
//! step already answered (a lockstep plant re-publishing after a stall) is answered from the
//! cache, without advancing the law. Compute time is reported as the `latency_*` percentiles.
//! With `lockstep_in_callbacks` a lockstep measurement, and with `realtime_in_callbacks` a
//! real-time one, is answered inside its subscriber callback (`transport::Shared`), not on the
//! node thread.
//!
//! A controller started while a run is in progress (restarted after a crash) fetches the
//! `Start` it missed from the coordinator's queryable on the clock key, aligns its law to the
//! first measurement it gets (bumpless for PI, on the sliding surface for GITSMC) and answers
//! from there; its command seq starts from its wall clock so the plant accepts the new process.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use plant_node::model::{AreaModel, AreaState};
use proto::{
    keys, GovernorCommand, Header, Measurement, MessageKind, NodeCounters, NodeState, NodeStatus,
    Role, RunCommand, RunControl, RunId,
};
use serde::{Deserialize, Serialize};
use transport::{Delivery, RxCounters, Samples, Shared, TypedPublisher, ZenohArgs};
use zenoh::Session;

use crate::input::ControllerCore;
use crate::laws::{build_law, ControllerConfig};
use proto::{ChannelCounters, ChannelKind, CHANNEL_KINDS};
use transport::channel::{AreaChannels, Resilience};

pub use plant_node::runtime::{Outcome, FINISH_GRACE, STATUS_PERIOD};

fn default_startup_timeout_s() -> f64 {
    60.0
}

/// Configuration of one controller node, written as JSON by the coordinator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// A misspelt field in a hand-written config must not silently take its default.
#[serde(deny_unknown_fields)]
pub struct ControllerNodeConfig {
    pub run_id: String,
    /// 0-based area index, `area_index` in the file (see `PlantNodeConfig::area`): wire area =
    /// area + 1.
    #[serde(rename = "area_index")]
    pub area: usize,
    /// The nominal model the law is designed from.
    pub nominal: AreaModel,
    pub controller: ControllerConfig,
    pub step_s: f64,
    #[serde(default = "default_startup_timeout_s")]
    pub startup_timeout_s: f64,
    /// Emulated impairments of the channels this area receives (the controller uses
    /// `measurement`).
    #[serde(default)]
    pub channels: AreaChannels,
    #[serde(default)]
    pub resilience: Resilience,
    /// Lockstep: answer measurements inside the subscriber callback, on the session's I/O
    /// thread, instead of handing them to the node thread. Safe because a command goes to the
    /// plant, which waits for it, and to the recorder only while it paces the plants
    /// (`RunCommand::Recorded`; see `transport::Shared`); the launcher sets it with
    /// `runtime.dispatch = "auto"`.
    #[serde(default)]
    pub lockstep_in_callbacks: bool,
    /// Real time: answer measurements inside the subscriber callback too. Safe because the
    /// command goes to the plant and the recorder, whose I/O threads never wait for their node
    /// threads in real time (a realtime plant takes its inputs in callbacks or queues them), so
    /// the link drains while the peer runs; with `batched_puts` a callback's one command per
    /// measurement never needs a second queue slot. The launcher sets both with
    /// `runtime.dispatch = "auto"`.
    #[serde(default)]
    pub realtime_in_callbacks: bool,
    /// Publish without Zenoh's express flag (see the plant's `batched_puts`); the launcher sets
    /// it with `lockstep_in_callbacks` for lockstep runs.
    #[serde(default)]
    pub batched_puts: bool,
    /// The process's scheduling class (see the plant's `scheduling`).
    #[serde(default)]
    pub scheduling: transport::sched::Scheduling,
}

impl ControllerNodeConfig {
    pub fn from_file(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading controller config {}", path.display()))?;
        let config: Self = serde_json::from_str(&text)
            .with_context(|| format!("parsing controller config {}", path.display()))?;
        if let Some(problem) =
            transport::node_timing_problem(config.step_s, config.startup_timeout_s)
        {
            anyhow::bail!("controller config {}: {problem}", path.display());
        }
        Ok(config)
    }

    pub fn wire_area(&self) -> anyhow::Result<u16> {
        u16::try_from(self.area + 1).context("area index does not fit the wire's u16")
    }
}

enum Event {
    Measurement(Measurement),
    Clock(RunControl),
    Liveliness(Role, bool),
    /// From a callback that answered inline: the last step was answered, or answering failed.
    Wake,
}

struct Controller {
    wire: u16,
    step_s: f64,
    core: ControllerCore,
    /// Real time: channel ticks are wall nanoseconds since this instant.
    realtime_t0: Option<Instant>,
    /// Joined a run in progress: align the law to the first measurement.
    align_on_first: bool,
    cmd: TypedPublisher<GovernorCommand>,
    status: TypedPublisher<NodeStatus>,
    rx: Arc<RxCounters>,
    sent: Arc<AtomicU64>,
    local_rejected: u64,
    local_stale: u64,
    compute: Samples,
    /// (step, mu) of the last measurement answered.
    last: Option<(u64, f64)>,
    /// Start window [first_step, end_step).
    window: Option<(u64, u64)>,
    plant_alive: bool,
    run_started: bool,
    /// seq of the Start this run began with.
    start_seq: Option<u64>,
    /// Set by a measurement answered inline (lockstep): the run's last step was answered.
    answered_last: bool,
    /// The first error of an answer given inline, for the node thread to return.
    inline_failure: Option<anyhow::Error>,
}

enum Control {
    Continue,
    /// The last step of the run was answered.
    Done,
    Exit(Outcome),
}

impl Controller {
    fn counters(&self) -> NodeCounters {
        let (p50, p99, p999) = self.compute.percentiles();
        NodeCounters {
            messages_sent: self.sent.load(Ordering::Relaxed),
            messages_received: self.rx.received(),
            decode_errors: self.rx.decode_errors(),
            rejected: self.rx.rejected() + self.local_rejected,
            stale: self.rx.stale() + self.local_stale,
            deadline_overruns: 0,
            // The controller's fallbacks: steps answered with a stale (held or extrapolated)
            // measurement.
            fallbacks: self.core.stale_counters().stale_steps,
            last_step: self.last.map(|(s, _)| s).unwrap_or(0),
            jitter_p99_s: 0.0,
            latency_p50_s: p50,
            latency_p99_s: p99,
            latency_p999_s: p999,
            fallback_episodes: self.core.stale_counters().stale_spells,
            channels: {
                let mut c = [ChannelCounters::default(); CHANNEL_KINDS];
                c[ChannelKind::Measurement.index()] = self.core.channel_counters();
                c
            },
        }
    }

    fn publish_status(&mut self, state: NodeState) {
        let step = self.last.map(|(s, _)| s).unwrap_or(0);
        let msg = NodeStatus {
            header: Header::new(
                MessageKind::NodeStatus,
                Role::Controller,
                self.wire,
                self.status.next_seq(),
                step,
                step as f64 * self.step_s,
            ),
            state,
            counters: self.counters(),
            process: transport::sched::process_report(),
        };
        if let Err(e) = self.status.put(&msg) {
            tracing::warn!("status: {e}");
        }
    }

    fn answer(&mut self, meas: &Measurement) -> anyhow::Result<Control> {
        let Some((first_step, end_step)) = self.window else {
            unreachable!("measurements are answered only after Start")
        };
        let step = meas.header.step;
        if meas.header.role != Role::Plant || step < first_step {
            self.local_rejected += 1;
            return Ok(Control::Continue);
        }
        if step >= end_step {
            // x(end_step) is published for the record only.
            return Ok(Control::Done);
        }
        let mu = match self.last {
            Some((s, mu)) if s == step => {
                // A re-published measurement: answer again without advancing the law.
                mu
            }
            Some((s, _)) if step < s => {
                self.local_stale += 1;
                return Ok(Control::Continue);
            }
            _ => {
                let x = AreaState::from(meas.state);
                if self.align_on_first {
                    self.align_on_first = false;
                    self.core.align_to(&x, meas.applied_command_pu);
                    tracing::info!(
                        "area {}: joined the run at step {step}; law aligned to the applied command {:.6} pu",
                        self.wire,
                        meas.applied_command_pu
                    );
                }
                let tick = match self.realtime_t0 {
                    Some(t0) => t0.elapsed().as_nanos() as u64,
                    None => step,
                };
                let t = Instant::now();
                self.core.offer(step, tick, x);
                let mu = self.core.command_for_step(step, tick);
                self.compute.record(t.elapsed().as_secs_f64());
                mu
            }
        };
        self.last = Some((step, mu));
        let reply = GovernorCommand::reply_to(meas, Role::Controller, self.cmd.next_seq(), mu);
        if reply.mu_pu.is_finite() {
            self.cmd.put(&reply)?;
        } else {
            tracing::error!(
                "area {}: the law produced a non-finite command at step {step}",
                self.wire
            );
            bail!("non-finite command at step {step}");
        }
        Ok(if step + 1 >= end_step {
            Control::Done
        } else {
            Control::Continue
        })
    }

    /// A measurement answered inside its callback (lockstep, inline): true if the node thread
    /// has something to do (the last step was answered, or answering failed).
    fn answer_inline(&mut self, meas: Measurement) -> bool {
        if self.inline_failure.is_some() {
            return true;
        }
        // After the last step too: a re-published measurement is answered from the cache.
        match self.answer(&meas) {
            Ok(Control::Continue) => self.answered_last,
            Ok(_) => {
                self.answered_last = true;
                true
            }
            Err(e) => {
                self.inline_failure = Some(e);
                true
            }
        }
    }

    fn handle(&mut self, event: Event, pending: &mut Vec<Measurement>) -> anyhow::Result<Control> {
        match event {
            Event::Measurement(m) => {
                if self.window.is_some() {
                    return self.answer(&m);
                }
                // Before Start (Start may arrive after the plant's first measurement, or this
                // controller joins a run in progress): keep the newest 64, the oldest go.
                if pending.len() >= 64 {
                    pending.remove(0);
                    self.local_stale += 1;
                }
                pending.push(m);
            }
            Event::Clock(rc) => match rc.command {
                RunCommand::Stop { reason } => {
                    tracing::info!("area {}: Stop ({reason:?})", self.wire);
                    return Ok(Control::Exit(Outcome::Stopped(reason)));
                }
                RunCommand::Start { .. } => {
                    // Handled by the startup loop. The same Start again (it came both from the
                    // queryable and from the clock key) is no news; another one is refused.
                    if self.start_seq != Some(rc.header.seq) {
                        self.local_rejected += 1;
                    }
                }
                // For the plants' pacing; a controller only answers what they measure.
                RunCommand::Recorded { .. } => {}
            },
            Event::Liveliness(Role::Coordinator, alive) => {
                if !alive && self.run_started {
                    tracing::error!("area {}: the coordinator went away", self.wire);
                    return Ok(Control::Exit(Outcome::Orphaned));
                }
            }
            Event::Liveliness(_, alive) => self.plant_alive = alive,
            Event::Wake => {
                if let Some(e) = self.inline_failure.take() {
                    return Err(e);
                }
                if self.answered_last {
                    return Ok(Control::Done);
                }
            }
        }
        Ok(Control::Continue)
    }
}

/// Opens a session from `args`, runs the controller, closes the session.
pub fn run(config: &ControllerNodeConfig, args: &ZenohArgs) -> anyhow::Result<Outcome> {
    let session = transport::open_session(args)?;
    let result = run_with_session(config, &session);
    transport::close_session(session);
    result
}

/// Runs the controller node on an open session until the run ends.
pub fn run_with_session(
    config: &ControllerNodeConfig,
    session: &Session,
) -> anyhow::Result<Outcome> {
    let run = RunId::new(config.run_id.clone())
        .map_err(|e| anyhow::anyhow!("run id {:?}: {e}", config.run_id))?;
    let wire = config.wire_area()?;
    let law = build_law(
        &config.controller,
        &config.nominal,
        config.step_s,
        config.area,
    )
    .map_err(|e| anyhow::anyhow!("area {wire}: controller design failed: {e}"))?;
    // Rebuilt for the run's time mode at Start.
    let core = ControllerCore::new(
        law,
        config.channels.measurement.clone(),
        config.resilience.clone(),
        config.area,
        config.step_s,
        1.0 / config.step_s,
    );

    let (tx, events) = mpsc::channel::<Event>();
    let rx = RxCounters::new();
    let sent = Arc::new(AtomicU64::new(0));
    let shared: Arc<Shared<Controller>> = Shared::new();
    let route = {
        let shared = shared.clone();
        move |m: Measurement| match shared.route(m, Controller::answer_inline) {
            Ok(false) => Delivery::Handled,
            Ok(true) => Delivery::Queue(Event::Wake),
            Err(m) => Delivery::Queue(Event::Measurement(m)),
        }
    };
    let subscribers = vec![
        transport::subscribe_routed::<Measurement, _, _>(
            session,
            &keys::measurement(&run, wire),
            rx.clone(),
            tx.clone(),
            route,
        )?,
        transport::subscribe::<RunControl, _, _>(
            session,
            &keys::clock(&run),
            rx.clone(),
            tx.clone(),
            |rc| Some(Event::Clock(rc)),
        )?,
    ];
    let liveliness = vec![
        transport::watch_liveliness(
            session,
            &keys::alive(&run, Role::Coordinator, 0),
            tx.clone(),
            |alive| Event::Liveliness(Role::Coordinator, alive),
        )?,
        transport::watch_liveliness(
            session,
            &keys::alive(&run, Role::Plant, wire),
            tx.clone(),
            |alive| Event::Liveliness(Role::Plant, alive),
        )?,
    ];
    drop(tx);
    let express = !config.batched_puts;
    let mut cmd = TypedPublisher::declare_with_express(
        session,
        &keys::command(&run, wire),
        sent.clone(),
        express,
    )?;
    // Microseconds of wall clock: increasing across a restart of this process.
    cmd.start_seq_at(transport::wall_ns() / 1000);
    let status = TypedPublisher::declare_with_express(
        session,
        &keys::status(&run, Role::Controller, wire),
        sent.clone(),
        express,
    )?;
    let _token = transport::declare_token(session, &keys::alive(&run, Role::Controller, wire))?;

    let ctl = Controller {
        wire,
        step_s: config.step_s,
        core,
        realtime_t0: None,
        align_on_first: false,
        cmd,
        status,
        rx,
        sent,
        local_rejected: 0,
        local_stale: 0,
        compute: Samples::with_capacity(0),
        last: None,
        window: None,
        plant_alive: false,
        run_started: false,
        start_seq: None,
        answered_last: false,
        inline_failure: None,
    };
    shared.install(ctl);
    let result = run_controller(&shared, &events, config, session, &run);
    let mut ctl = shared.work();
    let state = match &result {
        Ok(o) if o.exit_code() == 0 => NodeState::Finished,
        _ => NodeState::Failed,
    };
    ctl.publish_status(state);
    std::thread::sleep(Duration::from_millis(50));
    drop(subscribers);
    drop(liveliness);
    result
}

fn run_controller(
    shared: &Shared<Controller>,
    events: &Receiver<Event>,
    config: &ControllerNodeConfig,
    session: &Session,
    run: &RunId,
) -> anyhow::Result<Outcome> {
    // Inline is off outside the lockstep loop: callbacks queue, so holding the lock while
    // waiting for events is fine there.
    let mut guard = shared.lock();
    let ctl: &mut Controller = &mut guard;
    let startup_deadline =
        Instant::now() + Duration::from_secs_f64(config.startup_timeout_s.max(0.0));
    let mut next_status = Instant::now();
    // The first query as soon as measurements come in without a Start (then every 500 ms).
    let mut next_fetch = Instant::now();
    let mut pending = Vec::new();
    loop {
        // A run already in progress answers on the clock key's queryable.
        if Instant::now() >= next_fetch && !pending.is_empty() {
            next_fetch = Instant::now() + Duration::from_millis(500);
            if let Some(rc) = transport::fetch_latest::<RunControl>(
                session,
                &keys::clock(run),
                Duration::from_millis(300),
            ) {
                if matches!(rc.command, RunCommand::Start { .. }) {
                    ctl.align_on_first = pending
                        .iter()
                        .all(|m: &Measurement| m.header.step > rc.header.step);
                    if begin_run(ctl, &rc, config)? {
                        break;
                    }
                }
            }
        }
        if transport::shutdown_requested() {
            return Ok(Outcome::Interrupted);
        }
        let now = Instant::now();
        if now >= startup_deadline {
            tracing::error!(
                "area {}: no Start within {} s (startup_timeout_s)",
                ctl.wire,
                config.startup_timeout_s
            );
            return Ok(Outcome::StartupTimeout);
        }
        if now >= next_status {
            let state = if ctl.plant_alive {
                NodeState::Ready
            } else {
                NodeState::Starting
            };
            ctl.publish_status(state);
            next_status = now + STATUS_PERIOD;
        }
        match events.recv_timeout(Duration::from_millis(50)) {
            Ok(Event::Clock(rc)) if matches!(rc.command, RunCommand::Start { .. }) => {
                if begin_run(ctl, &rc, config)? {
                    break;
                }
            }
            Ok(ev) => {
                if let Control::Exit(o) = ctl.handle(ev, &mut pending)? {
                    return Ok(o);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => bail!("event channel closed"),
        }
    }
    ctl.publish_status(NodeState::Running);
    if ctl.align_on_first {
        // Only the newest measurement matters to a late joiner.
        pending.sort_by_key(|m| m.header.step);
        let newest = pending.pop();
        pending.clear();
        pending.extend(newest);
    }
    let mut done = false;
    for m in std::mem::take(&mut pending) {
        match ctl.answer(&m)? {
            Control::Done => done = true,
            Control::Exit(o) => return Ok(o),
            Control::Continue => {}
        }
    }
    // From here measurements are answered in their callback (lockstep, and real time with
    // `realtime_in_callbacks`). A measurement queued just before can be overtaken only while
    // the plant does not wait for us (its fallback, or real time); it is then counted stale and
    // the newer one answered.
    let inline = !done
        && match ctl.realtime_t0 {
            None => config.lockstep_in_callbacks,
            Some(_) => config.realtime_in_callbacks,
        };
    shared.release(guard, inline);
    let mut next_status = Instant::now() + Duration::from_secs(1);
    let answered = (|| {
        while !done {
            if transport::shutdown_requested() {
                return Ok(Some(Outcome::Interrupted));
            }
            // Never wait with the lock held: inline callbacks need it.
            let event = events.recv_timeout(Duration::from_millis(50));
            let mut ctl = shared.work();
            match event {
                Ok(ev) => match ctl.handle(ev, &mut pending)? {
                    Control::Done => done = true,
                    Control::Exit(o) => return Ok(Some(o)),
                    Control::Continue => {}
                },
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("event channel closed"),
            }
            let now = Instant::now();
            if now >= next_status {
                ctl.publish_status(NodeState::Running);
                next_status = now + Duration::from_secs(1);
            }
            shared.release(ctl, inline && !done);
        }
        Ok(None)
    })();
    let mut guard = shared.work();
    if let Some(outcome) = answered? {
        return Ok(outcome);
    }
    let ctl: &mut Controller = &mut guard;
    let c = ctl.counters();
    tracing::info!(
        "area {}: answered up to step {}; sent {} received {} decode_errors {} rejected {} stale {} \
         compute p50 {:.2} us p99 {:.2} us p99.9 {:.2} us",
        ctl.wire,
        c.last_step,
        c.messages_sent,
        c.messages_received,
        c.decode_errors,
        c.rejected,
        c.stale,
        c.latency_p50_s * 1e6,
        c.latency_p99_s * 1e6,
        c.latency_p999_s * 1e6
    );
    ctl.publish_status(NodeState::Finished);
    // Keep answering re-published measurements until Stop, the coordinator leaving, or the grace.
    let grace_end = Instant::now() + FINISH_GRACE;
    loop {
        if transport::shutdown_requested() {
            return Ok(Outcome::Completed);
        }
        let left = grace_end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(Outcome::Completed);
        }
        match events.recv_timeout(left.min(Duration::from_millis(50))) {
            Ok(Event::Clock(RunControl {
                command: RunCommand::Stop { .. },
                ..
            })) => return Ok(Outcome::Completed),
            Ok(Event::Liveliness(Role::Coordinator, false)) => return Ok(Outcome::Completed),
            Ok(Event::Measurement(m)) => {
                ctl.answer(&m)?;
            }
            Ok(_) | Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(Outcome::Completed),
        }
    }
}

/// Takes `Start`: checks it, sets the window, rebuilds the measurement channel for the run's
/// time mode. Returns true when the run begins.
fn begin_run(
    ctl: &mut Controller,
    rc: &RunControl,
    config: &ControllerNodeConfig,
) -> anyhow::Result<bool> {
    let RunCommand::Start {
        end_step,
        step_s,
        speed_factor,
    } = rc.command
    else {
        return Ok(false);
    };
    if step_s != config.step_s {
        bail!(
            "Start has step_s {step_s} but this controller was configured with {}",
            config.step_s
        );
    }
    let first = rc.header.step;
    ctl.window = Some((first, end_step));
    ctl.compute = Samples::with_capacity(
        ((end_step - first) as usize + 16).min(transport::SAMPLES_PREALLOCATED_MAX),
    );
    ctl.run_started = true;
    ctl.start_seq = Some(rc.header.seq);
    let law = build_law(
        &config.controller,
        &config.nominal,
        config.step_s,
        config.area,
    )
    .map_err(|e| anyhow::anyhow!("area {}: controller design failed: {e}", ctl.wire))?;
    let ticks_per_s = if speed_factor > 0.0 {
        ctl.realtime_t0 = Some(Instant::now());
        1e9 / speed_factor
    } else {
        1.0 / config.step_s
    };
    ctl.core = ControllerCore::new(
        law,
        config.channels.measurement.clone(),
        config.resilience.clone(),
        config.area,
        config.step_s,
        ticks_per_s,
    );
    tracing::info!("area {}: Start steps {first}..{end_step}", ctl.wire);
    Ok(true)
}
