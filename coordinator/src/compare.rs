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
