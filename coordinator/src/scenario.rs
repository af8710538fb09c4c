//! Scenario files (TOML): parsing, `--set key=value` overrides, validation with file, line,
//! field and allowed range, and resolution into the models and schedules a run needs.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use controller_node::ControllerConfig;
use plant_node::model::{AreaParams, TieLine};
use plant_node::presets::{PlantSystem, Preset, PRESET_NAMES};
use plant_node::Nonlinearities;
use serde::{Deserialize, Serialize};

use crate::disturbance::DisturbanceSchedule;

/// A scenario error that names the file, the line (where known), the field and what is allowed.
/// An error in a value a `--set` override gave names the override (`set`) instead of a line.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    pub file: String,
    pub line: Option<usize>,
    pub field: String,
    pub message: String,
    /// The `--set key=value` the failing value came from (then `line` is None).
    pub set: Option<String>,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (&self.set, self.line) {
            (Some(set), _) => write!(
                f,
                "{}: --set {}: field `{}`: {}",
                self.file, set, self.field, self.message
            ),
            (None, Some(line)) => write!(
                f,
                "{}:{}: field `{}`: {}",
                self.file, line, self.field, self.message
            ),
            (None, None) => write!(f, "{}: field `{}`: {}", self.file, self.field, self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

/// A selector of areas in disturbance events: a 1-based area number or "all".
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum AreaSelector {
    One(i64),
    Named(String),
}

/// What [`AreaSelector`]'s deserializer expects; [`Scenario::from_str`] adds the preset's areas.
const AREA_EXPECTED: &str = "an area number or \"all\"";

impl<'de> Deserialize<'de> for AreaSelector {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = AreaSelector;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(AREA_EXPECTED)
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<AreaSelector, E> {
                Ok(AreaSelector::One(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<AreaSelector, E> {
                i64::try_from(v)
                    .map(AreaSelector::One)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<AreaSelector, E> {
                Ok(AreaSelector::Named(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

impl AreaSelector {
    pub fn includes(&self, area: usize) -> bool {
        match self {
            AreaSelector::One(n) => *n == area as i64 + 1,
            AreaSelector::Named(s) => s == "all",
        }
    }
}

/// A step of value `value_pu` on `[from_s, until_s)` (until the end when `until_s` is absent).
/// Overlapping events add.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepEvent {
    pub area: AreaSelector,
    pub from_s: f64,
    #[serde(default)]
    pub until_s: Option<f64>,
    pub value_pu: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSection {
    pub enabled: bool,
    pub load_std_pu: f64,
    pub pv_std_pu: f64,
    pub wind_std_pu: f64,
    /// The noise is drawn every `sample_period_s` and held (independent of the step).
    pub sample_period_s: f64,
    pub seed: u64,
}

impl Default for NoiseSection {
    fn default() -> Self {
        NoiseSection {
            enabled: false,
            load_std_pu: 0.01,
            pv_std_pu: 0.01,
            wind_std_pu: 0.01,
            sample_period_s: 0.1,
            seed: 1,
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceSection {
    pub load: Vec<StepEvent>,
    pub pv: Vec<StepEvent>,
    pub wind: Vec<StepEvent>,
    /// Time series (measured or synthetic) on top of the steps: `[[disturbances.profile]]`.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub profile: Vec<ProfileSpec>,
    pub noise: NoiseSection,
}

/// The disturbance input a profile drives (the index is the schedule's channel).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisturbanceKind {
    Load,
    Pv,
    Wind,
}

impl DisturbanceKind {
    pub fn channel(self) -> usize {
        match self {
            DisturbanceKind::Load => 0,
            DisturbanceKind::Pv => 1,
            DisturbanceKind::Wind => 2,
        }
    }
}

/// How a profile's value is read between two samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// A straight line between the two samples.
    #[default]
    Linear,
    /// The earlier sample's value until the next sample (a zero-order hold).
    Hold,
}

/// A time series of one disturbance input in one area (or all): the value on
/// `[first sample, last sample)`, 0 outside it, added to the steps and the noise. Read at each
/// step's start, like the steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSpec {
    pub kind: DisturbanceKind,
    pub area: AreaSelector,
    /// A CSV file with the header `time_s,value_pu` (lines starting with `#` skipped), relative
    /// to the scenario file's directory. Read at load; `scenario.resolved.toml` holds its
    /// samples inline instead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// `[[time_s, value_pu], ...]`, times increasing; what `file` was read into.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub samples: Vec<Vec<f64>>,
    #[serde(default)]
    pub interpolation: Interpolation,
}

/// Largest profile value (pu), the steps' own bound.
pub const MAX_PROFILE_VALUE_PU: f64 = 100.0;
/// Latest profile time (s), the steps' own bound.
pub const MAX_PROFILE_TIME_S: f64 = 1e6;

/// Overrides of an area's physical parameters (every field optional).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AreaOverride {
    pub inertia_h_s: Option<f64>,
    pub damping_d_pu: Option<f64>,
    pub droop_r_pu: Option<f64>,
    pub bias_beta_pu: Option<f64>,
    pub turbine_time_s: Option<f64>,
    pub turbine_gain: Option<f64>,
    pub governor_time_s: Option<f64>,
    pub governor_gain: Option<f64>,
    pub ace_integral_gain: Option<f64>,
    pub pv_time_s: Option<f64>,
    pub pv_gain: Option<f64>,
    pub wind_time_s: Option<f64>,
    pub wind_gain: Option<f64>,
}

/// One tie line of `[[system.tie_line]]`: the two areas it connects and its synchronising
/// coefficient.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TieLineSpec {
    /// The two areas (1-based) at its ends. A list, not a pair type, so that a list of the
    /// wrong length gets the field's own message instead of the deserializer's.
    pub between: Vec<i64>,
    /// Synchronising torque coefficient T_ij (pu power per rad).
    pub sync_coefficient_pu_per_rad: f64,
}

/// Largest `system.areas`: the in-process scaling bench runs 1024 areas; four times that
/// still fits a run's trace in a few hundred MB at the default step for a minute.
pub const MAX_AREAS: i64 = 4096;

/// Upper end of a tie line's T_ij (pu/rad): the presets' lines are 0.07-1.33.
pub const MAX_SYNC_COEFFICIENT_PU_PER_RAD: f64 = 100.0;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemSection {
    pub preset: String,
    /// Number of areas; the preset's when absent. Areas beyond the preset's take its areas'
    /// parameters in turn (area N+1 those of area 1 ...), which `area` then overrides. Any
    /// other count than the preset's needs `tie_line`. Wider than `usize` so that any integer
    /// gets the range error, not a type error.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub areas: Option<i64>,
    /// The grid's tie lines; they replace the preset's when given (`tie_line = []`: none).
    /// Two lines between the same areas add their T_ij (parallel lines).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tie_line: Option<Vec<TieLineSpec>>,
    /// Per-area overrides keyed by 1-based area number or "all" (applied first).
    pub area: BTreeMap<String, AreaOverride>,
}

impl Default for SystemSection {
    fn default() -> Self {
        SystemSection {
            preset: "ieee39-4area".into(),
            areas: None,
            tie_line: None,
            area: BTreeMap::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSection {
    pub duration_s: f64,
    /// The one base step: plant step, measurement period and control period.
    #[serde(default = "default_step")]
    pub step_s: f64,
}

fn default_step() -> f64 {
    0.01
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReportSection {
    /// Settling band as a fraction of the area's peak |df| (and |dP_tie|).
    pub settling_band_fraction: f64,
    /// Lower bound of the settling band (pu).
    pub settling_floor_pu: f64,
}

impl Default for ReportSection {
    fn default() -> Self {
        ReportSection {
            settling_band_fraction: 0.02,
            settling_floor_pu: 1e-4,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeSection {
    /// Realtime pacing: 1.0 = wall clock, > 1 faster.
    pub speed_factor: f64,
    /// What the coordinator of a distributed run subscribes to and records.
    pub record: RecordSelection,
    /// Which CPUs the node processes the coordinator starts may run on.
    pub cpu_affinity: CpuAffinity,
    /// Where lockstep nodes handle their per-step messages.
    pub dispatch: Dispatch,
    /// The scheduling class of the run's processes (`SCHED_FIFO` for realtime with headroom).
    pub scheduling: SchedulingSetting,
    /// The nodes' `SCHED_FIFO` priority where `scheduling` makes the run real-time (2..=99; the
    /// coordinator runs one below; wider than `u8` here so that any integer gets the range
    /// error, not a type error).
    pub fifo_priority: i64,
    /// The kind of Zenoh link between the coordinator and the nodes it starts itself.
    pub link: LinkSetting,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        RuntimeSection {
            speed_factor: 1.0,
            record: RecordSelection::Auto,
            cpu_affinity: CpuAffinity::Auto,
            dispatch: Dispatch::Auto,
            scheduling: SchedulingSetting::Inherit,
            fifo_priority: DEFAULT_FIFO_PRIORITY,
            link: LinkSetting::Auto,
        }
    }
}

/// The Zenoh links of a run whose Zenoh configuration the coordinator chooses
/// (`runtime.link`; no `--zenoh-config` and no `--listen`). With a file, a router or other
/// hosts, the file says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkSetting {
    /// (The default.) `unix` where the coordinator starts every node itself, `tcp` where some
    /// node is started by someone else (`--attach`, `--external`), who may not speak Zenoh's
    /// Unix-socket link.
    #[default]
    Auto,
    /// TCP on 127.0.0.1, the coordinator on a free port and each node on one of its own.
    Tcp,
    /// Unix stream sockets in a fresh directory under the system's temporary directory
    /// (`lfc-<coordinator pid>-<n>-<run id>`, removed at the end of the run). The kernel's path is shorter than
    /// loopback TCP's: a 4-area lockstep step cost 0.78-0.89x the CPU and made 1.13-1.29x the
    /// steps/s in six alternating pairs (docs/benchmarks.md). Only between processes of one host, and only
    /// for nodes the coordinator starts.
    Unix,
}

impl LinkSetting {
    pub fn name(self) -> &'static str {
        match self {
            LinkSetting::Auto => "auto",
            LinkSetting::Tcp => "tcp",
            LinkSetting::Unix => "unix",
        }
    }
}

/// `runtime.speed_factor` (and the command line's `--speed`): from one simulated second per
/// about 17 wall minutes to 10^4 times the wall clock. Below, the nodes' periods would be
/// absurd. The wire's own limits: a node drops a `Start` outside them.
pub const SPEED_FACTOR_RANGE: std::ops::RangeInclusive<f64> =
    proto::SPEED_FACTOR_MIN..=proto::SPEED_FACTOR_MAX;

/// The default `runtime.fifo_priority`: above every ordinary process, below the kernel's
/// interrupt threads (50), so the network path that delivers a node's messages still runs.
pub const DEFAULT_FIFO_PRIORITY: i64 = 10;

/// `runtime.fifo_priority`: what `SCHED_FIFO` accepts (1..=99), less the lowest, which is the
/// coordinator's when the nodes are at 2.
pub const FIFO_PRIORITY_RANGE: std::ops::RangeInclusive<i64> = 2..=99;

/// The scheduling class of the processes of a distributed run (`runtime.scheduling`), applied
/// by every node to itself before it opens its session (so also by nodes started by hand from
/// the written configurations) and by the coordinator to itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SchedulingSetting {
    /// (The default.) The class the coordinator was started with (`chrt -f 10 coordinator run
    /// ...` makes the whole run real-time), for every process.
    #[default]
    Inherit,
    /// `SCHED_OTHER`, also where the coordinator was started real-time.
    Normal,
    /// `SCHED_FIFO` at `fifo_priority` for every node and one below for the coordinator; a
    /// process that may not (not root, no `CAP_SYS_NICE`, `RLIMIT_RTPRIO` too low) fails with
    /// an error. For realtime runs with CPU headroom: at 1 kHz here it cut the deadline
    /// overruns from 21-31 to 5-14 per run and the p99 / p99.9 measurement-to-command latency
    /// from 0.92-0.95 / 2.9-3.2 ms to 0.31-0.54 / 1.4-1.5 ms, since a tick or a hop no longer
    /// waits behind ordinary work. Not the default, because on a saturated machine it is worse
    /// than nothing: at speed 20 (not reached: 15.4-18.1) the kernel's real-time throttling (95 %
    /// of each second) or a starved recorder stopped the loop for up to 200 ms, and GITSMC
    /// runs went unstable (docs/benchmarks.md). Lockstep, with its steps taken in the
    /// callbacks, runs 1.03-1.30x faster in it (the nodes run in wake-up order and the CPUs
    /// idle less), but for the run's length the machine's other work gets only what the nodes
    /// leave, which is why lockstep does not choose it either.
    Fifo,
}

impl SchedulingSetting {
    pub fn name(self) -> &'static str {
        match self {
            SchedulingSetting::Inherit => "inherit",
            SchedulingSetting::Normal => "normal",
            SchedulingSetting::Fifo => "fifo",
        }
    }

    /// What each node of the run applies to itself (`fifo_priority` as validated, in
    /// [`FIFO_PRIORITY_RANGE`]; anything else is left for [`transport::sched::apply`] to
    /// refuse).
    pub fn resolve(self, fifo_priority: i64) -> transport::sched::Scheduling {
        use transport::sched::Scheduling;
        match self {
            SchedulingSetting::Inherit => Scheduling::Inherit,
            SchedulingSetting::Normal => Scheduling::Normal,
            SchedulingSetting::Fifo => Scheduling::Fifo {
                priority: u8::try_from(fifo_priority).unwrap_or(0),
            },
        }
    }

    /// What the coordinator applies to itself: the nodes' class, one priority below them under
    /// `fifo`, so that recording never runs ahead of a tick or a hop of the control loop.
    pub fn resolve_for_coordinator(self, fifo_priority: i64) -> transport::sched::Scheduling {
        self.resolve(fifo_priority - 1)
    }
}

/// The recorder's window under lockstep pacing: what a plant has sent the recorder and the
/// recorder has not yet handled is then at most this many steps of its measurements and
/// frequency shares (and of its controller's commands), 66 small messages per link. It has to
/// fit where a `put` does not wait: Zenoh's link queue holds two express messages, and the
/// kernel's socket buffers about 150 of these small ones (the default 128 KB receive buffer
/// counts each segment's allocation, not its payload). 128 steps did not fit under
/// `record = "all"` (a link stalled and was closed); 32 leaves 2x margin.
pub const RECORDER_WINDOW_STEPS: u64 = 32;

/// How often (in recorded steps) the coordinator publishes `Recorded` while pacing.
pub const RECORDED_EVERY_STEPS: u64 = 8;

/// Where a lockstep node handles the messages that drive its steps (commands and neighbour
/// shares for a plant, measurements for a controller). Never changes a run's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dispatch {
    /// (The default.) In lockstep, inside the Zenoh subscriber callback: plants step there and
    /// controllers answer there. A `put` blocked in a callback blocks the session's only I/O
    /// thread (`transport::Shared`), so everything a callback puts per step must go to peers
    /// that cannot fall far behind: the lockstep partners, and the recorder only when it
    /// paces the plants. With `record = "blocks"` it gets nothing per step; with `"all"` and
    /// `"measurements"` it publishes `Recorded` and each plant stays within
    /// [`RECORDER_WINDOW_STEPS`] of it. It saves the hand-off to the node thread, two context
    /// switches per message (docs/benchmarks.md). In real time, plants take their commands and
    /// shares into their channels there (the step stays on the node thread, at its deadline)
    /// and controllers answer there: what they put goes to peers whose I/O threads never wait
    /// for their node threads, so those links drain while the peers run. A realtime controller
    /// whose plant is an outside process (`--external plant-<i>`) answers on its node thread,
    /// since nothing is known of how that process drains its link.
    #[default]
    Auto,
    /// Every message goes to the node thread (for comparison).
    Thread,
}

impl Dispatch {
    pub fn name(self) -> &'static str {
        match self {
            Dispatch::Auto => "auto",
            Dispatch::Thread => "thread",
        }
    }

    /// Whether lockstep plants step, and lockstep controllers answer, inside their callbacks
    /// (under every recording: pacing and batched puts make it safe).
    pub fn in_callbacks(self) -> bool {
        self == Dispatch::Auto
    }

    /// How far (in steps) a plant may run ahead of what the recorder has recorded; 0 = not
    /// paced. Pacing is needed where lockstep plants step in callbacks and the recorder
    /// subscribes to their per-step messages; realtime plants never wait for the recorder.
    pub fn recorder_window_steps(self, record: RecordSelection, lockstep: bool) -> u64 {
        debug_assert_ne!(record, RecordSelection::Auto, "resolve the recording first");
        if lockstep && self.in_callbacks() && record != RecordSelection::Blocks {
            RECORDER_WINDOW_STEPS
        } else {
            0
        }
    }
}

/// CPU placement of the node processes a distributed run starts itself (attached and external
/// nodes are placed by whoever starts them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CpuAffinity {
    /// (The default.) `areas` in lockstep, `none` in realtime.
    #[default]
    Auto,
    /// The scheduler places every process anywhere.
    None,
    /// Area i's plant and controller share one CPU, the areas split into contiguous blocks over
    /// the CPUs the coordinator may use (areas 1-2 on the first, 3-4 on the second of two). The
    /// plant -> controller -> plant round trip of every step then never has to wake another
    /// (possibly halted) vCPU; the coordinator stays unpinned. Nothing is pinned on a single
    /// CPU. On the 2-vCPU machine: lockstep +30..75 % steps/s; realtime 1 kHz p99 latency
    /// -25 % on a quiet machine, but with two realtime runs at speed 20 at once 2 of 6 pinned
    /// GITSMC runs went unstable (0 of 6 unpinned): one CPU's areas then slip their schedule
    /// more than the other's, and no migration evens it out (docs/benchmarks.md).
    Areas,
}

impl CpuAffinity {
    /// `auto` resolved for a time mode: placement never changes a lockstep run's numbers, only
    /// its speed; in realtime the scheduler's balancing keeps the areas' schedules together.
    pub fn resolved(self, lockstep: bool) -> CpuAffinity {
        match self {
            CpuAffinity::Auto if lockstep => CpuAffinity::Areas,
            CpuAffinity::Auto => CpuAffinity::None,
            other => other,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            CpuAffinity::Auto => "auto",
            CpuAffinity::None => "none",
            CpuAffinity::Areas => "areas",
        }
    }
}

/// What the coordinator of a distributed run subscribes to (and so records in run.mcap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordSelection {
    /// (The default.) `blocks` in lockstep, `all` in realtime and with an outside plant
    /// ([`RecordSelection::resolve`]). A lockstep run is deterministic and every step waits for
    /// its inputs, so the wire holds nothing the plants' measurements do not: each echoes the
    /// command the plant applied and where it came from, and the frequency shares are the
    /// plant emulators' own exchange, whose effect is in every recorded tie-line flow. A rerun
    /// reproduces the run exactly, also what the open block of a plant killed mid-run had not
    /// sent yet. Copies of the per-step messages to the recorder would cost 12 more deliveries
    /// per step of the 4-area scenario (1.6-1.8x the CPU per step, docs/benchmarks.md) and add
    /// no information about the run. In realtime the wire is the experiment (latency, loss,
    /// foreign publishers), and everything on it is recorded.
    #[default]
    Auto,
    /// Every message of the run: measurements, commands, frequency shares, disturbance blocks,
    /// clock and status.
    All,
    /// Measurements and node status only. The trace, the indices and the report are the same
    /// (each measurement echoes the command the plant applied), but the raw commands and
    /// frequency shares are not recorded. Every subscription is a copy of each message sent to
    /// the coordinator: this drops 8 of the 30 deliveries per lockstep step of the 4-area
    /// scenario (lockstep about 20 % faster here; docs/benchmarks.md).
    Measurements,
    /// The same as `measurements` in run.mcap (every measurement on its `area/<i>/meas`
    /// channel, and node status), but each plant sends the coordinator its measurements in
    /// blocks (`area/<i>/record`, a `MeasurementBlock` of up to 128 steps or 50 ms of wall
    /// time) instead of the coordinator subscribing to every `meas`: one delivery to the
    /// coordinator per area and block instead of per area and step. The trace and the
    /// indices are the same (tested); the coordinator sees progress in blocks.
    Blocks,
}

impl RecordSelection {
    /// What `auto` means for a run in `lockstep` (or realtime), with or without a plant that is
    /// an outside process (`--external plant-<i>`: it speaks the wire contract, but need not
    /// send `MeasurementBlock`s, so its run records the wire); the other selections stand.
    pub fn resolve(self, lockstep: bool, external_plant: bool) -> RecordSelection {
        match self {
            RecordSelection::Auto if lockstep && !external_plant => RecordSelection::Blocks,
            RecordSelection::Auto => RecordSelection::All,
            other => other,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            RecordSelection::Auto => "auto",
            RecordSelection::All => "all",
            RecordSelection::Measurements => "measurements",
            RecordSelection::Blocks => "blocks",
        }
    }
}

/// The file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub system: SystemSection,
    pub time: TimeSection,
    #[serde(default)]
    pub controller: ControllerConfig,
    #[serde(default)]
    pub disturbances: DisturbanceSection,
    #[serde(default)]
    pub nonlinear: Nonlinearities,
    #[serde(default)]
    pub report: ReportSection,
    #[serde(default)]
    pub runtime: RuntimeSection,
    /// Emulated network impairments per channel (all areas, or per receiving area).
    #[serde(default)]
    pub impairments: transport::channel::Impairments,
    /// What nodes do when data does not arrive.
    #[serde(default)]
    pub resilience: transport::channel::Resilience,
}

/// A scenario ready to run.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub file: ScenarioFile,
    /// The TOML text after overrides: what experiments derive their cells from (further
    /// overrides apply to it as to the file). Defaults stay implicit here; the file written
    /// beside results is [`Scenario::complete_toml`].
    pub resolved_toml: String,
    pub source: String,
    /// Every `--set` applied to the file, in order (for a derived scenario, its base's and
    /// then its own): `simulate --set` with each of them reproduces this scenario.
    pub overrides: Vec<String>,
    pub system: PlantSystem,
    pub steps: u64,
    pub disturbances: DisturbanceSchedule,
}

impl Scenario {
    pub fn name(&self) -> &str {
        &self.file.name
    }

    pub fn step_s(&self) -> f64 {
        self.file.time.step_s
    }

    pub fn area_count(&self) -> usize {
        self.system.model.area_count()
    }

    /// Every field of the scenario at the value its runs use, defaults included, as TOML with
    /// a header comment: `scenario.resolved.toml` beside every result. The file as written
    /// leaves out what has a default (controller gains, resilience, noise seed ...) and names
    /// the preset, not its parameters, so a later version with other defaults would run it
    /// differently; this text pins them. The preset's per-area parameters are written out as
    /// `[system.area.<i>]` (numbered areas only, so no `all` entry is left to apply first),
    /// with `system.areas` and every tie line as `[[system.tie_line]]`; what the scenario
    /// cannot set (a matrix preset's matrices and lines) stays the preset's and is listed in
    /// the header for comparison. Loading it gives the same plant,
    /// controllers, disturbances and results (tested); its own `complete_toml` is the same text.
    pub fn complete_toml(&self) -> String {
        let mut file = self.file.clone();
        if let Some(params) = &self.system.params {
            file.system.areas = Some(params.len() as i64);
            file.system.tie_line = Some(tie_line_specs_of(&self.system.tie_lines));
            file.system.area = params
                .iter()
                .enumerate()
                .map(|(i, p)| ((i + 1).to_string(), area_override_of(p)))
                .collect();
        }
        // The samples a file was read into, inline: the file beside the results is complete.
        for p in &mut file.disturbances.profile {
            p.file = None;
        }
        // Off means off, but the substeps of a nonlinearity that is on default in plant-node.
        if file.nonlinear.has_state_nonlinearity() {
            file.nonlinear
                .rk4_substeps
                .get_or_insert(plant_node::stepper::DEFAULT_RK4_SUBSTEPS);
        }
        // Every field of ScenarioFile serializes (plain structs, maps with string keys,
        // options skipped when None): a failure is a bug in a type, not in the input.
        let body = toml::to_string(&file).expect("a ScenarioFile serializes to TOML");
        let first = format!(
            "# Generated by coordinator {} (commit {}{}) from {}{}.",
            env!("CARGO_PKG_VERSION"),
            crate::provenance::GIT_COMMIT,
            if crate::provenance::git_dirty() == Some(true) {
                ", with uncommitted changes"
            } else {
                ""
            },
            self.source,
            if self.overrides.is_empty() {
                String::new()
            } else {
                format!(" with --set {}", self.overrides.join(" --set "))
            }
        );
        // A line break in a path or a --set value would end the comment.
        let mut head = first.replace(['\r', '\n'], " ");
        head.push_str(
            "\n# Complete: every field at the value the run used, defaults included, so that other\n\
             # defaults in a later version cannot change it; `coordinator simulate` runs it as is.\n",
        );
        if self.system.params.is_none() {
            head.push_str(&format!(
                "# Not scenario fields, the preset {}'s in this version: the printed state-space \
                 matrices and the tie lines (area-area: T_ij pu/rad)",
                self.system.preset
            ));
            for t in &self.system.tie_lines {
                head.push_str(&format!(
                    " {}-{}: {:?}",
                    t.area_a + 1,
                    t.area_b + 1,
                    t.sync_coefficient_pu
                ));
            }
            head.push_str(".\n");
        }
        head.push('\n');
        head + &body
    }

    /// Loads `path`, applies `overrides` (`dotted.path=value`), validates, resolves, and logs
    /// what is allowed but probably not meant ([`warnings`]).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let scenario = Scenario::load_quietly(path, overrides)?;
        // Here, once per file the user names, not in from_str: sweeps and Monte Carlo derive a
        // scenario per cell from the resolved text.
        for w in warnings(&scenario.file) {
            tracing::warn!("{}: {w}", path.display());
        }
        Ok(scenario)
    }

    /// [`Scenario::load`] without the warnings: for variants a tool derives itself (the bench
    /// shortens the paper scenario to a few seconds, which leaves its disturbances after the
    /// end on purpose).
    pub fn load_quietly(path: &Path, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: file.clone(),
            line: None,
            field: "-".into(),
            message: format!("cannot read: {e}"),
            set: None,
        })?;
        Scenario::from_str(&text, &file, overrides)
    }

    pub fn from_str(
        text: &str,
        file: &str,
        overrides: &[String],
    ) -> Result<Scenario, ScenarioError> {
        let mut doc: toml_edit::DocumentMut =
            text.parse()
                .map_err(|e: toml_edit::TomlError| ScenarioError {
                    file: file.into(),
                    line: e.span().map(|s| line_at(text, s.start)),
                    field: e
                        .span()
                        .and_then(|s| field_at_bad_token(text, s))
                        .unwrap_or_else(|| "-".into()),
                    message: format!("not valid TOML: {}", e.message()),
                    set: None,
                })?;
        for o in overrides {
            apply_override(&mut doc, o).map_err(|message| ScenarioError {
                file: file.into(),
                line: None,
                field: override_key(o).to_string(),
                message,
                set: Some(o.trim().to_string()),
            })?;
        }
        let resolved = doc.to_string();
        let origin = Origin {
            file,
            text,
            resolved: &resolved,
            overrides,
        };
        let parsed: ScenarioFile =
            toml::from_str(&resolved).map_err(|e| origin.deserialize_error(&e))?;
        check_area_controller_types(&resolved).map_err(|e| origin.deserialize_error(&e))?;
        let problems = validate(&parsed);
        if let Some((field, message)) = problems.into_iter().next() {
            return Err(origin.error(field, message));
        }
        let mut parsed = parsed;
        resolve_profiles(&mut parsed.disturbances.profile, Path::new(file))
            .map_err(|(field, message)| origin.error(field, message))?;
        let system = resolve_system(&parsed.system)
            .map_err(|(field, message)| origin.error(field, message))?;
        let steps = (parsed.time.duration_s / parsed.time.step_s).round() as u64;
        let n = system.model.area_count();
        // Every area a step event or a profile names, with its field.
        let d = &parsed.disturbances;
        let event_areas = [("load", &d.load), ("pv", &d.pv), ("wind", &d.wind)]
            .into_iter()
            .flat_map(|(kind, events)| {
                events
                    .iter()
                    .enumerate()
                    .map(move |(k, ev)| (format!("disturbances.{kind}.{k}.area"), &ev.area))
            });
        let profile_areas = d
            .profile
            .iter()
            .enumerate()
            .map(|(k, p)| (format!("disturbances.profile.{k}.area"), &p.area));
        for (field, area) in event_areas.chain(profile_areas) {
            let ok = match area {
                AreaSelector::One(a) => *a >= 1 && *a <= n as i64,
                AreaSelector::Named(s) => s == "all",
            };
            if !ok {
                return Err(origin.error(
                    field,
                    format!("must be an area number in 1..={n} or \"all\""),
                ));
            }
        }
        for key in parsed.controller.area.keys() {
            let field = format!("controller.area.{key}");
            let Some(area) = key
                .parse::<usize>()
                .ok()
                .filter(|a| (1..=n).contains(a) && a.to_string() == *key)
            else {
                return Err(origin.error(
                    field,
                    format!("`{key}` is not an area: use an area number in 1..={n}"),
                ));
            };
            let config = parsed
                .controller
                .for_area(area - 1)
                .map_err(|e| origin.error(field.clone(), e.message))?;
            let problems = controller_problems(&field, &config, parsed.time.step_s);
            if let Some((field, message)) = problems.into_iter().next() {
                return Err(origin.error(field, message));
            }
        }
        for key in parsed.impairments.area.keys() {
            if key.parse::<usize>().is_ok_and(|a| a > n) {
                return Err(origin.error(
                    format!("impairments.area.{key}"),
                    format!("must be an area number in 1..={n}"),
                ));
            }
        }
        let disturbances = DisturbanceSchedule::new(&parsed.disturbances, n, parsed.time.step_s);
        Ok(Scenario {
            file: parsed,
            resolved_toml: resolved,
            source: file.into(),
            overrides: overrides.iter().map(|o| o.trim().to_string()).collect(),
            system,
            steps,
            disturbances,
        })
    }
}

/// Where a scenario's values came from: the file's text and the `--set` overrides applied to
/// it (giving `resolved`, the text that is parsed). Errors in a value an override set name the
/// override; all others the line of the file.
struct Origin<'a> {
    file: &'a str,
    text: &'a str,
    resolved: &'a str,
    overrides: &'a [String],
}

impl Origin<'_> {
    /// The last override that set `field` (its key is the field, or one is a prefix of the
    /// other at a segment boundary).
    fn override_of(&self, field: &str) -> Option<&str> {
        self.overrides
            .iter()
            .rev()
            .map(|o| o.as_str())
            .find(|o| keys_overlap(override_key(o), field))
    }

    /// An error in the dotted `field`.
    fn error(&self, field: String, message: String) -> ScenarioError {
        match self.override_of(&field) {
            Some(o) => ScenarioError {
                file: self.file.into(),
                line: None,
                field,
                message,
                set: Some(o.trim().to_string()),
            },
            None => ScenarioError {
                file: self.file.into(),
                line: line_of_field(self.text, &field),
                field,
                message,
                set: None,
            },
        }
    }

    /// An error of the deserializer, which knows the position in `resolved` (mostly) but not
    /// the field.
    fn deserialize_error(&self, e: &toml::de::Error) -> ScenarioError {
        let message = e.message().to_string();
        let mut field = e
            .span()
            .and_then(|s| field_at_offset(self.resolved, s.start));
        let unknown = unknown_field_name(&message);
        if let Some(x) = unknown {
            // The span is that of the table holding the unknown key, or of the key itself.
            field = Some(match field {
                Some(p) if p == x || p.ends_with(&format!(".{x}")) => p,
                Some(p) if !p.is_empty() => format!("{p}.{x}"),
                _ => x.to_string(),
            });
        }
        let by_field = field.as_deref().and_then(|f| self.override_of(f));
        // An unknown key an override added (not one written in the file): the override whose
        // path has that segment.
        let by_segment = || {
            let x = unknown?;
            if field
                .as_deref()
                .is_some_and(|f| locate_field(self.text, f).is_some_and(|(_, whole)| whole))
            {
                return None;
            }
            self.overrides
                .iter()
                .rev()
                .find(|o| override_key(o).split('.').any(|s| s == x))
        };
        if let Some(o) = by_field.or_else(|| by_segment().map(|o| o.as_str())) {
            let key = override_key(o);
            let field = match (field, unknown) {
                (Some(f), _) if keys_overlap(key, &f) => f,
                (_, Some(x)) => {
                    let segs: Vec<&str> = key.split('.').collect();
                    let end = segs
                        .iter()
                        .position(|s| *s == x)
                        .map_or(segs.len(), |i| i + 1);
                    segs[..end].join(".")
                }
                _ => key.to_string(),
            };
            let message = self.explain(&field, message);
            return ScenarioError {
                file: self.file.into(),
                line: None,
                field,
                message,
                set: Some(o.trim().to_string()),
            };
        }
        let line = field
            .as_deref()
            .and_then(|f| line_of_field(self.text, f))
            .or_else(|| {
                // Without overrides `resolved` is the file as written.
                if self.overrides.is_empty() {
                    e.span().map(|s| line_at(self.resolved, s.start))
                } else {
                    None
                }
            })
            .or_else(|| line_of_named_key(self.text, &message));
        let field = field.unwrap_or_else(|| "-".into());
        let message = self.explain(&field, message);
        ScenarioError {
            file: self.file.into(),
            line,
            field,
            message,
            set: None,
        }
    }

    /// The deserializer's message, with what `field` allows where it does not say.
    fn explain(&self, field: &str, message: String) -> String {
        if message.contains(AREA_EXPECTED) && is_event_area(field) {
            let allowed = match area_count(self.resolved) {
                Some(n) => format!("an area number in 1..={n} or \"all\""),
                None => AREA_EXPECTED.to_string(),
            };
            return message.replace(AREA_EXPECTED, &allowed);
        }
        if let Some(names) = choices_of(field) {
            // serde lists the variants itself after an unknown one ("expected `a` or `b`").
            if !message.contains("expected one of") && !message.contains("unknown variant") {
                let names: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
                return format!("{message}; allowed: {}", names.join(", "));
            }
        }
        message
    }
}

/// The dotted key of a `--set key=value`.
fn override_key(spec: &str) -> &str {
    spec.split_once('=').map_or(spec, |(k, _)| k).trim()
}

/// Whether an override of `key` sets `field`: the same path, or one a prefix of the other at a
/// segment boundary.
fn keys_overlap(key: &str, field: &str) -> bool {
    let under = |long: &str, short: &str| {
        long.strip_prefix(short)
            .is_some_and(|rest| rest.starts_with('.'))
    };
    !key.is_empty() && !field.is_empty() && (key == field || under(key, field) || under(field, key))
}

/// The key named by an "unknown field `x`, expected ..." message.
fn unknown_field_name(message: &str) -> Option<&str> {
    message.strip_prefix("unknown field `")?.split('`').next()
}

/// `disturbances.<kind>.<index>.area` (also of a profile).
fn is_event_area(field: &str) -> bool {
    let segs: Vec<&str> = field.split('.').collect();
    matches!(segs.as_slice(), ["disturbances", "load" | "pv" | "wind" | "profile", i, "area"] if i.parse::<usize>().is_ok())
}

/// Reads every profile's `file` (relative to `scenario`'s directory) into its `samples` and
/// checks the samples: at least two, each `[time_s, value_pu]`, times increasing within
/// [0, 1e6] s, values within +-100 pu. A file's errors name it and its line.
fn resolve_profiles(profiles: &mut [ProfileSpec], scenario: &Path) -> Result<(), (String, String)> {
    for (k, p) in profiles.iter_mut().enumerate() {
        let field = |name: &str| format!("disturbances.profile.{k}.{name}");
        // Where each sample came from, for the messages: a file's line, or the list's index.
        let origin: Vec<String>;
        let what: String;
        match &p.file {
            Some(_) if !p.samples.is_empty() => {
                return Err((
                    format!("disturbances.profile.{k}"),
                    "has both `file` and `samples`: give one".into(),
                ))
            }
            Some(name) => {
                let path = scenario.parent().unwrap_or(Path::new("")).join(name);
                let text = std::fs::read_to_string(&path).map_err(|e| {
                    (
                        field("file"),
                        format!("cannot read {}: {e}", path.display()),
                    )
                })?;
                let rows = parse_profile_csv(&text).map_err(|(line, m)| {
                    (field("file"), format!("{}:{line}: {m}", path.display()))
                })?;
                origin = rows
                    .iter()
                    .map(|(line, ..)| format!("{}:{line}", path.display()))
                    .collect();
                p.samples = rows.iter().map(|&(_, t, v)| vec![t, v]).collect();
                what = field("file");
            }
            None => {
                origin = (0..p.samples.len())
                    .map(|i| format!("sample {i}"))
                    .collect();
                what = field("samples");
            }
        }
        if p.samples.len() < 2 {
            return Err((
                what,
                format!(
                    "{} sample(s): a profile needs at least two (its value is defined from the \
                     first sample's time to the last one's)",
                    p.samples.len()
                ),
            ));
        }
        let mut previous: Option<f64> = None;
        for (i, sample) in p.samples.iter().enumerate() {
            let at = &origin[i];
            let [t, v] = sample[..] else {
                return Err((what, format!("{at}: {sample:?} must be [time_s, value_pu]")));
            };
            if !(t.is_finite() && (0.0..=MAX_PROFILE_TIME_S).contains(&t)) {
                return Err((
                    what,
                    format!(
                        "{at}: time_s {} is outside the allowed range [0, {MAX_PROFILE_TIME_S}]",
                        number(t)
                    ),
                ));
            }
            if let Some(before) = previous.filter(|b| t <= *b) {
                return Err((
                    what,
                    format!(
                        "{at}: time_s {} is not after the previous sample's {}: times must increase",
                        number(t),
                        number(before)
                    ),
                ));
            }
            if !(v.is_finite() && v.abs() <= MAX_PROFILE_VALUE_PU) {
                return Err((
                    what,
                    format!(
                        "{at}: value_pu {} is outside the allowed range [-{MAX_PROFILE_VALUE_PU}, {MAX_PROFILE_VALUE_PU}]",
                        number(v)
                    ),
                ));
            }
            previous = Some(t);
        }
    }
    Ok(())
}

/// A row of a profile CSV: (line, time_s, value_pu).
type ProfileRow = (usize, f64, f64);

/// The rows of a profile CSV: a `time_s,value_pu` header first (blank lines and lines
/// starting with `#` are skipped anywhere). Errors: (line, message).
fn parse_profile_csv(text: &str) -> Result<Vec<ProfileRow>, (usize, String)> {
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let Some((line, header)) = lines.next() else {
        return Err((1, "empty: expected the header `time_s,value_pu`".into()));
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    if columns != ["time_s", "value_pu"] {
        return Err((
            line,
            format!("header `{header}`: expected `time_s,value_pu`"),
        ));
    }
    lines
        .map(|(line, l)| {
            let cells: Vec<&str> = l.split(',').map(str::trim).collect();
            let [t, v] = cells[..] else {
                return Err((
                    line,
                    format!("`{l}`: expected two columns, time_s and value_pu"),
                ));
            };
            let number = |name: &str, cell: &str| {
                cell.parse::<f64>()
                    .map_err(|_| (line, format!("{name} `{cell}` is not a number")))
            };
            Ok((line, number("time_s", t)?, number("value_pu", v)?))
        })
        .collect()
}

/// The number of areas of `resolved`: its `system.areas`, else that of the preset it names
/// (the default one where it names none).
fn area_count(resolved: &str) -> Option<usize> {
    let doc: toml_edit::ImDocument<&str> = toml_edit::ImDocument::parse(resolved).ok()?;
    if let Some(areas) = doc.get("system").and_then(|s| s.get("areas")) {
        return usize::try_from(areas.as_integer()?).ok();
    }
    let name = match doc.get("system").and_then(|s| s.get("preset")) {
        Some(p) => p.as_str()?.to_string(),
        None => SystemSection::default().preset,
    };
    Some(Preset::from_name(&name)?.system().model.area_count())
}

/// The names a field of an enum type accepts (`choices_are_accepted` checks them against the
/// types).
fn choices_of(field: &str) -> Option<&'static [&'static str]> {
    let last = field.rsplit('.').next()?;
    let section = field.split('.').next()?;
    Some(match (section, last) {
        ("controller", "kind") => &["gitsmc", "pi", "none"],
        ("runtime", "record") => &["auto", "all", "measurements", "blocks"],
        ("runtime", "cpu_affinity") => &["auto", "none", "areas"],
        ("runtime", "dispatch") => &["auto", "thread"],
        ("runtime", "scheduling") => &["inherit", "normal", "fifo"],
        ("runtime", "link") => &["auto", "tcp", "unix"],
        ("impairments", "jitter") => &["uniform", "normal"],
        ("impairments", "loss") => &["bernoulli", "gilbert-elliott"],
        ("resilience", "stale_policy") => &["hold", "extrapolate"],
        ("disturbances", "kind") => &["load", "pv", "wind"],
        ("disturbances", "interpolation") => &["linear", "hold"],
        _ => return None,
    })
}

/// Things that are allowed but probably not meant: events that start after the run's end and
/// impairment delays longer than the whole run (both happen when `--set` shortens a run).
/// `load` logs each as a warning.
pub fn warnings(f: &ScenarioFile) -> Vec<String> {
    let mut out = Vec::new();
    let d = f.time.duration_s;
    for (kind, events) in [
        ("load", &f.disturbances.load),
        ("pv", &f.disturbances.pv),
        ("wind", &f.disturbances.wind),
    ] {
        for (k, ev) in events.iter().enumerate() {
            if ev.from_s >= d {
                let when = if ev.from_s == d { "at" } else { "after" };
                out.push(format!(
                    "disturbances.{kind}.{k} starts at {} s, {when} the run's end ({d} s): it has no effect",
                    ev.from_s
                ));
            }
        }
    }
    // The stability verdict (`indices::is_stable`) compares the last two windows of
    // min(20 s, T/4): a disturbance that changes inside them is judged as the controller's.
    let window_s = (20.0f64).min(d / 4.0);
    let judged_from = d - 2.0 * window_s;
    let latest_edge = [
        ("load", &f.disturbances.load),
        ("pv", &f.disturbances.pv),
        ("wind", &f.disturbances.wind),
    ]
    .into_iter()
    .flat_map(|(kind, events)| {
        events.iter().enumerate().flat_map(move |(k, ev)| {
            [
                (ev.from_s, "starts"),
                (ev.until_s.unwrap_or(f64::NAN), "ends"),
            ]
            .into_iter()
            .map(move |(at, what)| (at, kind, k, what))
        })
    })
    .filter(|(at, ..)| *at > judged_from && *at < d)
    .max_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((at, kind, k, what)) = latest_edge {
        out.push(format!(
            "disturbances.{kind}.{k} {what} at {at} s, within the last {} s of the run ({d} s) \
             that the stability verdict compares (two windows of {window_s} s): `stable` and the \
             settling time then judge the disturbance, not the controller (lengthen \
             time.duration_s to at least {} s)",
            2.0 * window_s,
            at + 40.0
        ));
    }
    for (k, p) in f.disturbances.profile.iter().enumerate() {
        let times: Vec<f64> = p
            .samples
            .iter()
            .filter_map(|s| s.first().copied())
            .collect();
        let (Some(&first), Some(&last)) = (times.first(), times.last()) else {
            continue;
        };
        if first >= d {
            out.push(format!(
                "disturbances.profile.{k} starts at {first} s, at or after the run's end ({d} s): it has no effect"
            ));
            continue;
        }
        // A linear profile changes all along; a held one at its samples; both at their end.
        let changes_late = match p.interpolation {
            Interpolation::Linear => last > judged_from,
            Interpolation::Hold => {
                times.iter().any(|t| *t > judged_from && *t < d) || last > judged_from && last < d
            }
        };
        if changes_late {
            out.push(format!(
                "disturbances.profile.{k} changes within the last {} s of the run ({d} s) that the \
                 stability verdict compares (two windows of {window_s} s): `stable` and the \
                 settling time then judge the profile, not the controller (end it, or lengthen \
                 time.duration_s, at least 40 s before the run's end)",
                2.0 * window_s
            ));
        }
    }
    for (prefix, spec) in channel_specs(&f.impairments) {
        if spec.delay_s > d {
            out.push(format!(
                "{prefix}.delay_s is {} s, longer than the whole run ({d} s): nothing sent on it arrives",
                spec.delay_s
            ));
        }
    }
    out
}

/// Every channel spec of `[impairments]` with its dotted prefix: the three defaults, then each
/// area's overrides that are set.
fn channel_specs(
    imp: &transport::channel::Impairments,
) -> Vec<(String, &transport::channel::ChannelSpec)> {
    let mut specs: Vec<(String, &transport::channel::ChannelSpec)> = vec![
        ("impairments.measurement".into(), &imp.measurement),
        ("impairments.command".into(), &imp.command),
        ("impairments.frequency".into(), &imp.frequency),
    ];
    for (key, a) in &imp.area {
        for (name, spec) in [
            ("measurement", &a.measurement),
            ("command", &a.command),
            ("frequency", &a.frequency),
        ] {
            if let Some(spec) = spec {
                specs.push((format!("impairments.area.{key}.{name}"), spec));
            }
        }
    }
    specs
}

fn resolve_system(section: &SystemSection) -> Result<PlantSystem, (String, String)> {
    let preset = Preset::from_name(&section.preset).ok_or_else(|| {
        (
            "system.preset".to_string(),
            format!("unknown preset; allowed: {}", PRESET_NAMES.join(", ")),
        )
    })?;
    let custom_grid = section.areas.is_some() || section.tie_line.is_some();
    if section.area.is_empty() && !custom_grid {
        return Ok(preset.system());
    }
    let Some(preset_params) = preset.params() else {
        let field = if !section.area.is_empty() {
            "system.area"
        } else if section.areas.is_some() {
            "system.areas"
        } else {
            "system.tie_line"
        };
        return Err((
            field.into(),
            format!(
                "preset {} is given as printed matrices and has no physical parameters to override",
                preset.name()
            ),
        ));
    };
    let preset_areas = preset_params.len();
    let n = match section.areas {
        None => preset_areas,
        Some(a) if (1..=MAX_AREAS).contains(&a) => a as usize,
        Some(a) => {
            return Err((
                "system.areas".into(),
                format!("{a} is outside the allowed range [1, {MAX_AREAS}]"),
            ))
        }
    };
    let tie_lines = match &section.tie_line {
        Some(specs) => tie_lines_of(specs, n)?,
        None if n == preset_areas => preset.tie_lines(),
        // Named by the count, which is what made the preset's lines wrong.
        None => {
            return Err((
                "system.areas".into(),
                format!(
                    "{n} areas need their tie lines in [[system.tie_line]]: the preset {}'s \
                     connect its own {preset_areas} areas",
                    preset.name()
                ),
            ))
        }
    };
    let mut params: Vec<AreaParams> = (0..n)
        .map(|i| preset_params[i % preset_areas].clone())
        .collect();
    let mut keys: Vec<&String> = section.area.keys().collect();
    // "all" first, then numbered areas, so a specific override wins.
    keys.sort_by_key(|k| (k.as_str() != "all", k.parse::<usize>().unwrap_or(0)));
    for key in keys {
        let ov = &section.area[key];
        let targets: Vec<usize> = if key == "all" {
            (0..n).collect()
        } else {
            match key.parse::<usize>() {
                Ok(i) if i >= 1 && i <= n => vec![i - 1],
                _ => {
                    return Err((
                        format!("system.area.{key}"),
                        format!("must be an area number in 1..={n} or \"all\""),
                    ))
                }
            }
        };
        for i in targets {
            apply_area_override(&mut params[i], ov);
        }
    }
    for (i, p) in params.iter().enumerate() {
        for (name, value, lo, hi) in area_param_ranges(p) {
            if !(value.is_finite() && value >= lo && value <= hi) {
                return Err((
                    format!("system.area.{}.{name}", i + 1),
                    format!("{value} is outside the allowed range [{lo}, {hi}]"),
                ));
            }
        }
    }
    Ok(PlantSystem::from_params(preset.name(), params, tie_lines))
}

/// `[[system.tie_line]]` as the model's 0-based lines, each checked against `areas`.
fn tie_lines_of(specs: &[TieLineSpec], areas: usize) -> Result<Vec<TieLine>, (String, String)> {
    let mut lines = Vec::with_capacity(specs.len());
    for (k, spec) in specs.iter().enumerate() {
        let field = |name: &str| format!("system.tie_line.{k}.{name}");
        let ends: Vec<String> = spec.between.iter().map(|a| a.to_string()).collect();
        let [a, b] = spec.between[..] else {
            return Err((
                field("between"),
                format!(
                    "[{}] must be two area numbers in 1..={areas}",
                    ends.join(", ")
                ),
            ));
        };
        for end in [a, b] {
            if !(1..=areas as i64).contains(&end) {
                return Err((
                    field("between"),
                    format!("area {end} is outside the allowed range [1, {areas}]"),
                ));
            }
        }
        if a == b {
            return Err((
                field("between"),
                format!("[{a}, {b}] connects area {a} to itself: a tie line joins two areas"),
            ));
        }
        let t = spec.sync_coefficient_pu_per_rad;
        if !(t.is_finite() && t > 0.0 && t <= MAX_SYNC_COEFFICIENT_PU_PER_RAD) {
            return Err((
                field("sync_coefficient_pu_per_rad"),
                format!(
                    "{} is outside the allowed range (0, {MAX_SYNC_COEFFICIENT_PU_PER_RAD}]",
                    number(t)
                ),
            ));
        }
        lines.push(TieLine {
            area_a: a as usize - 1,
            area_b: b as usize - 1,
            sync_coefficient_pu: t,
        });
    }
    Ok(lines)
}

/// The model's tie lines as `[[system.tie_line]]` entries (1-based areas).
pub fn tie_line_specs_of(lines: &[TieLine]) -> Vec<TieLineSpec> {
    lines
        .iter()
        .map(|t| TieLineSpec {
            between: vec![t.area_a as i64 + 1, t.area_b as i64 + 1],
            sync_coefficient_pu_per_rad: t.sync_coefficient_pu,
        })
        .collect()
}

/// Every parameter of an area, as an override that sets them all.
fn area_override_of(p: &AreaParams) -> AreaOverride {
    AreaOverride {
        inertia_h_s: Some(p.inertia_h_s),
        damping_d_pu: Some(p.damping_d_pu),
        droop_r_pu: Some(p.droop_r_pu),
        bias_beta_pu: Some(p.bias_beta_pu),
        turbine_time_s: Some(p.turbine_time_s),
        turbine_gain: Some(p.turbine_gain),
        governor_time_s: Some(p.governor_time_s),
        governor_gain: Some(p.governor_gain),
        ace_integral_gain: Some(p.ace_integral_gain),
        pv_time_s: Some(p.pv_time_s),
        pv_gain: Some(p.pv_gain),
        wind_time_s: Some(p.wind_time_s),
        wind_gain: Some(p.wind_gain),
    }
}

fn apply_area_override(p: &mut AreaParams, ov: &AreaOverride) {
    macro_rules! set {
        ($($f:ident),*) => { $( if let Some(v) = ov.$f { p.$f = v; } )* };
    }
    set!(
        inertia_h_s,
        damping_d_pu,
        droop_r_pu,
        bias_beta_pu,
        turbine_time_s,
        turbine_gain,
        governor_time_s,
        governor_gain,
        ace_integral_gain,
        pv_time_s,
        pv_gain,
        wind_time_s,
        wind_gain
    );
}

fn area_param_ranges(p: &AreaParams) -> Vec<(&'static str, f64, f64, f64)> {
    vec![
        ("inertia_h_s", p.inertia_h_s, 0.01, 100.0),
        ("damping_d_pu", p.damping_d_pu, 0.0, 100.0),
        ("droop_r_pu", p.droop_r_pu, 1e-4, 10.0),
        ("bias_beta_pu", p.bias_beta_pu, 0.0, 1e4),
        ("turbine_time_s", p.turbine_time_s, 1e-3, 100.0),
        ("turbine_gain", p.turbine_gain, 0.0, 100.0),
        ("governor_time_s", p.governor_time_s, 1e-3, 100.0),
        ("governor_gain", p.governor_gain, 0.0, 100.0),
        ("ace_integral_gain", p.ace_integral_gain, 0.0, 100.0),
        ("pv_time_s", p.pv_time_s, 1e-3, 100.0),
        ("pv_gain", p.pv_gain, 0.0, 100.0),
        ("wind_time_s", p.wind_time_s, 1e-3, 100.0),
        ("wind_gain", p.wind_gain, 0.0, 100.0),
    ]
}

/// Pushes a problem onto `out` unless `v` is finite and in the range (`lo_open`: `lo` itself
/// is outside).
fn check_range(
    out: &mut Vec<(String, String)>,
    field: &str,
    v: f64,
    lo: f64,
    hi: f64,
    lo_open: bool,
) {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if !ok {
        let open = if lo_open { "(" } else { "[" };
        out.push((
            field.to_string(),
            format!(
                "{} is outside the allowed range {open}{lo}, {hi}]",
                number(v)
            ),
        ));
    }
}

/// The range checks of one controller configuration whose fields are under `prefix`
/// (`controller`, or `controller.area.<i>` for an area's resolved configuration).
fn controller_problems(prefix: &str, c: &ControllerConfig, step_s: f64) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut range = |field: &str, v: f64, lo: f64, hi: f64, lo_open: bool| {
        check_range(&mut out, field, v, lo, hi, lo_open)
    };
    let g = &c.gitsmc;
    range(
        &format!("{prefix}.gitsmc.lambda1"),
        g.lambda1,
        0.0,
        1e4,
        false,
    );
    range(
        &format!("{prefix}.gitsmc.lambda2"),
        g.lambda2,
        0.0,
        1e4,
        false,
    );
    range(&format!("{prefix}.gitsmc.alpha"), g.alpha, 0.0, 2.0, true);
    range(&format!("{prefix}.gitsmc.eta1"), g.eta1, 0.0, 1e4, false);
    range(&format!("{prefix}.gitsmc.eta2"), g.eta2, 0.0, 1e4, false);
    range(
        &format!("{prefix}.gitsmc.boundary_layer"),
        g.boundary_layer,
        0.0,
        1e3,
        false,
    );
    let d = &g.design;
    range(
        &format!("{prefix}.gitsmc.design.q_tie_line"),
        d.q_tie_line,
        0.0,
        1e12,
        false,
    );
    range(
        &format!("{prefix}.gitsmc.design.q_frequency"),
        d.q_frequency,
        0.0,
        1e12,
        false,
    );
    range(
        &format!("{prefix}.gitsmc.design.q_mechanical"),
        d.q_mechanical,
        0.0,
        1e12,
        false,
    );
    range(
        &format!("{prefix}.gitsmc.design.q_ace_integral"),
        d.q_ace_integral,
        0.0,
        1e12,
        false,
    );
    range(
        &format!("{prefix}.gitsmc.design.r_governor"),
        d.r_governor,
        0.0,
        1e12,
        true,
    );
    range(&format!("{prefix}.pi.kp"), c.pi.kp, -1e4, 1e4, false);
    range(&format!("{prefix}.pi.ki"), c.pi.ki, -1e4, 1e4, false);
    if let Some(p) = c.sample_period_s {
        range(
            &format!("{prefix}.sample_period_s"),
            p,
            step_s * 0.999,
            3600.0,
            false,
        );
    }
    if let Some(l) = c.command_limit_pu {
        range(&format!("{prefix}.command_limit_pu"), l, 0.0, 1e3, true);
    }
    out
}

/// Every `[controller.area.<i>]` table against [`ControllerConfig`] itself, from the resolved
/// text so that an error keeps its position (and so its line and field). `ScenarioFile` holds
/// the tables untyped because each is partial (its missing fields are inherited, not defaulted).
fn check_area_controller_types(resolved: &str) -> Result<(), toml::de::Error> {
    #[derive(Deserialize)]
    struct File {
        #[serde(default)]
        #[allow(dead_code)]
        controller: Section,
    }
    #[derive(Deserialize, Default)]
    struct Section {
        #[serde(default)]
        #[allow(dead_code)]
        area: BTreeMap<String, ControllerConfig>,
    }
    toml::from_str::<File>(resolved).map(|_| ())
}

/// Every range check, as (dotted field, message). Empty when the file is valid.
fn validate(f: &ScenarioFile) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let t = &f.time;
    // A run shorter than one step would run no step at all (or one step rounded up).
    if t.step_s > 0.0
        && t.step_s <= 1.0
        && t.duration_s > 0.0
        && t.duration_s <= 1e6
        && t.duration_s < t.step_s
    {
        out.push((
            "time.duration_s".to_string(),
            format!(
                "{} is outside the allowed range [step_s, 1000000] = [{}, 1000000]: the run must be at least one step of time.step_s",
                number(t.duration_s),
                number(t.step_s)
            ),
        ));
    }
    let mut range = |field: &str, v: f64, lo: f64, hi: f64, lo_open: bool| {
        check_range(&mut out, field, v, lo, hi, lo_open)
    };
    range("time.duration_s", f.time.duration_s, 0.0, 1e6, true);
    range("time.step_s", f.time.step_s, 0.0, 1.0, true);
    if f.time.step_s > 0.0 && f.time.duration_s / f.time.step_s > 1e8 {
        range(
            "time.duration_s",
            f.time.duration_s,
            0.0,
            f.time.step_s * 1e8,
            true,
        );
    }
    range(
        "runtime.speed_factor",
        f.runtime.speed_factor,
        *SPEED_FACTOR_RANGE.start(),
        *SPEED_FACTOR_RANGE.end(),
        false,
    );
    let (lo, hi) = FIFO_PRIORITY_RANGE.into_inner();
    range(
        "runtime.fifo_priority",
        f.runtime.fifo_priority as f64,
        lo as f64,
        hi as f64,
        false,
    );
    out.extend(controller_problems(
        "controller",
        &f.controller,
        f.time.step_s,
    ));
    let mut range = |field: &str, v: f64, lo: f64, hi: f64, lo_open: bool| {
        check_range(&mut out, field, v, lo, hi, lo_open)
    };
    let nl = &f.nonlinear;
    if let Some(v) = nl.governor_rate_limit_pu_per_s {
        range("nonlinear.governor_rate_limit_pu_per_s", v, 0.0, 1e3, true);
    }
    if let Some(v) = nl.governor_deadband_pu {
        range("nonlinear.governor_deadband_pu", v, 0.0, 1.0, false);
    }
    if let Some(v) = nl.command_limit_pu {
        range("nonlinear.command_limit_pu", v, 0.0, 1e3, true);
    }
    if let Some(v) = nl.rk4_substeps {
        range("nonlinear.rk4_substeps", v as f64, 1.0, 10000.0, false);
    }
    let n = &f.disturbances.noise;
    range(
        "disturbances.noise.load_std_pu",
        n.load_std_pu,
        0.0,
        10.0,
        false,
    );
    range(
        "disturbances.noise.pv_std_pu",
        n.pv_std_pu,
        0.0,
        10.0,
        false,
    );
    range(
        "disturbances.noise.wind_std_pu",
        n.wind_std_pu,
        0.0,
        10.0,
        false,
    );
    range(
        "disturbances.noise.sample_period_s",
        n.sample_period_s,
        0.0,
        3600.0,
        true,
    );
    for (kind, events) in [
        ("load", &f.disturbances.load),
        ("pv", &f.disturbances.pv),
        ("wind", &f.disturbances.wind),
    ] {
        for (k, ev) in events.iter().enumerate() {
            range(
                &format!("disturbances.{kind}.{k}.from_s"),
                ev.from_s,
                0.0,
                1e6,
                false,
            );
            range(
                &format!("disturbances.{kind}.{k}.value_pu"),
                ev.value_pu,
                -100.0,
                100.0,
                false,
            );
            if let Some(u) = ev.until_s {
                range(
                    &format!("disturbances.{kind}.{k}.until_s"),
                    u,
                    ev.from_s,
                    1e6,
                    true,
                );
            }
        }
    }
    range(
        "report.settling_band_fraction",
        f.report.settling_band_fraction,
        0.0,
        1.0,
        true,
    );
    range(
        "report.settling_floor_pu",
        f.report.settling_floor_pu,
        0.0,
        1.0,
        false,
    );
    let mut channel_problems: Vec<(String, String)> = Vec::new();
    for key in f.impairments.area.keys() {
        if !key.parse::<usize>().is_ok_and(|n| n >= 1) {
            channel_problems.push((
                format!("impairments.area.{key}"),
                format!("`{key}` is not an area: use a 1-based area number"),
            ));
        }
    }
    for (prefix, spec) in channel_specs(&f.impairments) {
        if let Err(e) = spec.validate() {
            channel_problems.push((format!("{prefix}.{}", e.field), e.message));
        }
    }
    if let Err(e) = f.resilience.validate() {
        channel_problems.push((format!("resilience.{}", e.field), e.message));
    }
    out.extend(channel_problems);
    out
}

/// `v` as written in a message: in exponent form where the plain one would be very long.
fn number(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-6..1e15).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Applies `a.b.c=value`; numeric segments index arrays (0-based). The value is parsed as a TOML
/// value, and taken as a string when it does not parse.
fn apply_override(doc: &mut toml_edit::DocumentMut, spec: &str) -> Result<(), String> {
    let (path, raw) = spec
        .split_once('=')
        .ok_or_else(|| format!("override `{spec}` must be key=value"))?;
    let path: Vec<&str> = path.trim().split('.').collect();
    if path.iter().any(|s| s.is_empty()) {
        return Err(format!("override `{spec}` has an empty path segment"));
    }
    let raw = raw.trim();
    let value: toml_edit::Value = raw
        .parse()
        .unwrap_or_else(|_| toml_edit::Value::from(raw.to_string()));
    set_in(doc.as_table_mut(), &path, value)
}

fn set_in(
    table: &mut dyn toml_edit::TableLike,
    path: &[&str],
    value: toml_edit::Value,
) -> Result<(), String> {
    let seg = path[0];
    if path.len() == 1 {
        table.insert(seg, toml_edit::Item::Value(value));
        return Ok(());
    }
    if table.get(seg).is_none() {
        table.insert(seg, toml_edit::Item::Table(toml_edit::Table::new()));
    }
    let item = table.get_mut(seg).expect("inserted above");
    if let Some(arr) = item.as_array_of_tables_mut() {
        let idx: usize = path[1]
            .parse()
            .map_err(|_| format!("`{seg}` is an array: the next segment must be an index"))?;
        let len = arr.len();
        let t = arr
            .get_mut(idx)
            .ok_or_else(|| format!("index {idx} of `{seg}` out of range (array has {len})"))?;
        if path.len() < 3 {
            return Err(format!("`{seg}.{idx}` is a table: name one of its fields"));
        }
        return set_in(t, &path[2..], value);
    }
    if let Some(arr) = item.as_array_mut() {
        let idx: usize = path[1]
            .parse()
            .map_err(|_| format!("`{seg}` is an array: the next segment must be an index"))?;
        let len = arr.len();
        let element = arr
            .get_mut(idx)
            .ok_or_else(|| format!("index {idx} of `{seg}` out of range (array has {len})"))?;
        if path.len() == 2 {
            *element = value;
            return Ok(());
        }
        let inner = element
            .as_inline_table_mut()
            .ok_or_else(|| format!("`{seg}.{idx}` is a value, not a table"))?;
        return set_in(inner, &path[2..], value);
    }
    let inner = item
        .as_table_like_mut()
        .ok_or_else(|| format!("`{seg}` is a value, not a table"))?;
    set_in(inner, &path[1..], value)
}

/// For errors without a span ("unknown field `x`"): the first line that assigns the named key.
fn line_of_named_key(text: &str, message: &str) -> Option<usize> {
    let key = message.split('`').nth(1)?;
    text.lines()
        .position(|l| {
            let l = l.trim_start();
            l.strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        })
        .map(|i| i + 1)
}

/// The dotted field of the bad token at `span` of a file the TOML parser rejects (a number too
/// large for its type, a malformed value): the token is replaced by `0` (the offsets kept) and
/// the field found at that offset in the document that then parses. None where the file is
/// broken beyond one value.
fn field_at_bad_token(text: &str, span: std::ops::Range<usize>) -> Option<String> {
    let start = span.start.min(text.len());
    // The parser may point at the token's first character only: take the whole bare token.
    let token = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '+' | '-' | ':');
    let end = text[start..]
        .find(|c: char| !token(c))
        .map_or(text.len(), |i| start + i)
        .max(span.end.min(text.len()));
    if start < end && text.is_char_boundary(start) && text.is_char_boundary(end) {
        let patched = format!(
            "{}0{}{}",
            &text[..start],
            " ".repeat(end - start - 1),
            &text[end..]
        );
        if let Some(field) = field_at_offset(&patched, start) {
            return Some(field);
        }
    }
    field_at_line(text, start)
}

/// The dotted field assigned on the line of `byte` (`table.key` from the nearest table header
/// above and a bare key before the `=`), where the document does not parse.
fn field_at_line(text: &str, byte: usize) -> Option<String> {
    let byte = byte.min(text.len());
    let start = text[..byte].rfind('\n').map_or(0, |i| i + 1);
    let (key, _) = text[start..byte].split_once('=')?;
    let key = key.trim();
    let bare = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if key.is_empty() || !key.chars().all(bare) {
        return None;
    }
    let table = text[..start].lines().rev().find_map(|l| {
        let l = l.trim();
        l.starts_with('[')
            .then(|| l.trim_matches(|c| c == '[' || c == ']').trim().to_string())
    });
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    })
}

/// The dotted field (array elements by 0-based index) of the innermost key or value of the
/// document `text` whose span holds `byte`: the inverse of [`line_of_field`].
fn field_at_offset(text: &str, byte: usize) -> Option<String> {
    use toml_edit::{Item, Value};
    type Span = Option<std::ops::Range<usize>>;
    struct Walk {
        byte: usize,
        path: Vec<String>,
        best: Option<Vec<String>>,
    }
    impl Walk {
        fn holds(&self, span: &Span) -> bool {
            span.as_ref()
                .is_some_and(|s| s.start <= self.byte && self.byte < s.end.max(s.start + 1))
        }
        fn mark(&mut self) {
            if self.best.as_ref().is_none_or(|b| b.len() < self.path.len()) {
                self.best = Some(self.path.clone());
            }
        }
        fn entry(&mut self, seg: &str, key_span: Span, item: &Item) {
            self.path.push(seg.to_string());
            if self.holds(&key_span) || self.holds(&item.span()) {
                self.mark();
            }
            self.item(item);
            self.path.pop();
        }
        fn table(&mut self, t: &toml_edit::Table) {
            for (k, _) in t.iter() {
                if let Some((key, item)) = t.get_key_value(k) {
                    self.entry(k, key.span(), item);
                }
            }
        }
        fn item(&mut self, item: &Item) {
            match item {
                Item::Table(t) => self.table(t),
                Item::ArrayOfTables(a) => {
                    for (i, t) in a.iter().enumerate() {
                        self.path.push(i.to_string());
                        if self.holds(&t.span()) {
                            self.mark();
                        }
                        self.table(t);
                        self.path.pop();
                    }
                }
                Item::Value(v) => self.value(v),
                Item::None => {}
            }
        }
        fn value(&mut self, v: &Value) {
            match v {
                Value::Array(a) => {
                    for (i, e) in a.iter().enumerate() {
                        self.path.push(i.to_string());
                        if self.holds(&e.span()) {
                            self.mark();
                        }
                        self.value(e);
                        self.path.pop();
                    }
                }
                Value::InlineTable(t) => {
                    for (k, _) in t.iter() {
                        if let Some((key, item)) = t.get_key_value(k) {
                            self.entry(k, key.span(), item);
                        }
                    }
                }
                _ => {}
            }
        }
    }
    let doc: toml_edit::ImDocument<&str> = toml_edit::ImDocument::parse(text).ok()?;
    let mut walk = Walk {
        byte,
        path: Vec::new(),
        best: None,
    };
    walk.table(doc.as_table());
    walk.best.map(|p| p.join("."))
}

fn line_at(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// The line on which a dotted field (numeric segments index arrays) is written, or the line of
/// its closest written parent.
fn line_of_field(text: &str, field: &str) -> Option<usize> {
    locate_field(text, field).map(|(line, _)| line)
}

/// [`line_of_field`], and whether the whole field is written (not only a parent).
fn locate_field(text: &str, field: &str) -> Option<(usize, bool)> {
    enum Node<'a> {
        Item(&'a toml_edit::Item),
        Table(&'a toml_edit::Table),
        Value(&'a toml_edit::Value),
    }
    let doc: toml_edit::ImDocument<&str> = toml_edit::ImDocument::parse(text).ok()?;
    let mut best: Option<std::ops::Range<usize>> = None;
    let mut cur = Node::Item(doc.as_item());
    let mut whole = true;
    for seg in field.split('.') {
        let index = seg.parse::<usize>().ok();
        let next = match (&cur, index) {
            (Node::Item(item), Some(i)) if item.is_array_of_tables() => {
                let t = item.as_array_of_tables()?.get(i);
                t.map(|t| (t.span(), Node::Table(t)))
            }
            (Node::Item(item), Some(i)) if item.is_array() => {
                let v = item.as_array()?.get(i);
                v.map(|v| (v.span(), Node::Value(v)))
            }
            (Node::Value(v), Some(i)) if v.is_array() => {
                let v = v.as_array()?.get(i);
                v.map(|v| (v.span(), Node::Value(v)))
            }
            (Node::Item(item), _) => item
                .as_table_like()
                .and_then(|t| t.get_key_value(seg))
                .map(|(k, v)| (k.span().or(v.span()), Node::Item(v))),
            (Node::Table(t), _) => t
                .get_key_value(seg)
                .map(|(k, v)| (k.span().or(v.span()), Node::Item(v))),
            (Node::Value(v), _) => v
                .as_inline_table()
                .and_then(|t| t.get_key_value(seg))
                .map(|(k, v)| (k.span().or(v.span()), Node::Item(v))),
        };
        match next {
            Some((span, node)) => {
                best = span.or(best);
                cur = node;
            }
            None => {
                whole = false;
                break;
            }
        }
    }
    best.map(|s| (line_at(text, s.start), whole))
}

#[cfg(test)]
mod cpu_affinity_tests {
    use super::CpuAffinity;

    #[test]
    fn auto_pins_lockstep_only_and_explicit_choices_stand() {
        assert_eq!(CpuAffinity::default(), CpuAffinity::Auto);
        assert_eq!(CpuAffinity::Auto.resolved(true), CpuAffinity::Areas);
        assert_eq!(CpuAffinity::Auto.resolved(false), CpuAffinity::None);
        for explicit in [CpuAffinity::Areas, CpuAffinity::None] {
            assert_eq!(explicit.resolved(true), explicit);
            assert_eq!(explicit.resolved(false), explicit);
        }
    }
}

#[cfg(test)]
mod error_tests {
    use super::*;

    fn paper() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/scenarios/paper.toml"
        ))
        .unwrap()
    }

    fn err(text: &str, set: &[&str]) -> ScenarioError {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        Scenario::from_str(text, "p.toml", &set).unwrap_err()
    }

    /// The 1-based line of `text` on which `needle` starts.
    fn line_of(text: &str, needle: &str) -> usize {
        text[..text.find(needle).unwrap()].matches('\n').count() + 1
    }

    #[test]
    fn errors_in_overridden_values_name_the_override_not_a_line() {
        let text = paper();
        let e = err(&text, &["controller.pi.kp=abc"]);
        assert_eq!((e.line, e.field.as_str()), (None, "controller.pi.kp"));
        assert_eq!(e.set.as_deref(), Some("controller.pi.kp=abc"));
        assert_eq!(
            e.to_string(),
            "p.toml: --set controller.pi.kp=abc: field `controller.pi.kp`: \
             invalid type: string \"abc\", expected f64"
        );
        // An unknown key: the real field, never `-`.
        let e = err(&text, &["nonexistent.field=1"]);
        assert_eq!((e.line, e.field.as_str()), (None, "nonexistent"));
        assert_eq!(e.set.as_deref(), Some("nonexistent.field=1"));
        let e = err(&text, &["time.step_s=0.01", "time.bogus.deeper=1"]);
        assert_eq!((e.line, e.field.as_str()), (None, "time.bogus"));
        assert_eq!(e.set.as_deref(), Some("time.bogus.deeper=1"));
        // Range errors, and an override that replaces the parent of the failing field.
        let e = err(&text, &["controller.gitsmc.alpha=3"]);
        assert_eq!(
            (e.line, e.set.as_deref()),
            (None, Some("controller.gitsmc.alpha=3"))
        );
        let e = err(
            &text,
            &["disturbances.load=[{area=7, from_s=1.0, value_pu=0.1}]"],
        );
        assert_eq!(e.field, "disturbances.load.0.area");
        assert_eq!((e.line, e.set.is_some()), (None, true));
        // The override that set the value last.
        let e = err(
            &text,
            &["runtime.speed_factor=1e9", "runtime.speed_factor=2e9"],
        );
        assert_eq!(e.set.as_deref(), Some("runtime.speed_factor=2e9"));
        // Overrides that cannot be applied.
        let e = err(&text, &["disturbances.load.9.area=1"]);
        assert_eq!(e.set.as_deref(), Some("disturbances.load.9.area=1"));
        assert!(e.to_string().starts_with("p.toml: --set "), "{e}");
    }

    #[test]
    fn errors_in_untouched_fields_keep_the_file_line_under_overrides() {
        // The overrides change the line count before [disturbances.noise] in `resolved`.
        let set = ["disturbances.load=[]", "controller.command_limit_pu=1"];
        for (bad, field) in [
            ("load_std_pu = -1", "disturbances.noise.load_std_pu"),
            ("seed = \"x\"", "disturbances.noise.seed"),
        ] {
            let text = paper().replace("enabled = false", &format!("enabled = false\n{bad}"));
            let line = line_of(&text, bad);
            let mut doc: toml_edit::DocumentMut = text.parse().unwrap();
            for o in set {
                apply_override(&mut doc, o).unwrap();
            }
            assert_ne!(
                line_of(&doc.to_string(), bad),
                line,
                "the overrides move it"
            );
            let e = err(&text, &set);
            assert_eq!(e.field, field, "{e}");
            assert_eq!((e.line, e.set.as_deref()), (Some(line), None), "{e}");
        }
    }

    #[test]
    fn errors_inside_inline_tables_name_the_dotted_field() {
        let text = paper();
        let area = text.replacen("area = 1,", "area = 1.5,", 1);
        let e = err(&area, &[]);
        assert_eq!(e.field, "disturbances.load.0.area");
        assert_eq!(e.line, Some(line_of(&text, "{ area = 1,")));
        assert!(
            e.message.contains("an area number in 1..=4 or \"all\""),
            "{e}"
        );
        let big = text.replacen("value_pu = 1.0 }", "value_pu = \"big\" }", 2);
        let e = err(&big, &[]);
        assert_eq!(e.field, "disturbances.load.1.value_pu", "{e}");
        assert_eq!(e.line, Some(line_of(&text, "{ area = 2,")));
        let unknown = text.replacen("area = 3,", "area = 3, bogus = 1,", 1);
        let e = err(&unknown, &[]);
        assert_eq!(e.field, "disturbances.load.2.bogus", "{e}");
        assert_eq!(e.line, Some(line_of(&text, "{ area = 3,")));
        // The same through overrides.
        for (set, field) in [
            ("disturbances.load.0.area=1.5", "disturbances.load.0.area"),
            (
                "disturbances.pv.0.value_pu=\"big\"",
                "disturbances.pv.0.value_pu",
            ),
            ("disturbances.wind.1.bogus=1", "disturbances.wind.1.bogus"),
        ] {
            let e = err(&text, &[set]);
            assert_eq!(
                (e.field.as_str(), e.set.as_deref()),
                (field, Some(set)),
                "{e}"
            );
        }
        let e = err(&text, &["disturbances.load.0.area=1.5"]);
        assert!(e.message.contains("1..=4 or \"all\""), "{e}");
        // The preset's area count.
        let e = err(
            &text,
            &[
                "system.preset=two-area-textbook",
                "disturbances.load=[{area=1.5, from_s=1.0, value_pu=0.1}]",
            ],
        );
        assert!(e.message.contains("1..=2 or \"all\""), "{e}");
    }

    #[test]
    fn wrong_types_of_choice_fields_list_the_allowed_values() {
        let e = err(&paper(), &["controller.kind=1"]);
        assert_eq!(e.field, "controller.kind");
        assert!(
            e.message.contains("allowed: \"gitsmc\", \"pi\", \"none\""),
            "{e}"
        );
        let e = err(&paper(), &["impairments.command.loss=[1]"]);
        assert!(e.message.contains("\"gilbert-elliott\""), "{e}");
    }

    #[test]
    fn listed_choices_are_the_ones_the_types_accept() {
        use serde::de::value::{Error, StrDeserializer};
        fn accepts<T: serde::de::DeserializeOwned>(field: &str) {
            for name in choices_of(field).unwrap() {
                let r = T::deserialize(StrDeserializer::<Error>::new(name));
                assert!(r.is_ok(), "{field}: {name}");
            }
        }
        accepts::<controller_node::ControllerKind>("controller.kind");
        accepts::<RecordSelection>("runtime.record");
        accepts::<CpuAffinity>("runtime.cpu_affinity");
        accepts::<Dispatch>("runtime.dispatch");
        accepts::<SchedulingSetting>("runtime.scheduling");
        accepts::<LinkSetting>("runtime.link");
        accepts::<transport::channel::JitterKind>("impairments.area.1.command.jitter");
        accepts::<transport::channel::LossKind>("impairments.command.loss");
        accepts::<transport::channel::StalePolicy>("resilience.stale_policy");
        accepts::<DisturbanceKind>("disturbances.profile.0.kind");
        accepts::<Interpolation>("disturbances.profile.0.interpolation");
    }

    #[test]
    fn invalid_toml_names_the_field_where_the_position_allows() {
        let text = paper();
        let bad = text.replacen("area = 1,", "area = 99999999999999999999,", 1);
        let e = err(&bad, &[]);
        assert_eq!(e.field, "disturbances.load.0.area", "{e}");
        assert_eq!(e.line, Some(line_of(&text, "{ area = 1,")));
        assert!(e.message.contains("number too large"), "{e}");
        let bad = text.replace("step_s = 0.01", "step_s = 1e999999999999999999999");
        assert_eq!(err(&bad, &[]).field, "time.step_s");
        // Broken beyond one value: no field is made up.
        let bad = text.replace("[time]", "[time");
        assert_eq!(err(&bad, &[]).field, "-");
    }

    #[test]
    fn a_bad_area_controller_table_names_its_line_field_and_range() {
        let with = |table: &str| format!("{}\n{table}", paper());
        // No such area (of 4), and a key that is not the area's number as written.
        for key in ["5", "0", "02", "two"] {
            let text = with(&format!("[controller.area.{key}]\nkind = \"pi\"\n"));
            let e = err(&text, &[]);
            assert_eq!(e.field, format!("controller.area.{key}"));
            assert_eq!(e.line, Some(line_of(&text, "[controller.area")), "{e}");
            assert!(e.message.contains("use an area number in 1..=4"), "{e}");
        }
        let text = with("[controller.area.2.pi]\nkp = 0.2\nkpp = 1\n");
        let e = err(&text, &[]);
        assert_eq!(
            (e.line, e.field.as_str()),
            (Some(line_of(&text, "kpp")), "controller.area.2.pi.kpp")
        );
        assert!(e.message.contains("unknown field `kpp`"), "{e}");
        let text = with("[controller.area.3]\nkind = \"lqr\"\n");
        let e = err(&text, &[]);
        assert_eq!(
            (e.line, e.field.as_str()),
            (
                Some(line_of(&text, "kind = \"lqr")),
                "controller.area.3.kind"
            )
        );
        assert!(e.message.contains("`gitsmc`, `pi`, `none`"), "{e}");
        // A range error in an area's own value names the area's field and its line.
        let text = with("[controller.area.4.gitsmc]\nalpha = 2.5\n");
        let e = err(&text, &[]);
        assert_eq!(
            (e.line, e.field.as_str()),
            (
                Some(line_of(&text, "alpha = 2.5")),
                "controller.area.4.gitsmc.alpha"
            )
        );
        assert!(
            e.message.contains("outside the allowed range (0, 2]"),
            "{e}"
        );
        let text = with("[controller.area.1]\nsample_period_s = 0.001\n");
        assert_eq!(err(&text, &[]).field, "controller.area.1.sample_period_s");
        // From the command line: the override, not a line.
        let e = err(&paper(), &["controller.area.2.pi.ki=1e5"]);
        assert_eq!(
            (e.line, e.field.as_str()),
            (None, "controller.area.2.pi.ki")
        );
        assert_eq!(e.set.as_deref(), Some("controller.area.2.pi.ki=1e5"));
        let e = err(&paper(), &["controller.area.2.area.1.kind=\"pi\""]);
        assert!(e.message.contains("of its own"), "{e}");
        // A valid table loads, and an area's inherited fields stay the grid's.
        let text = with("[controller.area.2]\nkind = \"pi\"\n[controller.area.2.pi]\nkp = 0.4\n");
        let s = Scenario::from_str(&text, "p.toml", &["controller.pi.ki=0.07".into()]).unwrap();
        let two = s.file.controller.for_area(1).unwrap();
        assert_eq!((two.kind.name(), two.pi.kp, two.pi.ki), ("pi", 0.4, 0.07));
    }

    #[test]
    fn runs_shorter_than_one_step_are_rejected() {
        let text = paper();
        for set in [
            &["time.duration_s=0.001"][..],
            &["time.duration_s=0.5", "time.step_s=1.0"],
        ] {
            let e = err(&text, set);
            assert_eq!(e.field, "time.duration_s", "{e}");
            assert!(e.message.contains("[step_s, 1000000]"), "{e}");
        }
        let s = Scenario::from_str(&text, "p.toml", &["time.duration_s=0.01".into()]).unwrap();
        assert_eq!(s.steps, 1);
        // The upper bounds stay.
        assert!(err(&text, &["time.duration_s=2e6"])
            .message
            .contains("(0, 1000000]"));
    }

    #[test]
    fn speed_factor_is_bounded_by_its_exported_range() {
        let text = paper();
        let e = err(&text, &["runtime.speed_factor=1e-300"]);
        assert_eq!(e.field, "runtime.speed_factor");
        assert_eq!(
            e.message,
            "1e-300 is outside the allowed range [0.001, 10000]"
        );
        for ok in [*SPEED_FACTOR_RANGE.start(), *SPEED_FACTOR_RANGE.end()] {
            let set = format!("runtime.speed_factor={ok:e}");
            Scenario::from_str(&text, "p.toml", &[set]).unwrap();
        }
        assert!(err(&text, &["runtime.speed_factor=1e5"])
            .message
            .contains("10000]"));
    }

    #[test]
    fn warnings_name_late_events_and_delays_longer_than_the_run() {
        let text = paper();
        let load = |set: &[&str]| {
            let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            Scenario::from_str(&text, "p.toml", &set).unwrap()
        };
        assert_eq!(warnings(&load(&[]).file), Vec::<String>::new());
        let w = warnings(&load(&["time.duration_s=150"]).file);
        assert_eq!(
            w,
            [
                "disturbances.load.1 starts at 150 s, at the run's end (150 s): it has no effect",
                "disturbances.load.2 starts at 250 s, after the run's end (150 s): it has no effect",
                "disturbances.load.3 starts at 250 s, after the run's end (150 s): it has no effect",
            ]
        );
        // 60 s: the verdict compares 30..60 s, where the load step of 50 s falls.
        let w = warnings(&load(&["time.duration_s=60"]).file);
        let judged: Vec<&String> = w
            .iter()
            .filter(|w| w.contains("stability verdict"))
            .collect();
        assert_eq!(judged.len(), 1, "{w:?}");
        assert!(
            judged[0].contains(" at 50 s, within the last 30 s of the run (60 s)")
                && judged[0].contains("at least 90 s"),
            "{judged:?}"
        );
        let w = warnings(
            &load(&[
                "impairments.command.delay_s=500",
                "impairments.area.2.measurement.delay_s=401",
                "impairments.area.3.frequency.delay_s=399",
            ])
            .file,
        );
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].starts_with("impairments.command.delay_s is 500 s"),
            "{w:?}"
        );
        assert!(w[0].contains("(400 s)"), "{w:?}");
        assert!(
            w[1].starts_with("impairments.area.2.measurement.delay_s is 401 s"),
            "{w:?}"
        );
    }
}
