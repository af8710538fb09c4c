//! The recorded time series of one run, shared by the simulator, the distributed runtime, the
//! CSV writer, the indices and the plots.

use plant_node::model::{state_index, STATE_DIM};
use proto::CommandStatus;

/// Bytes a run's in-memory trace takes: per step its time, and per area and step the state, the
/// command and the three disturbance inputs.
pub fn trace_bytes(steps: u64, areas: usize) -> u64 {
    let per_area_step = (STATE_DIM + 4) * std::mem::size_of::<f64>();
    (steps + 1).saturating_mul(areas as u64 * per_area_step as u64 + 8)
}

/// Refuses a run whose trace (times `copies`: the distributed coordinator holds it twice while
/// it assembles it) would not fit in the memory this machine has available, before anything is
/// allocated: the allocation would otherwise abort the process or wake the OOM killer. The
/// message names the fields that set the size. `extra_bytes_per_area_step`: what the caller
/// keeps per area and step besides the copies. Where `/proc/meminfo` cannot be read, nothing
/// is checked.
pub fn check_trace_fits(
    steps: u64,
    areas: usize,
    copies: u64,
    extra_bytes_per_area_step: u64,
) -> Result<(), String> {
    let needed = bytes_needed(steps, areas, copies, extra_bytes_per_area_step);
    let Some(available) = mem_available_bytes() else {
        return Ok(());
    };
    if needed <= available {
        return Ok(());
    }
    let gib = |b: u64| b as f64 / (1u64 << 30) as f64;
    Err(format!(
        "fields `time.duration_s` and `time.step_s`: {steps} steps x {areas} areas need \
         {:.1} GiB of trace in memory, more than the {:.1} GiB this machine has available; \
         shorten time.duration_s or lengthen time.step_s",
        gib(needed),
        gib(available)
    ))
}

fn bytes_needed(steps: u64, areas: usize, copies: u64, extra_bytes_per_area_step: u64) -> u64 {
    let extra =
        (steps + 1).saturating_mul((areas as u64).saturating_mul(extra_bytes_per_area_step));
    trace_bytes(steps, areas)
        .saturating_mul(copies)
        .saturating_add(extra)
}

fn mem_available_bytes() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// One area's samples, one entry per step `k` at time `k * step_s` (k = 0..=steps).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AreaTrace {
    /// The seven states x_i(k), in `state_index` order.
    pub states: Vec<[f64; STATE_DIM]>,
    /// The command mu_i(k) applied over [k, k+1) (the last sample repeats the previous one).
    pub command_pu: Vec<f64>,
    pub load_pu: Vec<f64>,
    pub pv_input_pu: Vec<f64>,
    pub wind_input_pu: Vec<f64>,
}

impl AreaTrace {
    pub fn with_capacity(n: usize) -> Self {
        AreaTrace {
            states: Vec::with_capacity(n),
            command_pu: Vec::with_capacity(n),
            load_pu: Vec::with_capacity(n),
            pv_input_pu: Vec::with_capacity(n),
            wind_input_pu: Vec::with_capacity(n),
        }
    }

    pub fn frequency(&self) -> impl Iterator<Item = f64> + '_ {
        self.states.iter().map(|x| x[state_index::FREQUENCY])
    }

    pub fn tie_line(&self) -> impl Iterator<Item = f64> + '_ {
        self.states.iter().map(|x| x[state_index::TIE_LINE])
    }
}

/// A whole run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunTrace {
    pub scenario: String,
    /// The name the run goes by: the kind every area ran, or "mixed" (`ControllerConfig::label`).
    pub controller: String,
    /// Per area, the kind of law it ran (empty: each ran `controller`).
    pub area_controllers: Vec<String>,
    pub step_s: f64,
    pub time_s: Vec<f64>,
    pub areas: Vec<AreaTrace>,
    /// Per area: what the channels and the nodes' fallbacks did (empty when not known).
    pub network: Vec<AreaNetwork>,
}

/// One area's channel counters and fallbacks over a run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AreaNetwork {
    /// Received channels, indexed by `proto::ChannelKind` (frequency summed over neighbours).
    pub channels: [proto::ChannelCounters; proto::CHANNEL_KINDS],
    /// Plant: steps stepped with the mu = 0 fallback after a command timeout.
    pub fallback_steps: u64,
    /// Plant: (first step, end step exclusive or None while it lasted to the end).
    pub fallback_episodes: Vec<(u64, Option<u64>)>,
    /// Controller: steps answered with a stale measurement (held or extrapolated).
    pub stale_steps: u64,
    pub stale_spells: u64,
    /// Controller: steps answered before any measurement had arrived.
    pub steps_without_data: u64,
}

/// Area `i`'s [`AreaNetwork`] from its nodes' final counters (plant: the command and
/// frequency channels and the command fallback; controller: the measurement channel and its
/// stale spells) and the plant's per-step applied commands, which date the fallback episodes.
/// The live run has the counters from the nodes' reports, `report` from their last recorded
/// status.
pub fn area_network(
    plant: &proto::NodeCounters,
    controller: &proto::NodeCounters,
    applied: &[Option<(f64, CommandStatus)>],
) -> AreaNetwork {
    let mut channels = plant.channels;
    let measurement = proto::ChannelKind::Measurement.index();
    channels[measurement] = controller.channels[measurement];
    AreaNetwork {
        channels,
        fallback_steps: plant.fallbacks,
        fallback_episodes: fallback_episodes(applied),
        stale_steps: controller.fallbacks,
        stale_spells: controller.fallback_episodes,
        steps_without_data: 0,
    }
}

/// Spells of `CommandStatus::Fallback` in the plant's per-step reports: (first, end exclusive).
fn fallback_episodes(applied: &[Option<(f64, CommandStatus)>]) -> Vec<(u64, Option<u64>)> {
    let mut out: Vec<(u64, Option<u64>)> = Vec::new();
    let mut open = false;
    for (k, a) in applied.iter().enumerate() {
        let Some((_, status)) = a else { continue };
        let fallback = *status == CommandStatus::Fallback;
        if fallback && !open {
            out.push((k as u64, None));
        } else if !fallback && open {
            if let Some(last) = out.last_mut() {
                last.1 = Some(k as u64);
            }
        }
        open = fallback;
    }
    out
}

impl RunTrace {
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}

/// Notes area `i`'s measurement of step `k` for [`rebuild_areas`]: its state, the command it
/// applied over step k - 1, and the newest step seen. The live run and the replay of a
/// recording both note theirs here (a later copy of a step replaces an earlier one).
#[allow(clippy::too_many_arguments)]
pub fn note_measurement(
    states: &mut [Vec<Option<[f64; STATE_DIM]>>],
    applied: &mut [Vec<Option<(f64, proto::CommandStatus)>>],
    last_step_seen: &mut [Option<u64>],
    i: usize,
    k: usize,
    state: [f64; STATE_DIM],
    applied_command_pu: f64,
    command_status: proto::CommandStatus,
) {
    states[i][k] = Some(state);
    if k > 0 {
        applied[i][k - 1] = Some((applied_command_pu, command_status));
    }
    last_step_seen[i] = Some(last_step_seen[i].map_or(k as u64, |s| s.max(k as u64)));
}

/// The areas' time series from what the plants reported: `states[i][k]` the state of area i
/// after step k, `applied[i][k]` the command it applied over step k (from its measurement of
/// step k + 1), `last_step_seen[i]` its newest step. Held values fill the steps a realtime run
/// did not deliver; every area is cut to the shortest, and the disturbances are the
/// schedule's. The live run and `coordinator report` (from a recording) both build theirs
/// here, so the same measurements give the same trace.
pub fn rebuild_areas(
    disturbances: &crate::disturbance::DisturbanceSchedule,
    states: &[Vec<Option<[f64; STATE_DIM]>>],
    applied: &[Vec<Option<(f64, proto::CommandStatus)>>],
    last_step_seen: &[Option<u64>],
    steps: u64,
) -> Vec<AreaTrace> {
    let mut areas = Vec::with_capacity(states.len());
    for i in 0..states.len() {
        let mut a = AreaTrace::with_capacity(steps as usize + 1);
        let mut last_x = [0.0; STATE_DIM];
        let mut last_mu = 0.0;
        let upto = last_step_seen[i].unwrap_or(0) as usize;
        for k in 0..=upto {
            if let Some(x) = states[i][k] {
                last_x = x;
            }
            if k < steps as usize {
                if let Some((mu, _)) = applied[i][k] {
                    last_mu = mu;
                }
            }
            let d = disturbances.at_step(i, k as u64);
            a.states.push(last_x);
            a.command_pu.push(last_mu);
            a.load_pu.push(d.load_pu);
            a.pv_input_pu.push(d.pv_input_pu);
            a.wind_input_pu.push(d.wind_input_pu);
        }
        areas.push(a);
    }
    let len = areas.iter().map(|a| a.states.len()).min().unwrap_or(0);
    for a in &mut areas {
        a.states.truncate(len);
        a.command_pu.truncate(len);
        a.load_pu.truncate(len);
        a.pv_input_pu.truncate(len);
        a.wind_input_pu.truncate(len);
    }
    areas
}

#[cfg(test)]
mod size_tests {
    use super::*;

    #[test]
    fn a_trace_beyond_the_available_memory_is_refused_naming_the_fields() {
        // 4 areas x 40,001 steps of the paper scenario: 3.2 MB.
        assert_eq!(trace_bytes(40_000, 4), 40_001 * (4 * 88 + 8));
        assert!(check_trace_fits(40_000, 4, 2, 8).is_ok());
        // A realtime run's coordinator also keeps 8 bytes of send time per area and step.
        assert_eq!(
            bytes_needed(40_000, 4, 2, 8),
            2 * trace_bytes(40_000, 4) + 40_001 * 4 * 8
        );
        assert_eq!(bytes_needed(u64::MAX - 1, 1024, 2, 8), u64::MAX);
        if mem_available_bytes().is_none() {
            eprintln!("SKIPPED the refusal: /proc/meminfo is not readable here");
            return;
        }
        // 1e8 steps x 1024 areas: 9 TB, more than any machine this runs on.
        let e = check_trace_fits(100_000_000, 1024, 1, 0).unwrap_err();
        assert!(
            e.contains("`time.duration_s`") && e.contains("GiB") && e.contains("available"),
            "{e}"
        );
    }
}
