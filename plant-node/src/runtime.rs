//! The networked plant node: one area's physics as its own process, talking Zenoh.
//!
//! Per run: declare subscribers (own command, neighbours' frequencies, own disturbance, clock,
//! liveliness of the coordinator, the own controller and the neighbour plants), declare the
//! liveliness token, then publish `NodeStatus` every 100 ms (`Starting` until the controller's
//! and every neighbour's token is visible, so that the direct peer links exist, then `Ready`)
//! until `RunControl::Start`.
//!
//! - Lockstep (`speed_factor == 0`): publish x(k); wait for the command answering x(k), the df(k)
//!   of every neighbour and d(k); step exactly as the in-process simulator does
//!   (`applied_command`, `neighbour_coupling` by area index, `AreaStepper::step`); repeat until
//!   x(end_step) is published. Stalled for a second, the node re-publishes x(k) and df(k) (same
//!   step, new seq): the controller answers a repeated step from its cache without advancing its
//!   law, neighbours ignore a df they already hold. With `lockstep_in_callbacks` the step is
//!   taken inside the callback of the input that completes it (`transport::Shared`), and the
//!   node thread only sends record blocks, watches for stalls and handles the rest. With
//!   `recorder_window_steps` the plant also waits for the recorder: no step beyond its last
//!   `RunCommand::Recorded` plus the window (a wait that is not a stall).
//! - Real time (`speed_factor > 0`): a tick every `step_s / speed_factor` wall seconds (sleep to
//!   an absolute deadline, no spinning); each tick steps with the latest command,
//!   the latest df of each neighbour and d(k) (or the last disturbance held, counted `stale`).
//!   With `realtime_in_callbacks` the command and the shares enter their channels in the
//!   callbacks, and the node thread wakes only at its deadlines.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use proto::{
    keys, DisturbanceBlock, FrequencyShare, GovernorCommand, Header, Measurement, MeasurementBlock,
    MessageKind, NodeCounters, NodeState, NodeStatus, Role, RunCommand, RunControl, RunId,
    StopReason,
};
use serde::{Deserialize, Serialize};
use transport::{Delivery, RxCounters, Samples, Shared, TypedPublisher, ZenohArgs};
use zenoh::Session;

use crate::inputs::{CommandInput, NeighbourInputs};
use crate::model::{state_index, AreaModel};
use crate::stepper::{AreaStepper, Nonlinearities, PlantState, StepInput};
use proto::{ChannelCounters, ChannelKind, CommandStatus, CHANNEL_KINDS};
use transport::channel::{AreaChannels, Resilience};

fn default_startup_timeout_s() -> f64 {
    60.0
}

/// How long a node waits for `Stop` after it reported `Finished`.
pub const FINISH_GRACE: Duration = Duration::from_secs(5);
/// Period of `Ready` (and `Running`) status messages.
pub const STATUS_PERIOD: Duration = Duration::from_millis(100);
/// A lockstep plant stalled this long re-publishes its measurement and frequency.
pub const LOCKSTEP_RESEND_AFTER: Duration = Duration::from_secs(1);
/// With `record_blocks`: most measurements in one `MeasurementBlock`...
pub const RECORD_BLOCK_MEASUREMENTS: usize = 128;
/// ... and the longest wall time a measurement waits in the open block (so a realtime run's
/// recorder, and the coordinator's progress and stall watch, stay within this of the plant).
pub const RECORD_BLOCK_MAX_AGE: Duration = Duration::from_millis(50);
const _: () = assert!(RECORD_BLOCK_MEASUREMENTS <= proto::MAX_BLOCK_MEASUREMENTS);

/// Configuration of one plant node, written as JSON by the coordinator (`--config FILE`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
// A misspelt field in a hand-written config must not silently take its default.
#[serde(deny_unknown_fields)]
pub struct PlantNodeConfig {
    pub run_id: String,
    /// 0-based area index, `area_index` in the file because every other place a user reads
    /// (scenario files, `--area`, logs, summaries, the wire) counts areas from 1: wire area =
    /// area + 1.
    #[serde(rename = "area_index")]
    pub area: usize,
    /// The true plant model of this area.
    pub model: AreaModel,
    pub step_s: f64,
    #[serde(default)]
    pub nonlinear: Nonlinearities,
    #[serde(default = "default_startup_timeout_s")]
    pub startup_timeout_s: f64,
    /// Emulated impairments of the channels this area receives (the plant uses `command` and
    /// `frequency`).
    #[serde(default)]
    pub channels: AreaChannels,
    #[serde(default)]
    pub resilience: Resilience,
    /// Also send every measurement to the recorder in `MeasurementBlock`s on
    /// `area/<i>/record` (`runtime.record = "blocks"`), flushed every
    /// [`RECORD_BLOCK_MEASUREMENTS`] steps, after [`RECORD_BLOCK_MAX_AGE`], and on every exit.
    #[serde(default)]
    pub record_blocks: bool,
    /// Lockstep: handle commands and neighbour shares inside the subscriber callbacks, on the
    /// session's I/O thread, instead of handing them to the node thread (about 30 % less CPU
    /// per step). Only safe when every put from a callback finds queue room: everything this
    /// plant puts per step goes to peers that pace it (its controller, its neighbours, and the
    /// recorder through `recorder_window_steps`, or nothing to the recorder with
    /// `record_blocks`), and with `batched_puts` (see `transport::Shared`). The launcher sets
    /// the three together with `runtime.dispatch = "auto"`.
    #[serde(default)]
    pub lockstep_in_callbacks: bool,
    /// Real time: take commands and neighbour shares into their channels inside the subscriber
    /// callbacks (stamped with their arrival time there), so that the node thread wakes once
    /// per tick instead of once per message. The step itself stays on the node thread, at its
    /// deadline. Needs `batched_puts`: the node thread puts under the lock a callback may be
    /// waiting for (see `transport::Shared`). The launcher sets both with
    /// `runtime.dispatch = "auto"`.
    #[serde(default)]
    pub realtime_in_callbacks: bool,
    /// Lockstep: publish no step more than this many steps beyond the last
    /// `RunCommand::Recorded` of the recorder (0: not paced). With a recorder that subscribes
    /// to the per-step messages (`runtime.record = "all"` or `"measurements"`) this bounds what
    /// the plant has sent it and it has not yet handled, which is what makes stepping inside
    /// the callbacks safe there too (see `transport::Shared`); the launcher sets it with
    /// `lockstep_in_callbacks` for those recordings.
    #[serde(default)]
    pub recorder_window_steps: u64,
    /// Publish without Zenoh's express flag, so that messages put while the link's transmit
    /// task has not run yet share a batch instead of taking one of the queue's two slots each
    /// (`transport::TypedPublisher::declare_with_express`). The launcher sets it with
    /// `lockstep_in_callbacks` for lockstep runs: a callback must never wait for queue space.
    #[serde(default)]
    pub batched_puts: bool,
    /// The process's scheduling class, applied before the session opens (the launcher
    /// resolves `runtime.scheduling`: by default the class the node was started with).
    #[serde(default)]
    pub scheduling: transport::sched::Scheduling,
}

impl PlantNodeConfig {
    /// Reads and parses a JSON config file.
    pub fn from_file(path: &std::path::Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading plant config {}", path.display()))?;
        let config: Self = serde_json::from_str(&text)
            .with_context(|| format!("parsing plant config {}", path.display()))?;
        if let Some(problem) =
            transport::node_timing_problem(config.step_s, config.startup_timeout_s)
        {
            anyhow::bail!("plant config {}: {problem}", path.display());
        }
        Ok(config)
    }

    pub fn wire_area(&self) -> anyhow::Result<u16> {
        u16::try_from(self.area + 1).context("area index does not fit the wire's u16")
    }
}

/// How a node run ended (errors are returned as `Err`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Ran to `end_step`, then got `Stop` or the grace period passed.
    Completed,
    /// `RunControl::Stop` before the end.
    Stopped(StopReason),
    /// SIGINT / SIGTERM / SIGHUP.
    Interrupted,
    /// The coordinator's liveliness token went away during the run.
    Orphaned,
    /// No `Start` within `startup_timeout_s`.
    StartupTimeout,
}

impl Outcome {
    /// Process exit code: 0 for completion and `Stop`, non-zero otherwise.
    pub fn exit_code(self) -> i32 {
        match self {
            Outcome::Completed | Outcome::Stopped(_) => 0,
            Outcome::Interrupted => 130,
            Outcome::Orphaned => 3,
            Outcome::StartupTimeout => 2,
        }
    }

    fn final_state(self) -> NodeState {
        match self {
            Outcome::Completed | Outcome::Stopped(_) => NodeState::Finished,
            _ => NodeState::Failed,
        }
    }
}

/// What the subscriber callbacks hand to the node thread.
enum Event {
    Command(GovernorCommand, u64),
    Frequency(usize, FrequencyShare),
    Disturbance(DisturbanceBlock),
    Clock(RunControl),
    /// (role, wire index, alive)
    Liveliness(Role, u16, bool),
    /// From a callback that stepped inline: there are record blocks to send, the run is done,
    /// or stepping failed.
    Wake,
}

const RING: usize = 8;

/// Values per step for the few steps around the current one, without allocation.
#[derive(Clone, Copy)]
struct Ring {
    slots: [Option<(u64, f64)>; RING],
}

impl Ring {
    fn new() -> Self {
        Ring {
            slots: [None; RING],
        }
    }
    fn insert(&mut self, step: u64, value: f64) {
        self.slots[(step % RING as u64) as usize] = Some((step, value));
    }
    fn get(&self, step: u64) -> Option<f64> {
        match self.slots[(step % RING as u64) as usize] {
            Some((s, v)) if s == step => Some(v),
            _ => None,
        }
    }
}

struct Publishers {
    meas: TypedPublisher<Measurement>,
    freq: TypedPublisher<FrequencyShare>,
    status: TypedPublisher<NodeStatus>,
}

/// The measurements not yet sent to the recorder, and since when the oldest has waited.
struct RecordBlock {
    /// With `record_blocks` only.
    enabled: bool,
    measurements: Vec<Measurement>,
    opened: Option<Instant>,
    /// The step of the newest measurement taken into any block. A stalled step's
    /// re-publication must not be recorded twice, and the block that held the first one may
    /// already have closed (full, or older than [`RECORD_BLOCK_MAX_AGE`] when it was added).
    newest_step: Option<u64>,
    /// Closed blocks the node thread has not sent yet ([`RecordSender`]).
    outbox: Vec<Vec<Measurement>>,
}

impl RecordBlock {
    /// Keeps `meas` (once per step: a stalled step's re-publication was kept already) and
    /// closes the block when it is full or, at `now`, old enough.
    fn add(&mut self, meas: Measurement, now: Instant) {
        if !self.enabled
            || self
                .newest_step
                .is_some_and(|newest| newest >= meas.header.step)
        {
            return;
        }
        self.newest_step = Some(meas.header.step);
        self.measurements.push(meas);
        let opened = *self.opened.get_or_insert(now);
        if self.measurements.len() >= RECORD_BLOCK_MEASUREMENTS
            || now.duration_since(opened) >= RECORD_BLOCK_MAX_AGE
        {
            self.close();
        }
    }

    /// Moves the open block, if any, to the outbox; the node thread sends it. Also called on
    /// every exit path: a run keeps what it measured.
    fn close(&mut self) {
        self.opened = None;
        if !self.measurements.is_empty() {
            let full = std::mem::replace(
                &mut self.measurements,
                Vec::with_capacity(RECORD_BLOCK_MEASUREMENTS),
            );
            self.outbox.push(full);
        }
    }
}

/// Closed record blocks waiting in the outbox beyond which a lockstep plant stops stepping
/// until the node thread has sent them (bounds memory if the recorder falls behind).
const RECORD_OUTBOX_MAX: usize = 4;

/// The recorder's publisher. Only the node thread puts with it, never a callback: the recorder
/// is no lockstep partner and may lag (see `transport::Shared`).
struct RecordSender {
    wire: u16,
    publisher: TypedPublisher<MeasurementBlock>,
}

impl RecordSender {
    fn send(&mut self, blocks: Vec<Vec<Measurement>>) -> anyhow::Result<()> {
        for measurements in blocks {
            let Some(first) = measurements.first() else {
                continue;
            };
            let header = Header::new(
                MessageKind::MeasurementBlock,
                Role::Plant,
                self.wire,
                self.publisher.next_seq(),
                first.header.step,
                first.header.sim_time_s,
            );
            self.publisher.put(&MeasurementBlock {
                header,
                measurements,
            })?;
        }
        Ok(())
    }
}

/// Sends whatever record blocks the plant has closed (node thread only).
fn send_records(plant: &mut Plant, record: &mut Option<RecordSender>) -> anyhow::Result<()> {
    let blocks = std::mem::take(&mut plant.record_block.outbox);
    match record {
        Some(r) => r.send(blocks),
        None => Ok(()),
    }
}

/// Where a lockstep run stands: x(k) with k = `Plant::k`.
struct LockstepProgress {
    x: PlantState,
    end_step: u64,
    /// Since the last step (or re-publication): a stall re-publishes after
    /// [`LOCKSTEP_RESEND_AFTER`].
    waiting_since: Instant,
    /// The first error of a step taken inside a callback, for the node thread to return.
    failure: Option<anyhow::Error>,
    /// Newest step the recorder reported recorded (`RunCommand::Recorded`), or the first step.
    recorded_step: u64,
    /// [`PlantNodeConfig::recorder_window_steps`]; 0 = not paced.
    recorder_window_steps: u64,
}

impl LockstepProgress {
    /// Whether step `k` -> `k + 1` has to wait for the recorder.
    fn held_by_recorder(&self, k: u64) -> bool {
        self.recorder_window_steps > 0 && k >= self.recorded_step + self.recorder_window_steps
    }
}

struct Plant {
    wire: u16,
    step_s: f64,
    stepper: AreaStepper,
    /// Neighbour model indices (0-based), in model order.
    neighbour_areas: Vec<usize>,
    /// Lockstep: per neighbour (same order), df by step as it arrived from the network.
    neighbour_df: Vec<Ring>,
    /// Lockstep: per neighbour, angle by step.
    neighbour_angle: Vec<Ring>,
    /// Lockstep: commands by measurement step as they arrived from the network.
    commands: Ring,
    /// Commands accepted per measurement step (for `max_commands_per_step`).
    commands_per_step: Ring,
    /// The command channel (emulated impairment, hold, timeout, fallback).
    command_input: CommandInput,
    /// The neighbours' frequency channels.
    neighbour_inputs: NeighbourInputs,
    /// Real time: channel ticks are wall nanoseconds since this instant.
    realtime_t0: Option<(Instant, f64)>,
    /// The command applied over the last step and where it came from (echoed in `meas`).
    last_applied: (f64, CommandStatus),
    resilience: Resilience,
    channels: AreaChannels,
    rejected_sender: u64,
    rejected_rate: u64,
    disturbances: BTreeMap<u64, DisturbanceBlock>,
    rx: Arc<RxCounters>,
    sent: Arc<AtomicU64>,
    local_rejected: u64,
    local_stale: u64,
    overruns: u64,
    /// Real time: ticks this plant let pass without stepping, to stay within
    /// [`max_neighbour_lead_steps`] of a slower neighbour.
    neighbour_waits: u64,
    latency: Samples,
    jitter: Samples,
    /// Current step (the state x is x(k)).
    k: u64,
    /// Highest step for which x has been published (commands for later steps are forged).
    published: Option<u64>,
    run_started: bool,
    coordinator_alive: bool,
    peers_alive: Vec<(Role, u16, bool)>,
    pubs: Publishers,
    record_block: RecordBlock,
    lockstep: LockstepProgress,
}

enum Control {
    Continue,
    Exit(Outcome),
}

impl Plant {
    fn counters(&self) -> NodeCounters {
        let (p50, p99, p999) = self.latency.percentiles();
        NodeCounters {
            messages_sent: self.sent.load(Ordering::Relaxed),
            messages_received: self.rx.received(),
            decode_errors: self.rx.decode_errors(),
            rejected: self.rx.rejected() + self.local_rejected + self.command_input.refused_bound(),
            stale: self.rx.stale() + self.local_stale,
            deadline_overruns: self.overruns,
            fallbacks: self.command_input.fallback_steps(),
            last_step: self.k,
            jitter_p99_s: self.jitter.quantile(0.99),
            latency_p50_s: p50,
            latency_p99_s: p99,
            latency_p999_s: p999,
            fallback_episodes: self.command_input.episodes().len() as u64,
            channels: {
                let mut c = [ChannelCounters::default(); CHANNEL_KINDS];
                c[ChannelKind::Command.index()] = self.command_input.counters();
                c[ChannelKind::Frequency.index()] = self.neighbour_inputs.counters();
                c
            },
        }
    }

    /// The channels' clock now: steps in lockstep (the current step), wall ns in real time.
    fn tick_now(&self) -> u64 {
        match self.realtime_t0 {
            Some((t0, _)) => t0.elapsed().as_nanos() as u64,
            None => self.k,
        }
    }

    /// (Re)builds the input channels for the run's time mode; `None` = lockstep.
    fn start_channels(&mut self, first_step: u64, realtime: Option<(Instant, f64)>) {
        self.realtime_t0 = realtime;
        let ticks_per_s = match realtime {
            Some((_, speed_factor)) => 1e9 / speed_factor,
            None => 1.0 / self.step_s,
        };
        let area = self.wire as usize - 1;
        self.command_input = CommandInput::new(
            self.channels.command.clone(),
            &self.resilience,
            area,
            self.step_s,
            ticks_per_s,
            first_step,
        );
        self.neighbour_inputs = NeighbourInputs::new(
            &self.channels.frequency,
            area,
            &self.neighbour_areas,
            ticks_per_s,
        );
    }

    fn controller_alive(&self) -> bool {
        self.peers_alive
            .iter()
            .any(|(r, i, alive)| *r == Role::Controller && *i == self.wire && *alive)
    }

    fn publish_status(&mut self, state: NodeState) {
        let counters = self.counters();
        let header = Header::new(
            MessageKind::NodeStatus,
            Role::Plant,
            self.wire,
            self.pubs.status.next_seq(),
            self.k,
            self.k as f64 * self.step_s,
        );
        let msg = NodeStatus {
            header,
            state,
            counters,
            process: transport::sched::process_report(),
        };
        if let Err(e) = self.pubs.status.put(&msg) {
            tracing::warn!("status: {e}");
        }
    }

    fn publish_step(&mut self, state: &PlantState) -> anyhow::Result<()> {
        let x = &state.x;
        let k = self.k;
        let sim_time_s = k as f64 * self.step_s;
        let meas = Measurement {
            header: Header::new(
                MessageKind::Measurement,
                Role::Plant,
                self.wire,
                self.pubs.meas.next_seq(),
                k,
                sim_time_s,
            ),
            state: std::array::from_fn(|i| x[i]),
            sent_wall_ns: transport::wall_ns(),
            applied_command_pu: self.last_applied.0,
            command_status: self.last_applied.1,
        };
        self.pubs.meas.put(&meas)?;
        self.record_block.add(meas, Instant::now());
        let share = FrequencyShare {
            header: Header::new(
                MessageKind::FrequencyShare,
                Role::Plant,
                self.wire,
                self.pubs.freq.next_seq(),
                k,
                sim_time_s,
            ),
            frequency_pu: x[state_index::FREQUENCY],
            angle_pu_s: state.angle_pu_s,
        };
        self.pubs.freq.put(&share)?;
        self.published = Some(k);
        Ok(())
    }

    /// Takes step k -> k+1 if every input of step k is in (the command answering x(k), unless
    /// the controller is gone: then the plant holds and times out as in real time; d(k); each
    /// neighbour's share of step k) and the record outbox has room, and publishes x(k+1).
    /// Returns whether it stepped.
    fn step_if_ready(&mut self) -> anyhow::Result<bool> {
        let k = self.k;
        if k >= self.lockstep.end_step
            || self.record_block.outbox.len() >= RECORD_OUTBOX_MAX
            || self.lockstep.held_by_recorder(k)
        {
            return Ok(false);
        }
        let command = self.commands.get(k);
        let Some(d) = self.disturbance_for(k) else {
            return Ok(false);
        };
        if !((command.is_some() || !self.controller_alive())
            && self.neighbour_df.iter().all(|r| r.get(k).is_some()))
        {
            return Ok(false);
        }
        // Through the channels, in the simulator's order: command, then the neighbours.
        if let Some(mu) = command {
            self.command_input.offer(k, k, mu);
        }
        let (mu, status) = self.command_input.command_for_step(k, k);
        for idx in 0..self.neighbour_areas.len() {
            let j = self.neighbour_areas[idx];
            let df = self.neighbour_df[idx].get(k).expect("checked above");
            let angle = self.neighbour_angle[idx]
                .get(k)
                .expect("stored with the df");
            self.neighbour_inputs.offer(j, k, k, df, angle);
        }
        self.neighbour_inputs.poll(k);
        let x = self.lockstep.x;
        let next = step_with_inputs(self, &x, mu, status, &d);
        self.k = k + 1;
        self.publish_step(&next)?;
        self.lockstep.x = next;
        self.lockstep.waiting_since = Instant::now();
        Ok(true)
    }

    /// Steps while the inputs are in; true once x(end_step) is published.
    fn step_while_ready(&mut self) -> anyhow::Result<bool> {
        while self.step_if_ready()? {}
        Ok(self.k >= self.lockstep.end_step)
    }

    /// A command or share handled inside its callback (lockstep, inline): true if the node
    /// thread has something to do (blocks to send, the end of the run, a failure).
    fn handle_inline(&mut self, event: Event) -> bool {
        if self.realtime_t0.is_some() {
            // Real time: into the channel now; the node thread steps at its deadline.
            let _ = self.handle(event);
            return false;
        }
        if self.lockstep.failure.is_some() {
            return true;
        }
        // Commands and shares never end a run; anything else is not routed here.
        let _ = self.handle(event);
        match self.step_while_ready() {
            Ok(done) => done || !self.record_block.outbox.is_empty(),
            Err(e) => {
                self.lockstep.failure = Some(e);
                true
            }
        }
    }

    fn peers_ready(&self) -> bool {
        self.peers_alive.iter().all(|(_, _, alive)| *alive)
    }

    fn handle(&mut self, event: Event) -> Control {
        match event {
            Event::Command(cmd, recv_ns) => {
                // Defence in depth (the transport already refused bad encodings, other wire
                // versions, headers not matching the key and non-increasing seq): only this
                // area's controller, only answers to measurements actually sent, only values
                // within the bound, at most a few per step.
                let sender_ok = matches!(cmd.header.role, Role::Controller | Role::External)
                    && cmd.header.area == self.wire;
                if !sender_ok {
                    self.rejected_sender += 1;
                    self.local_rejected += 1;
                    return Control::Continue;
                }
                let step = cmd.measurement_step;
                match self.published {
                    Some(p) if step <= p => {}
                    _ => {
                        // A command for a measurement never sent.
                        self.local_rejected += 1;
                        return Control::Continue;
                    }
                }
                // |mu| above `resilience.command_bound_pu` is refused by `CommandInput::offer`, in
                // every mode as in the simulator (a lockstep plant still takes it as the answer
                // to x(k), then holds).
                let seen = self.commands_per_step.get(step).unwrap_or(0.0);
                if seen >= self.resilience.max_commands_per_step as f64 {
                    self.rejected_rate += 1;
                    self.local_rejected += 1;
                    return Control::Continue;
                }
                self.commands_per_step.insert(step, seen + 1.0);
                if cmd.measurement_sent_wall_ns > 0 && recv_ns >= cmd.measurement_sent_wall_ns {
                    self.latency
                        .record((recv_ns - cmd.measurement_sent_wall_ns) as f64 * 1e-9);
                }
                if self.realtime_t0.is_some() {
                    // Real time: into the channel at its arrival time; the channel decides when
                    // (and whether) it applies, never twice, never backwards.
                    let tick = self.tick_now();
                    self.command_input.offer(step, tick, cmd.mu_pu);
                    return Control::Continue;
                }
                if step < self.k || self.commands.get(step).is_some() {
                    // Lockstep: a late or repeated answer (the controller re-answers a
                    // re-published measurement from its cache).
                    self.local_stale += 1;
                    return Control::Continue;
                }
                self.commands.insert(step, cmd.mu_pu);
            }
            Event::Frequency(idx, share) => {
                let step = share.header.step;
                if self.realtime_t0.is_some() {
                    let tick = self.tick_now();
                    let j = self.neighbour_areas[idx];
                    self.neighbour_inputs.offer(
                        j,
                        step,
                        tick,
                        share.frequency_pu,
                        share.angle_pu_s,
                    );
                    return Control::Continue;
                }
                if step < self.k {
                    self.local_stale += 1;
                    return Control::Continue;
                }
                if self.neighbour_df[idx].get(step).is_some() {
                    // A re-sent share of a step already held.
                    self.local_stale += 1;
                    return Control::Continue;
                }
                self.neighbour_df[idx].insert(step, share.frequency_pu);
                self.neighbour_angle[idx].insert(step, share.angle_pu_s);
            }
            Event::Disturbance(block) => {
                self.disturbances.insert(block.first_step, block);
            }
            Event::Wake => {}
            Event::Clock(rc) => match rc.command {
                RunCommand::Stop { reason } => {
                    tracing::info!("area {}: Stop ({reason:?}) at step {}", self.wire, self.k);
                    return Control::Exit(Outcome::Stopped(reason));
                }
                RunCommand::Start { .. } => {
                    if self.run_started {
                        self.local_rejected += 1;
                    }
                }
                RunCommand::Recorded { step } => {
                    // Only ever forward: a reordered or replayed one cannot hold steps back.
                    self.lockstep.recorded_step = self.lockstep.recorded_step.max(step);
                }
            },
            Event::Liveliness(role, index, alive) => {
                if role == Role::Coordinator {
                    self.coordinator_alive = alive;
                    if !alive && self.run_started {
                        tracing::error!(
                            "area {}: the coordinator went away at step {}",
                            self.wire,
                            self.k
                        );
                        return Control::Exit(Outcome::Orphaned);
                    }
                } else if let Some(p) = self
                    .peers_alive
                    .iter_mut()
                    .find(|(r, i, _)| *r == role && *i == index)
                {
                    p.2 = alive;
                }
            }
        }
        Control::Continue
    }

    fn disturbance_for(&self, k: u64) -> Option<proto::DisturbanceSample> {
        self.disturbances
            .range(..=k)
            .next_back()
            .and_then(|(_, b)| b.sample_for_step(k).copied())
    }

    /// The step x(k) -> x(k+1), exactly the simulator's calls.
    fn advance(
        &self,
        state: &PlantState,
        mu: f64,
        d: &proto::DisturbanceSample,
        df_of: impl Fn(usize) -> f64,
        angle_of: impl Fn(usize) -> f64,
    ) -> PlantState {
        let command_pu = self.stepper.applied_command(mu);
        let model = self.stepper.model();
        self.stepper.step(
            state,
            &StepInput {
                command_pu,
                load_pu: d.load_pu,
                pv_input_pu: d.pv_input_pu,
                wind_input_pu: d.wind_input_pu,
                neighbour_coupling: model.neighbour_coupling(df_of),
                neighbour_angle_coupling: model.neighbour_coupling(angle_of),
            },
        )
    }
}

/// Opens a session from `args`, runs the plant, closes the session.
pub fn run(config: &PlantNodeConfig, args: &ZenohArgs) -> anyhow::Result<Outcome> {
    let session = transport::open_session(args)?;
    let result = run_with_session(config, &session);
    transport::close_session(session);
    result
}

/// Runs the plant node on an open session until the run ends.
pub fn run_with_session(config: &PlantNodeConfig, session: &Session) -> anyhow::Result<Outcome> {
    let run = RunId::new(config.run_id.clone())
        .map_err(|e| anyhow::anyhow!("run id {:?}: {e}", config.run_id))?;
    let wire = config.wire_area()?;
    let stepper = AreaStepper::new(
        config.model.clone(),
        config.step_s,
        config.nonlinear.clone(),
    )
    .context("building the area stepper")?;
    let neighbour_areas: Vec<usize> = config.model.neighbours.iter().map(|n| n.area).collect();
    let mut neighbour_wires = Vec::new();
    for a in &neighbour_areas {
        neighbour_wires.push(u16::try_from(a + 1).context("neighbour index too large")?);
    }

    let (tx, rx_events) = mpsc::channel::<Event>();
    let rx = RxCounters::new();
    let sent = Arc::new(AtomicU64::new(0));
    let shared: Arc<Shared<Plant>> = Shared::new();
    // Commands and shares: to the node thread, or (lockstep, inline) stepped right here.
    let route = {
        let shared = shared.clone();
        move |event: Event| match shared.route(event, Plant::handle_inline) {
            Ok(false) => Delivery::Handled,
            Ok(true) => Delivery::Queue(Event::Wake),
            Err(event) => Delivery::Queue(event),
        }
    };

    // Subscribers first.
    let mut subscribers = Vec::new();
    subscribers.push(transport::subscribe_routed::<GovernorCommand, _, _>(
        session,
        &keys::command(&run, wire),
        rx.clone(),
        tx.clone(),
        {
            let route = route.clone();
            move |cmd| route(Event::Command(cmd, transport::wall_ns()))
        },
    )?);
    for (idx, nw) in neighbour_wires.iter().enumerate() {
        let route = route.clone();
        subscribers.push(transport::subscribe_routed::<FrequencyShare, _, _>(
            session,
            &keys::frequency(&run, *nw),
            rx.clone(),
            tx.clone(),
            move |share| route(Event::Frequency(idx, share)),
        )?);
    }
    subscribers.push(transport::subscribe::<DisturbanceBlock, _, _>(
        session,
        &keys::disturbance(&run, wire),
        rx.clone(),
        tx.clone(),
        |block| Some(Event::Disturbance(block)),
    )?);
    subscribers.push(transport::subscribe::<RunControl, _, _>(
        session,
        &keys::clock(&run),
        rx.clone(),
        tx.clone(),
        |rc| Some(Event::Clock(rc)),
    )?);
    let mut watched = vec![(Role::Coordinator, 0u16), (Role::Controller, wire)];
    watched.extend(neighbour_wires.iter().map(|w| (Role::Plant, *w)));
    let mut liveliness = Vec::new();
    for (role, index) in watched.iter().copied() {
        liveliness.push(transport::watch_liveliness(
            session,
            &keys::alive(&run, role, index),
            tx.clone(),
            move |alive| Event::Liveliness(role, index, alive),
        )?);
    }
    drop(tx);

    let express = !config.batched_puts;
    let pubs = Publishers {
        meas: TypedPublisher::declare_with_express(
            session,
            &keys::measurement(&run, wire),
            sent.clone(),
            express,
        )?,
        freq: TypedPublisher::declare_with_express(
            session,
            &keys::frequency(&run, wire),
            sent.clone(),
            express,
        )?,
        status: TypedPublisher::declare_with_express(
            session,
            &keys::status(&run, Role::Plant, wire),
            sent.clone(),
            express,
        )?,
    };
    let mut record = if config.record_blocks {
        Some(RecordSender {
            wire,
            publisher: TypedPublisher::declare_with_express(
                session,
                &keys::record(&run, wire),
                sent.clone(),
                express,
            )?,
        })
    } else {
        None
    };
    let _token = transport::declare_token(session, &keys::alive(&run, Role::Plant, wire))?;

    let n = neighbour_areas.len();
    let plant = Plant {
        wire,
        step_s: config.step_s,
        stepper,
        neighbour_areas,
        neighbour_df: vec![Ring::new(); n],
        neighbour_angle: vec![Ring::new(); n],
        commands: Ring::new(),
        commands_per_step: Ring::new(),
        command_input: CommandInput::new(
            config.channels.command.clone(),
            &config.resilience,
            config.area,
            config.step_s,
            1.0 / config.step_s,
            0,
        ),
        neighbour_inputs: NeighbourInputs::new(
            &config.channels.frequency,
            config.area,
            &config
                .model
                .neighbours
                .iter()
                .map(|nb| nb.area)
                .collect::<Vec<_>>(),
            1.0 / config.step_s,
        ),
        realtime_t0: None,
        last_applied: (0.0, CommandStatus::Fresh),
        resilience: config.resilience.clone(),
        channels: config.channels.clone(),
        rejected_sender: 0,
        rejected_rate: 0,
        disturbances: BTreeMap::new(),
        rx,
        sent,
        local_rejected: 0,
        local_stale: 0,
        overruns: 0,
        neighbour_waits: 0,
        latency: Samples::with_capacity(0),
        jitter: Samples::with_capacity(0),
        k: 0,
        published: None,
        run_started: false,
        coordinator_alive: false,
        peers_alive: watched[1..].iter().map(|(r, i)| (*r, *i, false)).collect(),
        pubs,
        record_block: RecordBlock {
            enabled: config.record_blocks,
            measurements: Vec::with_capacity(if config.record_blocks {
                RECORD_BLOCK_MEASUREMENTS
            } else {
                0
            }),
            opened: None,
            newest_step: None,
            outbox: Vec::new(),
        },
        lockstep: LockstepProgress {
            x: PlantState::default(),
            end_step: 0,
            waiting_since: Instant::now(),
            failure: None,
            recorded_step: 0,
            recorder_window_steps: 0,
        },
    };
    shared.install(plant);

    let result = run_plant(&shared, &rx_events, config, &mut record);
    let mut plant = shared.work();
    // Whatever ended the run (an error too), the recorder gets what was measured.
    plant.record_block.close();
    if let Err(e) = send_records(&mut plant, &mut record) {
        tracing::warn!("area {wire}: last measurement blocks: {e}");
    }
    let state = match &result {
        Ok(outcome) => outcome.final_state(),
        Err(_) => NodeState::Failed,
    };
    plant.publish_status(state);
    // Let the last status leave before the session closes.
    std::thread::sleep(Duration::from_millis(50));
    drop(subscribers);
    drop(liveliness);
    result
}

fn run_plant(
    shared: &Shared<Plant>,
    events: &Receiver<Event>,
    config: &PlantNodeConfig,
    record: &mut Option<RecordSender>,
) -> anyhow::Result<Outcome> {
    // Inline is off until the lockstep loop: callbacks queue, so holding the lock while waiting
    // for events is fine here.
    let mut guard = shared.lock();
    let plant: &mut Plant = &mut guard;
    // Startup: Starting / Ready every 100 ms until Start.
    let startup_deadline =
        Instant::now() + Duration::from_secs_f64(config.startup_timeout_s.max(0.0));
    let mut next_status = Instant::now();
    let start = loop {
        if transport::shutdown_requested() {
            return Ok(Outcome::Interrupted);
        }
        let now = Instant::now();
        if now >= startup_deadline {
            tracing::error!(
                "area {}: no Start within {} s (startup_timeout_s)",
                plant.wire,
                config.startup_timeout_s
            );
            return Ok(Outcome::StartupTimeout);
        }
        if now >= next_status {
            let state = if plant.peers_ready() {
                NodeState::Ready
            } else {
                NodeState::Starting
            };
            plant.publish_status(state);
            next_status = now + STATUS_PERIOD;
        }
        let wait = next_status
            .min(startup_deadline)
            .saturating_duration_since(now);
        match events.recv_timeout(wait.min(Duration::from_millis(50))) {
            Ok(Event::Clock(rc)) => match rc.command {
                RunCommand::Start {
                    end_step,
                    step_s,
                    speed_factor,
                } => break (rc.header.step, end_step, step_s, speed_factor),
                RunCommand::Stop { reason } => return Ok(Outcome::Stopped(reason)),
                RunCommand::Recorded { .. } => {}
            },
            Ok(ev) => {
                if let Control::Exit(o) = plant.handle(ev) {
                    return Ok(o);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => bail!("event channel closed"),
        }
    };
    let (first_step, end_step, step_s, speed_factor) = start;
    if step_s != config.step_s {
        bail!(
            "Start has step_s {step_s} but this plant was configured with {}",
            config.step_s
        );
    }
    if !plant.peers_ready() {
        tracing::warn!(
            "area {}: Start before every peer's liveliness token was seen (missing: {})",
            plant.wire,
            plant
                .peers_alive
                .iter()
                .filter(|(_, _, alive)| !alive)
                .map(|(role, i, _)| format!("{role}-{i}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    plant.run_started = true;
    let steps = (end_step - first_step) as usize;
    let prepared = (steps + 16).min(transport::SAMPLES_PREALLOCATED_MAX);
    plant.latency = Samples::with_capacity(prepared);
    plant.jitter = Samples::with_capacity(if speed_factor > 0.0 { prepared } else { 0 });
    plant.k = first_step;
    tracing::info!(
        "area {}: Start steps {first_step}..{end_step}, step_s {step_s}, speed_factor {speed_factor}",
        plant.wire
    );
    plant.publish_status(NodeState::Running);

    let outcome = if speed_factor == 0.0 {
        plant.start_channels(first_step, None);
        drop(guard);
        let outcome = lockstep(
            shared,
            events,
            end_step,
            record,
            config.lockstep_in_callbacks,
            config.recorder_window_steps,
        )?;
        guard = shared.lock();
        outcome
    } else {
        drop(guard);
        let outcome = realtime(
            shared,
            events,
            end_step,
            step_s,
            speed_factor,
            record,
            config.realtime_in_callbacks,
        );
        // Inline off again for whatever follows.
        guard = shared.work();
        outcome?
    };
    let plant: &mut Plant = &mut guard;
    // Before Finished: the coordinator's end of run waits for the last step's measurement.
    plant.record_block.close();
    send_records(plant, record)?;
    if outcome != Outcome::Completed {
        return Ok(outcome);
    }
    let c = plant.counters();
    tracing::info!(
        "area {}: finished at step {}; sent {} received {} decode_errors {} rejected {} stale {} \
         overruns {} fallbacks {} latency p50 {:.1} us p99 {:.1} us jitter p99 {:.1} us",
        plant.wire,
        plant.k,
        c.messages_sent,
        c.messages_received,
        c.decode_errors,
        c.rejected,
        c.stale,
        c.deadline_overruns,
        c.fallbacks,
        c.latency_p50_s * 1e6,
        c.latency_p99_s * 1e6,
        c.jitter_p99_s * 1e6
    );
    tracing::info!(
        "area {}: command fallbacks {} steps in {}; refused commands: sender {}, bound {}, rate {}; \
         command channel {}; frequency channels {}",
        plant.wire,
        c.fallbacks,
        fallback_episodes(plant.command_input.episodes()),
        plant.rejected_sender,
        plant.command_input.refused_bound(),
        plant.rejected_rate,
        plant.command_input.counters(),
        plant.neighbour_inputs.counters()
    );
    plant.publish_status(NodeState::Finished);
    // Wait for Stop (or the coordinator leaving, or the grace period).
    let grace_end = Instant::now() + FINISH_GRACE;
    loop {
        if transport::shutdown_requested() {
            return Ok(Outcome::Completed);
        }
        let left = grace_end.saturating_duration_since(Instant::now());
        if left.is_zero() {
            tracing::info!(
                "area {}: no Stop within {FINISH_GRACE:?} of finishing: leaving",
                plant.wire
            );
            return Ok(Outcome::Completed);
        }
        match events.recv_timeout(left.min(Duration::from_millis(50))) {
            Ok(Event::Clock(RunControl {
                command: RunCommand::Stop { .. },
                ..
            })) => return Ok(Outcome::Completed),
            Ok(Event::Liveliness(Role::Coordinator, _, false)) => return Ok(Outcome::Completed),
            Ok(_) | Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(Outcome::Completed),
        }
    }
}

fn periodic_status(plant: &mut Plant, next_status: &mut Instant) {
    let now = Instant::now();
    if now >= *next_status {
        plant.publish_status(NodeState::Running);
        *next_status = now + Duration::from_secs(1);
    }
}

/// Lockstep: returns Completed after publishing x(end_step), or another outcome. With
/// `in_callbacks` the steps are taken by the command and share callbacks as the last input of
/// a step comes in ([`Plant::handle_inline`]); this thread then sends record blocks, watches
/// for stalls and handles everything else. Either way a step is [`Plant::step_if_ready`].
fn lockstep(
    shared: &Shared<Plant>,
    events: &Receiver<Event>,
    end_step: u64,
    record: &mut Option<RecordSender>,
    in_callbacks: bool,
    recorder_window_steps: u64,
) -> anyhow::Result<Outcome> {
    {
        let mut plant = shared.lock();
        let first_step = plant.k;
        plant.lockstep = LockstepProgress {
            x: PlantState::default(),
            end_step,
            waiting_since: Instant::now(),
            failure: None,
            recorded_step: plant.lockstep.recorded_step.max(first_step),
            recorder_window_steps,
        };
        let x = plant.lockstep.x;
        plant.publish_step(&x)?;
    }
    let result = lockstep_loop(shared, events, record, in_callbacks);
    // Inline off again for whatever follows.
    drop(shared.work());
    result
}

/// Ends the node thread's work on the plant ([`Shared::work`]): inline on for the callbacks only
/// while its controller is there. A plant whose controller is gone steps without waiting for it,
/// so a controller that (re)joins would get measurements faster than it paces them; a callback
/// putting to it could then block the I/O thread (seen in a kill-and-restart test: the plant's
/// link to the restarted controller filled, and Zenoh closed it after 5 s).
fn release(shared: &Shared<Plant>, plant: std::sync::MutexGuard<'_, Plant>, in_callbacks: bool) {
    let on = in_callbacks && plant.controller_alive();
    shared.release(plant, on);
}

fn lockstep_loop(
    shared: &Shared<Plant>,
    events: &Receiver<Event>,
    record: &mut Option<RecordSender>,
    in_callbacks: bool,
) -> anyhow::Result<Outcome> {
    let mut next_status = Instant::now() + Duration::from_secs(1);
    loop {
        if transport::shutdown_requested() {
            return Ok(Outcome::Interrupted);
        }
        let mut plant = shared.work();
        if let Some(e) = plant.lockstep.failure.take() {
            return Err(e);
        }
        // Step while the inputs are in, sending closed blocks without the lock (a full outbox
        // holds steps back).
        loop {
            let done = plant.step_while_ready()?;
            if plant.record_block.outbox.is_empty() {
                if done {
                    return Ok(Outcome::Completed);
                }
                break;
            }
            let blocks = std::mem::take(&mut plant.record_block.outbox);
            release(shared, plant, in_callbacks);
            if let Some(r) = record.as_mut() {
                r.send(blocks)?;
            }
            plant = shared.work();
        }
        periodic_status(&mut plant, &mut next_status);
        // Never wait with the lock held: inline callbacks need it.
        release(shared, plant, in_callbacks);
        let first = events.recv_timeout(Duration::from_millis(50));
        let mut plant = shared.work();
        match first {
            Ok(ev) => {
                if let Control::Exit(o) = plant.handle(ev) {
                    return Ok(o);
                }
                // Drain whatever else is there before checking again.
                while let Ok(ev) = events.try_recv() {
                    if let Control::Exit(o) = plant.handle(ev) {
                        return Ok(o);
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {
                if plant.lockstep.held_by_recorder(plant.k) {
                    // Not a lost input: the recorder is behind, and its Recorded will come.
                    plant.lockstep.waiting_since = Instant::now();
                } else if plant.lockstep.waiting_since.elapsed() >= LOCKSTEP_RESEND_AFTER {
                    let k = plant.k;
                    let have = |yes: bool| if yes { "in" } else { "missing" };
                    tracing::warn!(
                        "area {}: step {k} stalled (command {}, disturbance {}, shares of \
                         neighbours {}); re-publishing",
                        plant.wire,
                        have(plant.commands.get(k).is_some()),
                        have(plant.disturbance_for(k).is_some()),
                        plant
                            .neighbour_areas
                            .iter()
                            .zip(&plant.neighbour_df)
                            .map(|(j, r)| format!("{j} {}", have(r.get(k).is_some())))
                            .collect::<Vec<_>>()
                            .join(", ")
                    );
                    let x = plant.lockstep.x;
                    plant.publish_step(&x)?;
                    plant.lockstep.waiting_since = Instant::now();
                }
            }
            Err(RecvTimeoutError::Disconnected) => bail!("event channel closed"),
        }
        drop(plant);
    }
}

/// x(k) -> x(k+1) with the command and the neighbours' shares the channels have delivered.
fn step_with_inputs(
    plant: &mut Plant,
    x: &PlantState,
    mu: f64,
    status: CommandStatus,
    d: &proto::DisturbanceSample,
) -> PlantState {
    let inputs = &plant.neighbour_inputs;
    let next = plant.advance(x, mu, d, |j| inputs.df(j), |j| inputs.angle(j));
    let was_fallback = plant.last_applied.1 == CommandStatus::Fallback;
    if status == CommandStatus::Fallback && !was_fallback {
        tracing::warn!(
            "area {}: command timeout at step {} ({} s without a new command): mu = 0 fallback",
            plant.wire,
            plant.k,
            plant.resilience.command_timeout_s
        );
    } else if status != CommandStatus::Fallback && was_fallback {
        tracing::warn!(
            "area {}: commands again at step {}: fallback ended",
            plant.wire,
            plant.k
        );
    }
    plant.last_applied = (plant.stepper.applied_command(mu), status);
    next
}

/// Real time: a neighbour whose newest share is older than this (wall ns) is not waited for.
/// A VM stall (up to 150 ms here) or a stopped neighbour is waited out; a neighbour silent
/// for a second is stopped or gone, which the coordinator reports.
const NEIGHBOUR_SILENT_NS: u64 = 1_000_000_000;

/// Real time: how many steps a plant may be ahead of its slowest neighbour before it waits.
/// At least 2 steps and 5 ms of wall time: a share's ordinary delivery (well under 1 ms, up
/// to 8 ms at p99 on a loaded VM: docs/benchmarks.md) then rarely holds a plant back, while a
/// slip is caught within a few steps. 20 ms let the paper grid's clocks drift 84 steps apart
/// at speed 20 (two tie lines across, each up to its lead), 5 ms 22.
pub fn max_neighbour_lead_steps(period_s: f64) -> u64 {
    const MIN_STEPS: u64 = 2;
    const MIN_WALL_S: f64 = 0.005;
    MIN_STEPS.max((MIN_WALL_S / period_s).ceil() as u64)
}

/// Sleeps to the deadline. No spinning: on this kind of VM thread sleep to an absolute deadline
/// is as precise as sleep-then-spin (shared/notes/zenoh-facts.md), and four spinning plants at
/// sub-millisecond periods would eat the CPU the controllers need.
fn sleep_until(deadline: Instant) {
    let now = Instant::now();
    if deadline > now {
        std::thread::sleep(deadline - now);
    }
}

/// Real time: one step per `period` wall seconds with the latest inputs held. With
/// `in_callbacks` the commands and shares go into their channels in the callbacks, and this
/// thread sleeps from one deadline to the next (a single wait, woken early only by the rare
/// events still queued: the clock, disturbance blocks, liveliness). Without, every input wakes
/// this thread, which stops taking them 300 us before a deadline so that none delays a step.
fn realtime(
    shared: &Shared<Plant>,
    events: &Receiver<Event>,
    end_step: u64,
    step_s: f64,
    speed_factor: f64,
    record: &mut Option<RecordSender>,
    in_callbacks: bool,
) -> anyhow::Result<Outcome> {
    let period_s = step_s / speed_factor;
    let period = Duration::from_secs_f64(period_s);
    let max_lead_steps = max_neighbour_lead_steps(period_s);
    let mut plant = shared.work();
    let mut x = PlantState::default();
    let t0 = Instant::now();
    let first_step = plant.k;
    plant.start_channels(first_step, Some((t0, speed_factor)));
    plant.publish_step(&x)?;
    let mut next_status = Instant::now() + Duration::from_secs(1);
    let mut held_d: proto::DisturbanceSample = Default::default();
    let mut deadline = t0;
    // How close to the deadline this thread stops handling queued events.
    let (stop_before, wait_margin) = if in_callbacks {
        (Duration::ZERO, Duration::ZERO)
    } else {
        (Duration::from_micros(300), Duration::from_micros(250))
    };
    while plant.k < end_step {
        deadline += period;
        // Never wait with the lock held: inline callbacks need it.
        shared.release(plant, in_callbacks);
        loop {
            if transport::shutdown_requested() {
                return Ok(Outcome::Interrupted);
            }
            let now = Instant::now();
            if now + stop_before >= deadline {
                break;
            }
            let wait = (deadline - now - wait_margin).min(Duration::from_millis(50));
            match events.recv_timeout(wait) {
                Ok(ev) => {
                    let mut p = shared.work();
                    let control = p.handle(ev);
                    shared.release(p, in_callbacks);
                    if let Control::Exit(o) = control {
                        return Ok(o);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => bail!("event channel closed"),
            }
        }
        sleep_until(deadline);
        let started = Instant::now();
        plant = shared.work();
        let late = started.saturating_duration_since(deadline);
        plant.jitter.record(late.as_secs_f64());
        if late > period {
            plant.overruns += 1;
            // Slip instead of catching up: after a stall (this VM pauses every process for up
            // to 150 ms) stepping the missed ticks back to back would leave the controller
            // out of the loop for all of them. The schedule restarts from now; the lag is
            // counted as an overrun and simulated time runs behind the wall clock.
            deadline = started;
        }
        while let Ok(ev) = events.try_recv() {
            if let Control::Exit(o) = plant.handle(ev) {
                return Ok(o);
            }
        }
        // Every plant slips on its own (above); without this the areas' simulated clocks
        // drift apart without bound when the machine cannot keep the pace (236-2,509 steps,
        // 2.4-25 s of simulated time, in the 400 s paper run at speed 20 on the loaded 2-vCPU
        // VM), and events and tie-line
        // shares meet across areas at different simulated times. A plant that is ahead of a
        // neighbour by more than the lead lets this tick pass, slipping too, so the grid slips
        // together, like a VM stall that stops every process.
        if let Some(slowest) = plant
            .neighbour_inputs
            .slowest_heard_step(plant.tick_now(), NEIGHBOUR_SILENT_NS)
        {
            if plant.k > slowest + max_lead_steps {
                plant.neighbour_waits += 1;
                periodic_status(&mut plant, &mut next_status);
                continue;
            }
        }
        let k = plant.k;
        match plant.disturbance_for(k) {
            Some(d) => held_d = d,
            None => plant.local_stale += 1,
        }
        let tick = plant.tick_now();
        let (mu, status) = plant.command_input.command_for_step(k, tick);
        plant.neighbour_inputs.poll(tick);
        x = step_with_inputs(&mut plant, &x, mu, status, &held_d);
        plant.k = k + 1;
        plant.publish_step(&x)?;
        send_records(&mut plant, record)?;
        periodic_status(&mut plant, &mut next_status);
    }
    let wall = t0.elapsed().as_secs_f64();
    tracing::info!(
        "area {}: {} real-time steps in {:.3} s (period {:.1} us); {} ticks waited for a \
         neighbour more than {max_lead_steps} steps behind",
        plant.wire,
        plant.k - first_step,
        wall,
        period_s * 1e6,
        plant.neighbour_waits
    );
    Ok(Outcome::Completed)
}

/// Command fallback episodes as `none` or `steps 100-150, 300-end`, for the end-of-run line.
fn fallback_episodes(episodes: &[crate::inputs::FallbackEpisode]) -> String {
    if episodes.is_empty() {
        return "none".to_string();
    }
    let spans: Vec<String> = episodes
        .iter()
        .map(|e| match e.end_step {
            Some(end) => format!("{}-{end}", e.start_step),
            None => format!("{}-end", e.start_step),
        })
        .collect();
    format!("steps {}", spans.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::CommandStatus;

    fn measurement(step: u64, seq: u64) -> Measurement {
        Measurement {
            header: Header::new(MessageKind::Measurement, Role::Plant, 2, seq, step, 0.0),
            state: [0.0; 7],
            sent_wall_ns: 0,
            applied_command_pu: 0.0,
            command_status: CommandStatus::Fresh,
        }
    }

    fn recorded_steps(block: &RecordBlock) -> Vec<u64> {
        block
            .outbox
            .iter()
            .flatten()
            .chain(&block.measurements)
            .map(|m| m.header.step)
            .collect()
    }

    fn enabled_block() -> RecordBlock {
        RecordBlock {
            enabled: true,
            measurements: Vec::new(),
            opened: None,
            newest_step: None,
            outbox: Vec::new(),
        }
    }

    /// CI 2026-12-24: a stalled step re-published after its block had closed on age was
    /// recorded twice (100,002 measurements of area 2 for 100,001 steps).
    #[test]
    fn a_re_published_step_is_recorded_once_even_after_its_block_closed() {
        let t0 = Instant::now();
        let mut block = enabled_block();
        block.add(measurement(0, 1), t0);
        // Step 1 arrives after the block's age limit: it closes the block with it inside.
        block.add(measurement(1, 2), t0 + RECORD_BLOCK_MAX_AGE);
        assert_eq!(block.outbox.len(), 1);
        assert!(block.measurements.is_empty());
        // The plant stalls on step 1 and re-publishes it (new seq), then steps on.
        block.add(measurement(1, 3), t0 + RECORD_BLOCK_MAX_AGE * 3);
        block.add(measurement(2, 4), t0 + RECORD_BLOCK_MAX_AGE * 3);
        block.add(measurement(2, 5), t0 + RECORD_BLOCK_MAX_AGE * 3);
        assert_eq!(recorded_steps(&block), vec![0, 1, 2]);
    }

    #[test]
    fn blocks_close_when_full_and_keep_every_step_in_order() {
        let t0 = Instant::now();
        let mut block = enabled_block();
        let steps = 2 * RECORD_BLOCK_MEASUREMENTS as u64 + 5;
        for k in 0..steps {
            block.add(measurement(k, k), t0);
        }
        assert_eq!(block.outbox.len(), 2);
        assert!(block
            .outbox
            .iter()
            .all(|b| b.len() == RECORD_BLOCK_MEASUREMENTS));
        block.close();
        assert_eq!(recorded_steps(&block), (0..steps).collect::<Vec<_>>());
        let mut disabled = enabled_block();
        disabled.enabled = false;
        disabled.add(measurement(0, 0), t0);
        assert!(recorded_steps(&disabled).is_empty());
    }
}
