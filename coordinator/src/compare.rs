//! `compare`: GITSMC, the paper-style PI, and a PI whose (Kp, Ki) minimise ISE, found here by a
//! log-grid search followed by a shrinking pattern search (stable runs only).

use controller_node::laws::PiConfig;
use controller_node::{ControllerConfig, ControllerKind};
use serde::Serialize;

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
    let mut cfg = base.clone();
    cfg.kind = ControllerKind::Pi;
    cfg.pi = PiConfig { kp, ki };
    let trace = simulate(scenario, &cfg)?;
    Ok(if is_stable(&trace) {
        indices(&trace).ise
    } else {
        f64::INFINITY
    })
}

pub fn ise_optimal_pi(scenario: &Scenario, base: &ControllerConfig) -> Result<PiSearch, SimError> {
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
    Ok(PiSearch {
        kp: best.0,
        ki: best.1,
        ise: best.2,
        evaluations,
        kp_range,
        ki_range,
    })
}

/// The largest fixed measurement-to-command delay (whole steps) at which a controller keeps the
/// scenario stable, by bisection between a stable and an unstable delay.
#[derive(Debug, Clone, Serialize)]
pub struct DelayMargin {
    pub controller: String,
    /// Largest stable delay found, in steps and seconds (None when even zero delay is unstable).
    pub stable_steps: Option<u32>,
    pub stable_s: Option<f64>,
    /// Smallest unstable delay found (None when every delay up to the search limit is stable).
    pub unstable_steps: Option<u32>,
    /// The search resolution: one step.
    pub tolerance_s: f64,
    pub evaluations: usize,
}

fn stable_with_delay(
    scenario: &Scenario,
    config: &ControllerConfig,
    steps: u32,
) -> Result<bool, SimError> {
    let mut s = scenario.clone();
    s.file.runtime.command_delay_steps = steps;
    Ok(is_stable(&simulate(&s, config)?))
}

pub fn delay_margin(
    scenario: &Scenario,
    config: &ControllerConfig,
    limit_steps: u32,
) -> Result<DelayMargin, SimError> {
    let h = scenario.step_s();
    let mut evaluations = 1;
    let result = |stable: Option<u32>, unstable: Option<u32>, evaluations| DelayMargin {
        controller: config.kind.name().to_string(),
        stable_steps: stable,
        stable_s: stable.map(|d| d as f64 * h),
        unstable_steps: unstable,
        tolerance_s: h,
        evaluations,
    };
    if !stable_with_delay(scenario, config, 0)? {
        return Ok(result(None, Some(0), evaluations));
    }
    // Grow the bracket geometrically, then bisect.
    let (mut lo, mut hi) = (0u32, 1u32);
    loop {
        evaluations += 1;
        if !stable_with_delay(scenario, config, hi)? {
            break;
        }
        lo = hi;
        if hi >= limit_steps {
            return Ok(result(Some(lo), None, evaluations));
        }
        hi = (hi * 2).min(limit_steps);
    }
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        evaluations += 1;
        if stable_with_delay(scenario, config, mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(result(Some(lo), Some(hi), evaluations))
}
