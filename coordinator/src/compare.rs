//! `compare`: GITSMC, the paper-style PI, and a PI whose (Kp, Ki) minimise ISE, found here by a
//! log-grid search followed by a shrinking pattern search (stable runs only).

use controller_node::laws::PiConfig;
use controller_node::{ControllerConfig, ControllerKind};
use serde::Serialize;

use crate::experiments::{delay_steps_override, derive, Channel};
use crate::indices::{indices, is_stable};
use crate::scenario::Scenario;
use crate::sim::{simulate, SimError};

#[derive(Debug, Clone, Serialize)]
pub struct PiSearch {
    pub kp: f64,
    pub ki: f64,
    pub ise: f64,
    pub evaluations: usize,
    pub kp_range: [f64; 2],
    pub ki_range: [f64; 2],
}

/// ISE of a PI run, or +inf when the run is not stable.
fn pi_ise(scenario: &Scenario, base: &ControllerConfig, kp: f64, ki: f64) -> Result<f64, SimError> {
    // Every area on PI with the searched gains (an area whose table sets its own keeps them).
    let mut cfg = base.uniform(ControllerKind::Pi);
    cfg.pi = PiConfig { kp, ki };
    let trace = simulate(scenario, &cfg)?;
    Ok(if is_stable(&trace) {
        indices(&trace).ise
    } else {
        f64::INFINITY
    })
}

pub fn ise_optimal_pi(scenario: &Scenario, base: &ControllerConfig) -> Result<PiSearch, SimError> {
    Ok(ise_optimal_pi_until(scenario, base, &|| false)?.expect("a search that is never stopped"))
}

/// [`ise_optimal_pi`] that gives up (None) once `stop` returns true, checked before every run:
/// a search stopped half-way has no optimum to report.
pub fn ise_optimal_pi_until(
    scenario: &Scenario,
    base: &ControllerConfig,
    stop: &dyn Fn() -> bool,
) -> Result<Option<PiSearch>, SimError> {
    let kp_range = [1e-3, 30.0];
    let ki_range = [1e-3, 30.0];
    let grid = |r: [f64; 2], n: usize| -> Vec<f64> {
        (0..n)
            .map(|k| (r[0].ln() + (r[1] / r[0]).ln() * k as f64 / (n - 1) as f64).exp())
            .collect()
    };
    let mut evaluations = 0;
    let mut best = (0.1, 0.05, f64::INFINITY);
    for &kp in &grid(kp_range, 9) {
        for &ki in &grid(ki_range, 9) {
            if stop() {
                return Ok(None);
            }
            let ise = pi_ise(scenario, base, kp, ki)?;
            evaluations += 1;
            if ise < best.2 {
                best = (kp, ki, ise);
            }
        }
    }
    // Pattern search in log space around the best grid point.
    let mut factor: f64 = 2.5;
    while factor > 1.01 {
        let mut improved = false;
        for (dkp, dki) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let kp = best.0 * factor.powf(dkp);
            let ki = best.1 * factor.powf(dki);
            if kp < kp_range[0] || kp > kp_range[1] || ki < ki_range[0] || ki > ki_range[1] {
                continue;
            }
            if stop() {
                return Ok(None);
            }
            let ise = pi_ise(scenario, base, kp, ki)?;
            evaluations += 1;
            if ise < best.2 {
                best = (kp, ki, ise);
                improved = true;
            }
        }
        if !improved {
            factor = factor.sqrt();
        }
    }
    Ok(Some(PiSearch {
        kp: best.0,
        ki: best.1,
        ise: best.2,
        evaluations,
        kp_range,
        ki_range,
    }))
}

/// The largest fixed delay (whole steps) on one channel at which a controller keeps the
/// scenario stable, by bisection between a stable and an unstable delay.
#[derive(Debug, Clone, Serialize)]
pub struct DelayMargin {
    pub controller: String,
    /// The delayed channel (`command` for the measurement-to-command delay).
    pub channel: String,
    /// Largest stable delay found, in steps and seconds (None when even zero delay is unstable).
    pub stable_steps: Option<u32>,
    pub stable_s: Option<f64>,
    /// Smallest unstable delay found (None when every delay up to the search limit is stable).
    pub unstable_steps: Option<u32>,
    /// The search resolution: one step.
    pub tolerance_s: f64,
    pub evaluations: usize,
    /// Every delay run, in steps, with its verdict, in the order run.
    pub tested: Vec<(u32, bool)>,
}

/// Whether the scenario stays stable with `steps` of fixed delay on `channel` (the override
/// `impairments.<channel>.delay_s = steps * step_s`, as `--set` would apply it).
pub fn stable_with_delay(
    scenario: &Scenario,
    config: &ControllerConfig,
    channel: Channel,
    steps: u32,
) -> anyhow::Result<bool> {
    let overrides = if steps == 0 {
        Vec::new()
    } else {
        vec![delay_steps_override(
            channel,
            u64::from(steps),
            scenario.step_s(),
        )]
    };
    let s = derive(scenario, &overrides)?;
    Ok(is_stable(&simulate(&s, config)?))
}

/// The measurement-to-command delay margin: [`delay_margin_on`] the command channel.
pub fn delay_margin(
    scenario: &Scenario,
    config: &ControllerConfig,
    limit_steps: u32,
) -> anyhow::Result<DelayMargin> {
    delay_margin_on(scenario, config, Channel::Command, limit_steps)
}

/// Grows the bracket geometrically (0, 1, 2, 4, ... steps, up to `limit_steps`) until a delay
/// is unstable, then bisects to one step. Finds the first crossing of that sequence: the
/// margin is the largest delay whose run is stable with the next step's unstable.
pub fn delay_margin_on(
    scenario: &Scenario,
    config: &ControllerConfig,
    channel: Channel,
    limit_steps: u32,
) -> anyhow::Result<DelayMargin> {
    let h = scenario.step_s();
    let mut tested = Vec::new();
    let (stable, unstable) = first_unstable_step(limit_steps, |steps| {
        let ok = stable_with_delay(scenario, config, channel, steps)?;
        tested.push((steps, ok));
        Ok(ok)
    })?;
    Ok(DelayMargin {
        controller: config.label(scenario.area_count()),
        channel: channel.name().to_string(),
        stable_steps: stable,
        stable_s: stable.map(|d| d as f64 * h),
        unstable_steps: unstable,
        tolerance_s: h,
        evaluations: tested.len(),
        tested,
    })
}

/// The search of a margin counted in whole steps: `stable(0)`, then 1, 2, 4, ... up to
/// `limit_steps` until a run is unstable, then bisection to one step. Returns (largest stable,
/// smallest unstable above it): (None, Some(0)) when 0 is unstable, (Some(limit), None) when
/// every step tried up to the limit is stable. The first crossing of that sequence: a stable
/// island above an unstable count is not found.
pub fn first_unstable_step(
    limit_steps: u32,
    mut stable: impl FnMut(u32) -> anyhow::Result<bool>,
) -> anyhow::Result<(Option<u32>, Option<u32>)> {
    if !stable(0)? {
        return Ok((None, Some(0)));
    }
    let (mut lo, mut hi) = (0u32, 1u32);
    loop {
        if !stable(hi)? {
            break;
        }
        lo = hi;
        if hi >= limit_steps {
            return Ok((Some(lo), None));
        }
        hi = hi.saturating_mul(2).min(limit_steps);
    }
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if stable(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok((Some(lo), Some(hi)))
}
