//! The in-process simulator: every area and every controller in one loop, no network.
//!
//! Per step k: each controller turns its own area's x_i(k) into mu_i(k); each plant steps
//! x_i(k) -> x_i(k+1) with mu_i(k), its disturbances d_i(k) and its neighbours' df_j(k) and
//! angle_j(k) (the tie-line flow is re-anchored to the angles at the start of the step). The
//! networked lockstep runtime performs exactly these calls in the same order per area, so both
//! produce the same numbers.

use controller_node::design::closed_loop_spectral_radius;
use controller_node::{build_law, ControlLaw, ControllerConfig};
use plant_node::model::state_index;
use plant_node::stepper::PlantState;
use plant_node::{AreaStepper, StepInput};

use crate::scenario::Scenario;
use crate::trace::{AreaTrace, RunTrace};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("area {area}: controller design failed: {source}")]
    Design {
        area: usize,
        source: controller_node::design::DesignError,
    },
    #[error("area {area}: {source}")]
    Stepper {
        area: usize,
        source: plant_node::stepper::StepperError,
    },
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
            build_law(config, m, scenario.step_s(), i).map_err(|source| SimError::Design {
                area: i + 1,
                source,
            })
        })
        .collect()
}

/// Spectral radius of the linearised discrete closed loop (None where a law has no linearisation).
pub fn linear_spectral_radius(scenario: &Scenario, config: &ControllerConfig) -> Option<f64> {
    let steppers = steppers(scenario).ok()?;
    let laws = laws(scenario, config).ok()?;
    let lin: Option<Vec<_>> = laws.iter().map(|l| l.linearization()).collect();
    let lin = lin?;
    if config.sample_period_s.is_some() {
        return None;
    }
    Some(closed_loop_spectral_radius(&steppers, &lin))
}

/// Runs the whole scenario in this process.
pub fn simulate(scenario: &Scenario, config: &ControllerConfig) -> Result<RunTrace, SimError> {
    let steppers = steppers(scenario)?;
    let mut laws = laws(scenario, config)?;
    Ok(simulate_with(
        scenario,
        &steppers,
        &mut laws,
        config.kind.name(),
    ))
}

/// The loop itself, with given plants and laws (Monte Carlo gives perturbed plants).
pub fn simulate_with(
    scenario: &Scenario,
    steppers: &[AreaStepper],
    laws: &mut [Box<dyn ControlLaw>],
    controller: &str,
) -> RunTrace {
    let n = steppers.len();
    let steps = scenario.steps as usize;
    let h = scenario.step_s();
    let mut state: Vec<PlantState> = vec![PlantState::default(); n];
    let mut next = state.clone();
    let mut areas: Vec<AreaTrace> = (0..n)
        .map(|_| AreaTrace::with_capacity(steps + 1))
        .collect();
    let mut time_s = Vec::with_capacity(steps + 1);
    let mut mu = vec![0.0; n];
    let delay = scenario.file.runtime.command_delay_steps as usize;
    // Commands in flight: the plant applies the one computed `delay` steps ago (0 before that).
    let mut in_flight: Vec<std::collections::VecDeque<f64>> =
        vec![std::iter::repeat_n(0.0, delay).collect(); n];
    for k in 0..=steps {
        time_s.push(k as f64 * h);
        for i in 0..n {
            let d = scenario.disturbances.at_step(i, k as u64);
            let rec = &mut areas[i];
            rec.states.push(state[i].x.into());
            rec.load_pu.push(d.load_pu);
            rec.pv_input_pu.push(d.pv_input_pu);
            rec.wind_input_pu.push(d.wind_input_pu);
            if k == steps {
                rec.command_pu.push(mu[i]);
                continue;
            }
            let computed = laws[i].command_at(k as u64, &state[i].x);
            let applied = if delay == 0 {
                computed
            } else {
                in_flight[i].push_back(computed);
                in_flight[i].pop_front().unwrap_or(0.0)
            };
            mu[i] = steppers[i].applied_command(applied);
            rec.command_pu.push(mu[i]);
            let model = steppers[i].model();
            next[i] = steppers[i].step(
                &state[i],
                &StepInput {
                    command_pu: mu[i],
                    load_pu: d.load_pu,
                    pv_input_pu: d.pv_input_pu,
                    wind_input_pu: d.wind_input_pu,
                    neighbour_coupling: model
                        .neighbour_coupling(|j| state[j].x[state_index::FREQUENCY]),
                    neighbour_angle_coupling: model.neighbour_coupling(|j| state[j].angle_pu_s),
                },
            );
        }
        std::mem::swap(&mut state, &mut next);
    }
    RunTrace {
        scenario: scenario.name().to_string(),
        controller: controller.to_string(),
        step_s: h,
        time_s,
        areas,
        measurement_dropped: laws.iter().map(|l| l.dropped_measurements()).collect(),
    }
}
