//! The seven message types. One key expression carries exactly one of them, so
//! there is no envelope enum on the wire; [`Header::kind`] says which one a
//! payload claims to be.

use alloc::vec::Vec;
use core::fmt;
use core::marker::PhantomData;

use serde::de::{SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use crate::header::{Header, MessageKind, Role};

/// Number of local states in a [`Measurement`].
pub const STATE_LEN: usize = 7;

/// Most samples one [`DisturbanceBlock`] may carry; decoders reject more.
///
/// Bounds what one untrusted payload can make a plant buffer (a full block
/// is under 100 kB) while still covering 40 s of a 10 ms-step run.
pub const MAX_DISTURBANCE_SAMPLES: usize = 4096;

/// Most measurements one [`MeasurementBlock`] may carry; decoders reject more (a full block is
/// under 25 kB).
pub const MAX_BLOCK_MEASUREMENTS: usize = 256;

/// Most steps one run may have (a [`RunCommand::Start`] beyond is invalid): 1e8, the scenario
/// files' own limit (11.6 days at a 10 ms step).
pub const MAX_RUN_STEPS: u64 = 100_000_000;

/// The realtime speed factors a [`RunCommand::Start`] may carry (besides 0, lockstep):
/// simulated seconds per wall second, from one per 17 wall minutes to 10,000x.
pub const SPEED_FACTOR_MIN: f64 = 1e-3;
pub const SPEED_FACTOR_MAX: f64 = 1e4;

/// Positions in [`Measurement::state`]. The order is part of the wire format.
pub mod state_index {
    /// Metered tie-line power deviation dP_tie, positive when the area
    /// exports (the sign used in ACE = B * df + dP_tie).
    pub const TIE_LINE: usize = 0;
    /// Frequency deviation df.
    pub const FREQUENCY: usize = 1;
    /// Turbine mechanical power deviation dP_m.
    pub const MECHANICAL: usize = 2;
    /// Integral of the area control error, dE.
    pub const ACE_INTEGRAL: usize = 3;
    /// Governor valve position deviation dP_g.
    pub const GOVERNOR: usize = 4;
    /// Photovoltaic output deviation.
    pub const PV: usize = 5;
    /// Wind output deviation.
    pub const WIND: usize = 6;

    /// Field names by index, as used in [`crate::DecodeError::NonFinite`]
    /// and by recorders that flatten the state into columns.
    pub const NAMES: [&str; super::STATE_LEN] = [
        "tie_line_pu",
        "frequency_pu",
        "mechanical_pu",
        "ace_integral_pu",
        "governor_pu",
        "pv_pu",
        "wind_pu",
    ];
}

/// The seven local states of an area with names, for code that would rather
/// not index an array. Converts losslessly to and from [`Measurement::state`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AreaState {
    pub tie_line_pu: f64,
    pub frequency_pu: f64,
    pub mechanical_pu: f64,
    pub ace_integral_pu: f64,
    pub governor_pu: f64,
    pub pv_pu: f64,
    pub wind_pu: f64,
}

impl AreaState {
    /// The states in wire order (see [`state_index`]).
    pub const fn to_array(self) -> [f64; STATE_LEN] {
        [
            self.tie_line_pu,
            self.frequency_pu,
            self.mechanical_pu,
            self.ace_integral_pu,
            self.governor_pu,
            self.pv_pu,
            self.wind_pu,
        ]
    }

    /// Inverse of [`AreaState::to_array`].
    pub const fn from_array(state: [f64; STATE_LEN]) -> AreaState {
        AreaState {
            tie_line_pu: state[state_index::TIE_LINE],
            frequency_pu: state[state_index::FREQUENCY],
            mechanical_pu: state[state_index::MECHANICAL],
            ace_integral_pu: state[state_index::ACE_INTEGRAL],
            governor_pu: state[state_index::GOVERNOR],
            pv_pu: state[state_index::PV],
            wind_pu: state[state_index::WIND],
        }
    }
}

impl From<[f64; STATE_LEN]> for AreaState {
    fn from(state: [f64; STATE_LEN]) -> Self {
        AreaState::from_array(state)
    }
}

impl From<AreaState> for [f64; STATE_LEN] {
    fn from(state: AreaState) -> Self {
        state.to_array()
    }
}

/// Plant -> controller: the local states after step `header.step`.
/// Key: `lfc/<run>/area/<i>/meas`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    pub header: Header,
    /// In the order of [`state_index`].
    pub state: [f64; STATE_LEN],
    /// Sender's wall clock (Unix epoch, ns) when the message left; only ever
    /// compared against the same clock when echoed back in a
    /// [`GovernorCommand`], so the nodes need no clock synchronisation.
    pub sent_wall_ns: u64,
    /// The governor command mu the plant applied over the step that ended in this state (after
    /// its own limits; 0 for the first measurement of a run). Lets a recording show what the
    /// plant did, not what the controller sent, when the network drops or delays commands.
    pub applied_command_pu: f64,
    /// Where `applied_command_pu` came from.
    pub command_status: CommandStatus,
}

/// How the plant obtained the command it applied over a step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CommandStatus {
    /// A command that arrived for this step (or, under a delay, the newest one delivered).
    #[default]
    Fresh,
    /// No new command: the last one held, within the plant's command timeout.
    Held,
    /// Command timeout: mu = 0 (primary response and the area's own dE loop only).
    Fallback,
}

impl Measurement {
    pub fn area_state(&self) -> AreaState {
        AreaState::from_array(self.state)
    }

    pub fn tie_line_pu(&self) -> f64 {
        self.state[state_index::TIE_LINE]
    }

    pub fn frequency_pu(&self) -> f64 {
        self.state[state_index::FREQUENCY]
    }

    pub fn mechanical_pu(&self) -> f64 {
        self.state[state_index::MECHANICAL]
    }

    pub fn ace_integral_pu(&self) -> f64 {
        self.state[state_index::ACE_INTEGRAL]
    }

    pub fn governor_pu(&self) -> f64 {
        self.state[state_index::GOVERNOR]
    }

    pub fn pv_pu(&self) -> f64 {
        self.state[state_index::PV]
    }

    pub fn wind_pu(&self) -> f64 {
        self.state[state_index::WIND]
    }
}

/// Plant -> neighbouring plants: the frequency deviation df an area shares
/// with its tie-line neighbours, and its integral (the area's angle deviation
/// in pu*s, `int df dt`), from which both ends of a line compute the same
/// tie-line flow `2 pi T_ij (angle_i - angle_j)`. Key: `lfc/<run>/area/<i>/freq`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrequencyShare {
    pub header: Header,
    pub frequency_pu: f64,
    pub angle_pu_s: f64,
}

/// Controller -> plant: the governor set-point computed from the measurement
/// of `measurement_step`. Key: `lfc/<run>/area/<i>/cmd`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GovernorCommand {
    pub header: Header,
    /// Control input u to the governor.
    pub mu_pu: f64,
    /// Echo of the measurement's `header.step`.
    pub measurement_step: u64,
    /// Echo of the measurement's `header.seq`.
    pub measurement_seq: u64,
    /// Echo of the measurement's `sent_wall_ns`, so the plant can measure the
    /// measurement-to-command latency on its own clock.
    pub measurement_sent_wall_ns: u64,
}

impl GovernorCommand {
    /// The command answering `measurement`: same area and step, echo fields
    /// filled in, `sim_time_s` copied.
    pub fn reply_to(measurement: &Measurement, role: Role, seq: u64, mu_pu: f64) -> Self {
        let m = &measurement.header;
        GovernorCommand {
            header: Header::new(
                MessageKind::GovernorCommand,
                role,
                m.area,
                seq,
                m.step,
                m.sim_time_s,
            ),
            mu_pu,
            measurement_step: m.step,
            measurement_seq: m.seq,
            measurement_sent_wall_ns: measurement.sent_wall_ns,
        }
    }
}

/// One step's worth of exogenous inputs to an area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceSample {
    /// Load deviation dP_L.
    pub load_pu: f64,
    /// Irradiance-driven input to the PV model.
    pub pv_input_pu: f64,
    /// Wind-speed-driven input to the wind model.
    pub wind_input_pu: f64,
}

/// Coordinator -> plant: disturbance samples; `samples[k]` applies to step
/// `first_step + k`. Key: `lfc/<run>/disturbance/<i>`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisturbanceBlock {
    pub header: Header,
    pub first_step: u64,
    /// At most [`MAX_DISTURBANCE_SAMPLES`].
    #[serde(deserialize_with = "deserialize_samples")]
    pub samples: Vec<DisturbanceSample>,
}

impl DisturbanceBlock {
    /// The sample for `step`, if this block covers it.
    pub fn sample_for_step(&self, step: u64) -> Option<&DisturbanceSample> {
        let offset = step.checked_sub(self.first_step)?;
        self.samples.get(usize::try_from(offset).ok()?)
    }
}

/// Plant -> recorder: consecutive measurements of one area, the same ones the plant sent its
/// controller on `area/<i>/meas`, in step order. Key: `lfc/<run>/area/<i>/record`.
///
/// Why: the coordinator records every step of every area. Subscribed to `meas` it takes one
/// delivery per area and step (a wake-up of its process, on a 2-vCPU machine often of another
/// vCPU); with `runtime.record = "blocks"` (the lockstep default) the plants send it these
/// blocks instead, about one per 128 steps or 50 ms (`header.step` = the first measurement's
/// step).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeasurementBlock {
    pub header: Header,
    /// At most [`MAX_BLOCK_MEASUREMENTS`], each with its own header (kind `Measurement`, the
    /// block's area), steps strictly increasing.
    #[serde(deserialize_with = "deserialize_measurements")]
    pub measurements: Vec<Measurement>,
}

/// Like serde's `Vec` impl, but never reserves room for more than `max` items up front: the
/// length prefix is untrusted, and memory then grows only with items actually present in the
/// input. (The bound itself is checked by `validate`, with its own error.)
fn bounded_vec<'de, D, T>(
    deserializer: D,
    max: usize,
    what: &'static str,
) -> Result<Vec<T>, D::Error>
where
    D: Deserializer<'de>,
    T: Deserialize<'de>,
{
    struct BoundedVisitor<T> {
        max: usize,
        what: &'static str,
        items: PhantomData<T>,
    }

    impl<'de, T: Deserialize<'de>> Visitor<'de> for BoundedVisitor<T> {
        type Value = Vec<T>;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str(self.what)
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let capacity = seq.size_hint().unwrap_or(0).min(self.max);
            let mut items = Vec::with_capacity(capacity);
            while let Some(item) = seq.next_element()? {
                items.push(item);
            }
            Ok(items)
        }
    }

    deserializer.deserialize_seq(BoundedVisitor {
        max,
        what,
        items: PhantomData,
    })
}

fn deserialize_samples<'de, D>(deserializer: D) -> Result<Vec<DisturbanceSample>, D::Error>
where
    D: Deserializer<'de>,
{
    bounded_vec(
        deserializer,
        MAX_DISTURBANCE_SAMPLES,
        "a sequence of disturbance samples",
    )
}

fn deserialize_measurements<'de, D>(deserializer: D) -> Result<Vec<Measurement>, D::Error>
where
    D: Deserializer<'de>,
{
    bounded_vec(
        deserializer,
        MAX_BLOCK_MEASUREMENTS,
        "a sequence of measurements",
    )
}

/// Coordinator -> everyone: start or stop the run. Key: `lfc/<run>/clock`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunControl {
    pub header: Header,
    pub command: RunCommand,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum RunCommand {
    /// Run steps `header.step .. end_step` (end exclusive).
    Start {
        end_step: u64,
        /// Simulated time per step; receivers must reject `<= 0` ([`RunControl::start_problem`]).
        step_s: f64,
        /// Simulated seconds per wall-clock second; `0` means lockstep (a
        /// step advances as soon as every input for it has arrived).
        /// Receivers reject other values than 0 and [`SPEED_FACTOR_MIN`]..=[`SPEED_FACTOR_MAX`].
        speed_factor: f64,
    },
    Stop {
        reason: StopReason,
    },
    /// Lockstep, from the recorder: every measurement up to `step` of every area has been
    /// recorded. A plant paced by the recorder (its `recorder_window_steps`) publishes no
    /// step beyond `step + window`, so what it has sent the recorder and the recorder has not
    /// yet handled stays bounded (the plant may then put inside its Zenoh callbacks: nothing
    /// it puts can fill a queue to the recorder). Nodes that are not paced ignore it.
    Recorded {
        step: u64,
    },
}

impl RunControl {
    /// Why this message cannot start a run (`None`: it can, or it is no `Start`). A decodable
    /// `Start` may still be nonsense: a negative, NaN or tiny speed factor would make a plant's
    /// period infinite or negative, an end before the first step or beyond [`MAX_RUN_STEPS`]
    /// would make it size its buffers from garbage. Receivers count such a message as rejected
    /// and drop it.
    pub fn start_problem(&self) -> Option<&'static str> {
        let RunCommand::Start {
            end_step,
            step_s,
            speed_factor,
        } = self.command
        else {
            return None;
        };
        if !(step_s.is_finite() && step_s > 0.0) {
            return Some("step_s is not a positive number");
        }
        if !(speed_factor == 0.0 || (SPEED_FACTOR_MIN..=SPEED_FACTOR_MAX).contains(&speed_factor)) {
            return Some("speed_factor is neither 0 (lockstep) nor in [1e-3, 1e4]");
        }
        if end_step <= self.header.step {
            return Some("end_step is not after the first step");
        }
        if end_step - self.header.step > MAX_RUN_STEPS {
            return Some("more steps than MAX_RUN_STEPS");
        }
        None
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum StopReason {
    /// `end_step` reached.
    Completed,
    /// An operator asked for it (Ctrl-C, test harness).
    Interrupted,
    /// A node went away or reported [`NodeState::Failed`].
    NodeFailed,
    /// The coordinator itself hit an error.
    Error,
}

/// Any node -> recorder/coordinator: health and counters.
/// Key: `lfc/<run>/status/<role>/<i>`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeStatus {
    pub header: Header,
    pub state: NodeState,
    pub counters: NodeCounters,
    /// What the node's process costs and how it is scheduled (version 3): the coordinator
    /// cannot read another host's `/proc`, so every node reports its own.
    pub process: ProcessReport,
}

/// The node's own process as its kernel reports it, when the status is sent. Zero (and
/// [`SchedulingClass::Unknown`]) where the platform does not tell.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessReport {
    /// Scheduling class of the node's main thread (its Zenoh threads inherit it).
    pub scheduling: SchedulingClass,
    /// Real-time priority (1..=99 for FIFO and round-robin; 0 for time-sharing).
    pub priority: u8,
    /// Peak resident set size since the process started (Linux `ru_maxrss`, `VmHWM`), KiB.
    pub peak_rss_kib: u64,
    /// CPU time in user mode since the process started, seconds, all threads.
    pub cpu_user_s: f64,
    /// CPU time in the kernel since the process started, seconds, all threads.
    pub cpu_system_s: f64,
}

/// The kernel's scheduling class of a thread, as [`ProcessReport`] carries it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SchedulingClass {
    /// Not reported (another platform, or the call failed).
    #[default]
    Unknown,
    /// `SCHED_OTHER`, `SCHED_BATCH` or `SCHED_IDLE`: the time-sharing classes.
    TimeSharing,
    /// `SCHED_FIFO`.
    Fifo,
    /// `SCHED_RR`.
    RoundRobin,
    /// `SCHED_DEADLINE`.
    Deadline,
}

impl SchedulingClass {
    /// As the run summary names it: `"unknown"`, `"normal"`, `"fifo"`, `"round-robin"`,
    /// `"deadline"`.
    pub fn name(self) -> &'static str {
        match self {
            SchedulingClass::Unknown => "unknown",
            SchedulingClass::TimeSharing => "normal",
            SchedulingClass::Fifo => "fifo",
            SchedulingClass::RoundRobin => "round-robin",
            SchedulingClass::Deadline => "deadline",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum NodeState {
    Starting,
    Ready,
    Running,
    Finished,
    Failed,
}

/// Cumulative since the node started. A plain struct rather than a map so
/// its layout is fixed; a new field makes a new version.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NodeCounters {
    pub messages_sent: u64,
    pub messages_received: u64,
    /// Payloads that failed [`crate::decode`] for any reason but a version
    /// mismatch.
    pub decode_errors: u64,
    /// Well-formed payloads refused: other version, header not matching its
    /// key, values out of range.
    pub rejected: u64,
    /// Duplicates or out-of-date messages (seq not increasing, step already
    /// past).
    pub stale: u64,
    pub deadline_overruns: u64,
    /// Steps in which a fallback (e.g. holding the last command) was used.
    pub fallbacks: u64,
    pub last_step: u64,
    /// 0 when unknown, like the latencies below.
    pub jitter_p99_s: f64,
    pub latency_p50_s: f64,
    pub latency_p99_s: f64,
    pub latency_p999_s: f64,
    /// Separate spells of `fallbacks` (plant: command-timeout episodes; controller: stale spells).
    pub fallback_episodes: u64,
    /// What this node's receiving channels did, indexed by [`ChannelKind`] (summed over links).
    pub channels: [ChannelCounters; CHANNEL_KINDS],
}

/// The data channels that can be impaired, in the order of [`NodeCounters::channels`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ChannelKind {
    /// plant i -> controller i (`area/<i>/meas`)
    Measurement,
    /// controller i -> plant i (`area/<i>/cmd`)
    Command,
    /// plant j -> plant i (`area/<j>/freq`, tie-line neighbours)
    Frequency,
}

/// Number of [`ChannelKind`]s.
pub const CHANNEL_KINDS: usize = 3;

impl ChannelKind {
    pub const ALL: [ChannelKind; CHANNEL_KINDS] = [
        ChannelKind::Measurement,
        ChannelKind::Command,
        ChannelKind::Frequency,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn name(self) -> &'static str {
        match self {
            ChannelKind::Measurement => "measurement",
            ChannelKind::Command => "command",
            ChannelKind::Frequency => "frequency",
        }
    }
}

/// Counters of one receiving channel (the emulated impairment and the sequence rules).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChannelCounters {
    /// Messages that entered the channel.
    pub offered: u64,
    /// Lost by the loss model.
    pub dropped: u64,
    /// Extra copies made by the duplication model.
    pub duplicated: u64,
    /// Copies held back by a delay of at least one tick (a step in lockstep).
    pub delayed: u64,
    /// Copies released to the node.
    pub delivered: u64,
    /// Released copies of a message already applied (never applied twice).
    pub discarded_duplicate: u64,
    /// Released copies older than one already applied (never applied backwards).
    pub discarded_out_of_order: u64,
    /// Applied messages that were not the newest the sender had sent by then (age >= 1 tick).
    pub applied_late: u64,
}

/// `offered=N delivered=N dropped=N ...`, the serialized field names, for log lines.
impl fmt::Display for ChannelCounters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "offered={} delivered={} dropped={} duplicated={} delayed={} \
             discarded_duplicate={} discarded_out_of_order={} applied_late={}",
            self.offered,
            self.delivered,
            self.dropped,
            self.duplicated,
            self.delayed,
            self.discarded_duplicate,
            self.discarded_out_of_order,
            self.applied_late
        )
    }
}
