//! The in-process simulator: every area and every controller in one loop, no network.
//!
//! Per step k: each controller turns its own area's x_i(k) into mu_i(k); each plant steps
//! x_i(k) -> x_i(k+1) with mu_i(k), its disturbances d_i(k) and its neighbours' df_j(k) and
//! angle_j(k) (the tie-line flow is re-anchored to the angles at the start of the step). Every
//! value crosses the same emulated channel the nodes use (`ControllerCore`, `CommandInput`,
//! `NeighbourInputs`: delay, loss, duplication, reordering, hold, timeout), with ticks = steps.
//! The networked lockstep runtime performs exactly these calls in the same order per area, so
//! both produce the same numbers. An area whose incoming channels are all transparent skips
//! the channel calls, which are then the identity, until its first refused command (the
//! plant's `command_bound_pu`), and its channels take the skipped messages as carried: same
//! trace, same counters (tested against the channel path).

use controller_node::design::{
    closed_loop_dimension, closed_loop_spectral_radius, DENSE_SPECTRUM_MAX_STATES,
};
use controller_node::input::ControllerCore;
use controller_node::{build_law, ControlLaw, ControllerConfig};
use plant_node::inputs::{CommandInput, NeighbourInputs};
use plant_node::model::{state_index, STATE_DIM};
use plant_node::stepper::PlantState;
use plant_node::{AreaStepper, StepInput};
use proto::ChannelKind;

use crate::disturbance::{DisturbanceCursor, DisturbanceSchedule};
use crate::scenario::Scenario;
use crate::trace::{AreaNetwork, AreaTrace, RunTrace};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    // `reason`, not `source`: as the error's source it would be printed twice in a chain.
    #[error("area {area}: controller design failed: {reason}")]
    Design {
        area: usize,
        reason: controller_node::design::DesignError,
    },
    #[error("area {area}: {source}")]
    Stepper {
        area: usize,
        source: plant_node::stepper::StepperError,
    },
    #[error("{0}")]
    TooLarge(String),
}

/// The plant steppers of a scenario (true plant parameters).
pub fn steppers(scenario: &Scenario) -> Result<Vec<AreaStepper>, SimError> {
    scenario
        .system
        .model
        .areas
        .iter()
        .enumerate()
        .map(|(i, m)| {
            AreaStepper::new(
                m.clone(),
                scenario.step_s(),
                scenario.file.nonlinear.clone(),
            )
            .map_err(|source| SimError::Stepper {
                area: i + 1,
                source,
            })
        })
        .collect()
}

/// One law per area, each from that area's nominal model.
pub fn laws(
    scenario: &Scenario,
    config: &ControllerConfig,
) -> Result<Vec<Box<dyn ControlLaw>>, SimError> {
    scenario
        .system
        .model
        .areas
        .iter()
        .enumerate()
        .map(|(i, m)| {
            build_law(config, m, scenario.step_s(), i).map_err(|reason| SimError::Design {
                area: i + 1,
                reason,
            })
        })
        .collect()
}

/// Spectral radius of the linearised discrete closed loop (None where a law has no linearisation,
/// and for systems above `DENSE_SPECTRUM_MAX_STATES` closed-loop states, whose dense
/// spectrum would take longer than the run itself).
pub fn linear_spectral_radius(scenario: &Scenario, config: &ControllerConfig) -> Option<f64> {
    let steppers = steppers(scenario).ok()?;
    let laws = laws(scenario, config).ok()?;
    let lin: Option<Vec<_>> = laws.iter().map(|l| l.linearization()).collect();
    let lin = lin?;
    let sampled = (0..scenario.area_count()).any(|i| {
        config
            .for_area(i)
            .map_or(true, |c| c.sample_period_s.is_some())
    });
    if sampled {
        return None;
    }
    let dim = closed_loop_dimension(&steppers, &lin);
    if dim > DENSE_SPECTRUM_MAX_STATES {
        tracing::warn!(
            "linear_spectral_radius not computed: the closed loop has {dim} states, above the \
             {DENSE_SPECTRUM_MAX_STATES} a dense O(n^3) spectrum is computed for"
        );
        return None;
    }
    Some(closed_loop_spectral_radius(&steppers, &lin))
}

/// One area's recorded values at one step (its disturbances are the schedule's, filled in by
/// [`TraceRecorder::finish`]).
#[derive(Debug, Clone, Copy)]
struct Sample {
    x: [f64; STATE_DIM],
    command_pu: f64,
}

/// Records a block of steps for all areas step-major, then moves it into the per-area traces.
///
/// Why: pushing into every area's five vectors at every step keeps 5 N write streams open, one
/// page each; at 1024 areas that is more pages than the TLB holds, and the simulation became
/// superlinear in the number of areas (658 against 241 ns per area-step at 64 areas). A block
/// writes each vector a run of samples at a time, and the disturbance columns, a pure function
/// of (area, step), are written one area at a time at the end.
struct TraceRecorder {
    areas: Vec<AreaTrace>,
    block: Vec<Sample>,
    block_steps: usize,
    steps_in_block: usize,
}

impl TraceRecorder {
    fn new(n: usize, capacity: usize) -> Self {
        // About 1 MiB of block (inside L2), and at least 16 samples per area and flush.
        let block_steps = ((1 << 20) / (n.max(1) * std::mem::size_of::<Sample>())).clamp(16, 256);
        TraceRecorder {
            areas: (0..n).map(|_| AreaTrace::with_capacity(capacity)).collect(),
            block: Vec::with_capacity(block_steps * n),
            block_steps,
            steps_in_block: 0,
        }
    }

    /// The next area's sample of the current step (areas in order).
    fn push(&mut self, sample: Sample) {
        self.block.push(sample);
    }

    fn end_step(&mut self) {
        self.steps_in_block += 1;
        if self.steps_in_block == self.block_steps {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let n = self.areas.len();
        for (i, area) in self.areas.iter_mut().enumerate() {
            for s in self.block.iter().skip(i).step_by(n) {
                area.states.push(s.x);
                area.command_pu.push(s.command_pu);
            }
        }
        self.block.clear();
        self.steps_in_block = 0;
    }

    fn finish(mut self, disturbances: &DisturbanceSchedule) -> Vec<AreaTrace> {
        self.flush();
        for (i, area) in self.areas.iter_mut().enumerate() {
            for k in 0..area.states.len() {
                let d = disturbances.at_step(i, k as u64);
                area.load_pu.push(d.load_pu);
                area.pv_input_pu.push(d.pv_input_pu);
                area.wind_input_pu.push(d.wind_input_pu);
            }
        }
        self.areas
    }
}

/// Runs the whole scenario in this process.
pub fn simulate(scenario: &Scenario, config: &ControllerConfig) -> Result<RunTrace, SimError> {
    crate::trace::check_trace_fits(scenario.steps, scenario.area_count(), 1, 0)
        .map_err(SimError::TooLarge)?;
    let steppers = steppers(scenario)?;
    let mut laws = laws(scenario, config)?;
    let n = scenario.area_count();
    let mut trace = simulate_with(scenario, &steppers, &mut laws, &config.label(n));
    trace.area_controllers = kind_names(config, n);
    Ok(trace)
}

/// The kind of law each area runs under `config`, by name (a run's `area_controllers`).
pub fn kind_names(config: &ControllerConfig, areas: usize) -> Vec<String> {
    config
        .kinds(areas)
        .into_iter()
        .map(|k| k.name().to_string())
        .collect()
}

/// The loop itself, with given plants and laws (Monte Carlo gives perturbed plants).
pub fn simulate_with(
    scenario: &Scenario,
    steppers: &[AreaStepper],
    laws: &mut Vec<Box<dyn ControlLaw>>,
    controller: &str,
) -> RunTrace {
    let n = steppers.len();
    let steps = scenario.steps as usize;
    let h = scenario.step_s();
    let ticks_per_s = 1.0 / h;
    let resilience = &scenario.file.resilience;
    let mut state: Vec<PlantState> = vec![PlantState::default(); n];
    let mut next = state.clone();
    let mut recorder = TraceRecorder::new(n, steps + 1);
    let mut disturbances = DisturbanceCursor::new(&scenario.disturbances);
    let mut time_s = Vec::with_capacity(steps + 1);
    let mut mu = vec![0.0; n];
    // The same channel and fallback code the nodes run, with ticks = steps.
    let mut controllers: Vec<ControllerCore> = std::mem::take(laws)
        .into_iter()
        .enumerate()
        .map(|(i, law)| {
            let channels = scenario.file.impairments.for_area(i);
            ControllerCore::new(
                law,
                channels.measurement,
                resilience.clone(),
                i,
                h,
                ticks_per_s,
            )
        })
        .collect();
    let mut commands: Vec<CommandInput> = (0..n)
        .map(|i| {
            let channels = scenario.file.impairments.for_area(i);
            CommandInput::new(channels.command, resilience, i, h, ticks_per_s, 0)
        })
        .collect();
    let mut neighbours: Vec<NeighbourInputs> = steppers
        .iter()
        .enumerate()
        .map(|(i, st)| {
            let channels = scenario.file.impairments.for_area(i);
            let ids: Vec<usize> = st.model().neighbours.iter().map(|nb| nb.area).collect();
            NeighbourInputs::new(&channels.frequency, i, &ids, ticks_per_s)
        })
        .collect();
    // Areas whose three incoming channels are the identity skip the channel emulation while no
    // command is refused (same values, a third less time and memory traffic per area-step; see
    // docs/benchmarks.md): the law answers the state, the plant reads its neighbours' states.
    let mut transparent: Vec<bool> = (0..n)
        .map(|i| {
            controllers[i].is_transparent()
                && commands[i].is_transparent()
                && neighbours[i].is_transparent()
        })
        .collect();
    let mut last_sent = vec![0.0; n];
    for k in 0..=steps {
        let tick = k as u64;
        time_s.push(k as f64 * h);
        for i in 0..n {
            let d = disturbances.at_step(&scenario.disturbances, i, tick);
            let mut sample = Sample {
                x: state[i].x.into(),
                command_pu: mu[i],
            };
            if k == steps {
                recorder.push(sample);
                continue;
            }
            let model = steppers[i].model();
            // Some(command) while the area skips its channels.
            let unrefused = if transparent[i] {
                let sent = controllers[i].command_for_fresh_measurement(tick, &state[i].x);
                if commands[i].within_bound(sent) {
                    last_sent[i] = sent;
                    Some(sent)
                } else {
                    // The first refused command: from this step on the area goes through its
                    // channels, which take the steps so far (and this measurement) as carried.
                    transparent[i] = false;
                    controllers[i].assume_measurements(tick + 1);
                    commands[i].assume_commands(tick, last_sent[i]);
                    neighbours[i].assume_shares(tick);
                    commands[i].offer(tick, tick, sent);
                    None
                }
            } else {
                controllers[i].offer(tick, tick, state[i].x);
                let sent = controllers[i].command_for_step(tick, tick);
                commands[i].offer(tick, tick, sent);
                None
            };
            let applied = match unrefused {
                Some(sent) => sent,
                None => commands[i].command_for_step(tick, tick).0,
            };
            mu[i] = steppers[i].applied_command(applied);
            sample.command_pu = mu[i];
            recorder.push(sample);
            let (neighbour_coupling, neighbour_angle_coupling) = if unrefused.is_some() {
                (
                    model.neighbour_coupling(|j| state[j].x[state_index::FREQUENCY]),
                    model.neighbour_coupling(|j| state[j].angle_pu_s),
                )
            } else {
                for nb in &model.neighbours {
                    let j = nb.area;
                    neighbours[i].offer(
                        j,
                        tick,
                        tick,
                        state[j].x[state_index::FREQUENCY],
                        state[j].angle_pu_s,
                    );
                }
                neighbours[i].poll(tick);
                let inputs = &neighbours[i];
                (
                    model.neighbour_coupling(|j| inputs.df(j)),
                    model.neighbour_coupling(|j| inputs.angle(j)),
                )
            };
            next[i] = steppers[i].step(
                &state[i],
                &StepInput {
                    command_pu: mu[i],
                    load_pu: d.load_pu,
                    pv_input_pu: d.pv_input_pu,
                    wind_input_pu: d.wind_input_pu,
                    neighbour_coupling,
                    neighbour_angle_coupling,
                },
            );
        }
        recorder.end_step();
        std::mem::swap(&mut state, &mut next);
    }
    for i in (0..n).filter(|i| transparent[*i]) {
        controllers[i].assume_measurements(steps as u64);
        commands[i].assume_commands(steps as u64, last_sent[i]);
        neighbours[i].assume_shares(steps as u64);
    }
    let areas = recorder.finish(&scenario.disturbances);
    let network = (0..n)
        .map(|i| {
            let stale = controllers[i].stale_counters();
            let mut channels = [proto::ChannelCounters::default(); proto::CHANNEL_KINDS];
            channels[ChannelKind::Measurement.index()] = controllers[i].channel_counters();
            channels[ChannelKind::Command.index()] = commands[i].counters();
            channels[ChannelKind::Frequency.index()] = neighbours[i].counters();
            AreaNetwork {
                channels,
                fallback_steps: commands[i].fallback_steps(),
                fallback_episodes: commands[i]
                    .episodes()
                    .iter()
                    .map(|e| (e.start_step, e.end_step))
                    .collect(),
                stale_steps: stale.stale_steps,
                stale_spells: stale.stale_spells,
                steps_without_data: stale.steps_without_data,
            }
        })
        .collect();
    *laws = controllers.into_iter().map(|c| c.into_law()).collect();
    RunTrace {
        scenario: scenario.name().to_string(),
        controller: controller.to_string(),
        area_controllers: Vec::new(),
        step_s: h,
        time_s,
        areas,
        network,
    }
}
