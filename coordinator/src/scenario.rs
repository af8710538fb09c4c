//! Scenario files (TOML): parsing, `--set key=value` overrides, validation with file, line,
//! field and allowed range, and resolution into the models and schedules a run needs.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use controller_node::ControllerConfig;
use plant_node::model::AreaParams;
use plant_node::presets::{PlantSystem, Preset, PRESET_NAMES};
use plant_node::Nonlinearities;
use serde::{Deserialize, Serialize};

use crate::disturbance::DisturbanceSchedule;

/// A scenario error that names the file, the line (where known), the field and what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    pub file: String,
    pub line: Option<usize>,
    pub field: String,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(
                f,
                "{}:{}: field `{}`: {}",
                self.file, line, self.field, self.message
            ),
            None => write!(f, "{}: field `{}`: {}", self.file, self.field, self.message),
        }
    }
}

impl std::error::Error for ScenarioError {}

/// A selector of areas in disturbance events: a 1-based area number or "all".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum AreaSelector {
    One(i64),
    Named(String),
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
    pub noise: NoiseSection,
}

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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SystemSection {
    pub preset: String,
    /// Per-area overrides keyed by 1-based area number or "all" (applied first).
    pub area: BTreeMap<String, AreaOverride>,
}

impl Default for SystemSection {
    fn default() -> Self {
        SystemSection {
            preset: "ieee39-4area".into(),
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
    /// The TOML text after overrides (recorded with every run so it explains itself).
    pub resolved_toml: String,
    pub source: String,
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

    /// Loads `path`, applies `overrides` (`dotted.path=value`), validates, resolves.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: file.clone(),
            line: None,
            field: "-".into(),
            message: format!("cannot read: {e}"),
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
                    field: "-".into(),
                    message: format!("not valid TOML: {}", e.message()),
                })?;
        for o in overrides {
            apply_override(&mut doc, o).map_err(|message| ScenarioError {
                file: file.into(),
                line: None,
                field: o.split('=').next().unwrap_or("").trim().to_string(),
                message,
            })?;
        }
        let resolved = doc.to_string();
        let parsed: ScenarioFile = toml::from_str(&resolved).map_err(|e| {
            let line = e
                .span()
                .map(|s| line_at(&resolved, s.start))
                .or_else(|| line_of_named_key(&resolved, e.message()));
            ScenarioError {
                file: file.into(),
                line,
                field: e
                    .span()
                    .and_then(|s| field_at(&resolved, s.start))
                    .unwrap_or_else(|| "-".into()),
                message: e.message().to_string(),
            }
        })?;
        let problems = validate(&parsed);
        if let Some((field, message)) = problems.into_iter().next() {
            return Err(ScenarioError {
                file: file.into(),
                line: line_of_field(&resolved, &field),
                field,
                message,
            });
        }
        let system = resolve_system(&parsed.system).map_err(|(field, message)| ScenarioError {
            file: file.into(),
            line: line_of_field(&resolved, &field),
            field,
            message,
        })?;
        let steps = (parsed.time.duration_s / parsed.time.step_s).round() as u64;
        let n = system.model.area_count();
        for (kind, events) in [
            ("load", &parsed.disturbances.load),
            ("pv", &parsed.disturbances.pv),
            ("wind", &parsed.disturbances.wind),
        ] {
            for (k, ev) in events.iter().enumerate() {
                let ok = match &ev.area {
                    AreaSelector::One(a) => *a >= 1 && *a <= n as i64,
                    AreaSelector::Named(s) => s == "all",
                };
                if !ok {
                    let field = format!("disturbances.{kind}.{k}.area");
                    return Err(ScenarioError {
                        file: file.into(),
                        line: line_of_field(&resolved, &field),
                        field,
                        message: format!("must be an area number in 1..={n} or \"all\""),
                    });
                }
            }
        }
        for key in parsed.impairments.area.keys() {
            if key.parse::<usize>().is_ok_and(|a| a > n) {
                let field = format!("impairments.area.{key}");
                return Err(ScenarioError {
                    file: file.into(),
                    line: line_of_field(&resolved, &field),
                    field,
                    message: format!("must be an area number in 1..={n}"),
                });
            }
        }
        let disturbances = DisturbanceSchedule::new(&parsed.disturbances, n, parsed.time.step_s);
        Ok(Scenario {
            file: parsed,
            resolved_toml: resolved,
            source: file.into(),
            system,
            steps,
            disturbances,
        })
    }
}

fn resolve_system(section: &SystemSection) -> Result<PlantSystem, (String, String)> {
    let preset = Preset::from_name(&section.preset).ok_or_else(|| {
        (
            "system.preset".to_string(),
            format!("unknown preset; allowed: {}", PRESET_NAMES.join(", ")),
        )
    })?;
    if section.area.is_empty() {
        return Ok(preset.system());
    }
    let Some(mut params) = preset.params() else {
        return Err((
            "system.area".into(),
            format!(
                "preset {} is given as printed matrices and has no physical parameters to override",
                preset.name()
            ),
        ));
    };
    let n = params.len();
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
    Ok(PlantSystem::from_params(
        preset.name(),
        params,
        preset.tie_lines(),
    ))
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

/// Every range check, as (dotted field, message). Empty when the file is valid.
fn validate(f: &ScenarioFile) -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut range = |field: &str, v: f64, lo: f64, hi: f64, lo_open: bool| {
        let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
        if !ok {
            let open = if lo_open { "(" } else { "[" };
            out.push((
                field.to_string(),
                format!("{v} is outside the allowed range {open}{lo}, {hi}]"),
            ));
        }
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
        0.0,
        1e4,
        true,
    );
    let (lo, hi) = FIFO_PRIORITY_RANGE.into_inner();
    range(
        "runtime.fifo_priority",
        f.runtime.fifo_priority as f64,
        lo as f64,
        hi as f64,
        false,
    );
    let g = &f.controller.gitsmc;
    range("controller.gitsmc.lambda1", g.lambda1, 0.0, 1e4, false);
    range("controller.gitsmc.lambda2", g.lambda2, 0.0, 1e4, false);
    range("controller.gitsmc.alpha", g.alpha, 0.0, 2.0, true);
    range("controller.gitsmc.eta1", g.eta1, 0.0, 1e4, false);
    range("controller.gitsmc.eta2", g.eta2, 0.0, 1e4, false);
    range(
        "controller.gitsmc.boundary_layer",
        g.boundary_layer,
        0.0,
        1e3,
        false,
    );
    let d = &g.design;
    range(
        "controller.gitsmc.design.q_tie_line",
        d.q_tie_line,
        0.0,
        1e12,
        false,
    );
    range(
        "controller.gitsmc.design.q_frequency",
        d.q_frequency,
        0.0,
        1e12,
        false,
    );
    range(
        "controller.gitsmc.design.q_mechanical",
        d.q_mechanical,
        0.0,
        1e12,
        false,
    );
    range(
        "controller.gitsmc.design.q_ace_integral",
        d.q_ace_integral,
        0.0,
        1e12,
        false,
    );
    range(
        "controller.gitsmc.design.r_governor",
        d.r_governor,
        0.0,
        1e12,
        true,
    );
    range("controller.pi.kp", f.controller.pi.kp, -1e4, 1e4, false);
    range("controller.pi.ki", f.controller.pi.ki, -1e4, 1e4, false);
    if let Some(p) = f.controller.sample_period_s {
        range(
            "controller.sample_period_s",
            p,
            f.time.step_s * 0.999,
            3600.0,
            false,
        );
    }
    if let Some(l) = f.controller.command_limit_pu {
        range("controller.command_limit_pu", l, 0.0, 1e3, true);
    }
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
    let imp = &f.impairments;
    let mut specs: Vec<(String, &transport::channel::ChannelSpec)> = vec![
        ("impairments.measurement".into(), &imp.measurement),
        ("impairments.command".into(), &imp.command),
        ("impairments.frequency".into(), &imp.frequency),
    ];
    for (key, a) in &imp.area {
        if !key.parse::<usize>().is_ok_and(|n| n >= 1) {
            channel_problems.push((
                format!("impairments.area.{key}"),
                format!("`{key}` is not an area: use a 1-based area number"),
            ));
        }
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
    for (prefix, spec) in specs {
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

/// The dotted field whose value starts at `byte` (`table.key` from the nearest table header
/// above and the key on its line), for errors the TOML parser reports by position only (a value
/// of the wrong type, an unknown choice).
fn field_at(text: &str, byte: usize) -> Option<String> {
    let byte = byte.min(text.len());
    let start = text[..byte].rfind('\n').map_or(0, |i| i + 1);
    let (key, _) = text[start..byte].split_once('=')?;
    let key = key.trim().trim_matches('"');
    if key.is_empty() {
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

fn line_at(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())].matches('\n').count() + 1
}

/// The line on which a dotted field (numeric segments index arrays) is written, or the line of
/// its closest written parent.
fn line_of_field(text: &str, field: &str) -> Option<usize> {
    enum Node<'a> {
        Item(&'a toml_edit::Item),
        Table(&'a toml_edit::Table),
        Value(&'a toml_edit::Value),
    }
    let doc: toml_edit::ImDocument<&str> = toml_edit::ImDocument::parse(text).ok()?;
    let mut best: Option<std::ops::Range<usize>> = None;
    let mut cur = Node::Item(doc.as_item());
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
            None => break,
        }
    }
    best.map(|s| line_at(text, s.start))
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
