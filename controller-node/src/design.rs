//! Design of the GITSMC sliding surface, and the linear closed-loop spectrum of a whole system.
//!
//! Method (docs/controller-design.md): on the sliding manifold the integral sliding variable
//! keeps `s = vartheta x` decaying at rate lambda1, so the motion is the reduced local system
//! `z = (dP_tie, df, dP_m, dE)` driven by the "virtual input" dP_g = -K z, where vartheta =
//! [K_tie, K_f, K_m, K_E, 1, 0, 0] / B_g. K is the LQ-optimal gain of the area's own reduced
//! model with its neighbours as an infinite bus (Utkin and Young's optimal sliding surface),
//! computed from the discrete Riccati equation at min(control period, 10 ms) (see
//! [`design_surface`]). The LQ design guarantees the local sliding dynamics are stable at that
//! sampling; the interconnected closed loop is then checked by the spectrum of the exact discrete
//! closed loop ([`closed_loop_spectral_radius`]).

use nalgebra::{DMatrix, SMatrix, SVector};
use plant_node::model::INPUT_DIM;
use plant_node::model::{state_index, AreaModel, STATE_DIM};
use plant_node::stepper::{zoh_discretise, AreaStepper, ANGLE, PLANT_DIM};
use serde::{Deserialize, Serialize};

use crate::laws::LinearLaw;

/// LQ weights of the reduced sliding dynamics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurfaceDesign {
    pub q_tie_line: f64,
    pub q_frequency: f64,
    pub q_mechanical: f64,
    pub q_ace_integral: f64,
    pub r_governor: f64,
}

impl Default for SurfaceDesign {
    fn default() -> Self {
        SurfaceDesign {
            q_tie_line: 1e4,
            q_frequency: 1e4,
            q_mechanical: 0.0,
            q_ace_integral: 1e5,
            r_governor: 100.0,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DesignError {
    #[error("vartheta B is zero: the surface does not see the command")]
    SingularInputGain,
    #[error("the surface row has non-finite entries")]
    NonFinite,
    #[error("surface = \"explicit\" needs controller.gitsmc.surface_row (7 numbers)")]
    MissingSurfaceRow,
    #[error(
        "controller.gitsmc.design: the weights q_* must be finite and >= 0, r_governor finite \
         and > 0"
    )]
    InvalidWeights,
    #[error(
        "the Riccati iteration did not converge: the area's model (system.area.<i>: a zero \
         gain or time constant, say) leaves a mode of tie line, frequency, turbine and ACE \
         integral that the governor command cannot move"
    )]
    RiccatiDiverged,
    #[error("the model's governor has no input from the command")]
    NoGovernorInput,
    /// The area's `controller.area.<i>` table does not make a configuration.
    #[error("{0}")]
    AreaOverride(String),
}

const REDUCED: [usize; 4] = [
    state_index::TIE_LINE,
    state_index::FREQUENCY,
    state_index::MECHANICAL,
    state_index::ACE_INTEGRAL,
];

/// The LQ-optimal surface row of `nominal`, normalised so that vartheta B = 1.
pub fn design_surface(
    nominal: &AreaModel,
    design: &SurfaceDesign,
    period_s: f64,
) -> Result<SVector<f64, STATE_DIM>, DesignError> {
    let b_g = nominal.b[state_index::GOVERNOR];
    if b_g == 0.0 {
        return Err(DesignError::NoGovernorInput);
    }
    let mut a = SMatrix::<f64, 4, 4>::from_fn(|r, c| nominal.a[(REDUCED[r], REDUCED[c])]);
    let mut design = design.clone();
    if nominal.neighbours.is_empty() {
        // An isolated area has no tie-line dynamics: drop the flow from the design.
        for r in 0..4 {
            a[(r, 0)] = 0.0;
        }
        design.q_tie_line = 0.0;
    }
    let b = SMatrix::<f64, 4, 1>::from_fn(|r, _| nominal.a[(REDUCED[r], state_index::GOVERNOR)]);
    let q = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::<f64, 4>::new(
        design.q_tie_line,
        design.q_frequency,
        design.q_mechanical,
        design.q_ace_integral,
    ));
    // NaN weights must be refused too, hence the explicit finiteness checks.
    let r_ok = design.r_governor.is_finite() && design.r_governor > 0.0;
    if !r_ok || q.iter().any(|v| *v < 0.0 || !v.is_finite()) {
        return Err(DesignError::InvalidWeights);
    }
    // Capped at 10 ms: for a longer period the row is the 10 ms design (near the continuous-time
    // LQ surface), not the LQ optimum at the period run (docs/controller-design.md).
    let h = period_s.min(0.01);
    let (ad, bd) = zoh_discretise(&a, &b, h);
    // The continuous cost int z'Qz + r u^2 sampled at h.
    let k = dlqr(&ad, &bd, &(q * h), design.r_governor * h)?;
    let mut row = SVector::<f64, STATE_DIM>::zeros();
    for (j, &s) in REDUCED.iter().enumerate() {
        row[s] = k[j];
    }
    row[state_index::GOVERNOR] = 1.0;
    Ok(row / b_g)
}

/// Discrete LQR gain by Riccati value iteration (the system is small; iteration is robust).
fn dlqr(
    a: &SMatrix<f64, 4, 4>,
    b: &SMatrix<f64, 4, 1>,
    q: &SMatrix<f64, 4, 4>,
    r: f64,
) -> Result<SMatrix<f64, 1, 4>, DesignError> {
    let mut p = *q;
    for _ in 0..2_000_000 {
        let bp = b.transpose() * p;
        let s = r + (bp * b)[0];
        let k = (bp * a) / s;
        let next = q + a.transpose() * p * a - a.transpose() * p * b * k;
        let change = (next - p).amax() / next.amax().max(1e-300);
        p = next;
        if !p.iter().all(|v| v.is_finite()) {
            return Err(DesignError::RiccatiDiverged);
        }
        if change < 1e-13 {
            let bp = b.transpose() * p;
            return Ok((bp * a) / (r + (bp * b)[0]));
        }
    }
    Err(DesignError::RiccatiDiverged)
}

/// Largest closed loop whose spectrum [`closed_loop_spectral_radius`] is asked for: its real Schur
/// decomposition is dense and O(dim^3) (this machine: 0.6 s at 64 areas, 2.9 s at 128, about
/// 20 minutes at 1024), so above this the caller reports the radius as not computed.
pub const DENSE_SPECTRUM_MAX_STATES: usize = 2000;

/// States of the closed loop [`closed_loop_spectral_radius`] builds: the plants' 8 each plus
/// every law's own.
pub fn closed_loop_dimension(steppers: &[AreaStepper], laws: &[LinearLaw]) -> usize {
    PLANT_DIM * steppers.len() + laws.iter().map(|l| l.a.nrows()).sum::<usize>()
}

/// Spectral radius of the exact discrete closed loop: every area stepped as the simulator steps
/// it (tie-line flow re-anchored to the angles, own ZOH, neighbours' df held), every law as
/// linearised. Below 1 means the linear closed loop is asymptotically stable, apart from the
/// common angle of all areas (eigenvalue 1: only angle differences are physical), which is
/// removed here.
pub fn closed_loop_spectral_radius(steppers: &[AreaStepper], laws: &[LinearLaw]) -> f64 {
    const P: usize = PLANT_DIM;
    let n = steppers.len();
    let xi_sizes: Vec<usize> = laws.iter().map(|l| l.a.nrows()).collect();
    let dim = closed_loop_dimension(steppers, laws);
    let mut m = DMatrix::<f64>::zeros(dim, dim);
    let mut xi_offset = P * n;
    for (i, (stepper, law)) in steppers.iter().zip(laws).enumerate() {
        let (phi, gamma) = stepper.discretisation();
        let row0 = P * i;
        let neighbours = &stepper.model().neighbours;
        let nx = xi_sizes[i];
        for r in 0..P {
            for c in 0..P {
                if c == state_index::TIE_LINE && !neighbours.is_empty() {
                    // The step starts from the anchored flow gamma angle_i - sum c_j angle_j.
                    m[(row0 + r, row0 + ANGLE)] += phi[(r, c)] * stepper.own_coupling();
                    for nb in neighbours {
                        m[(row0 + r, P * nb.area + ANGLE)] -= phi[(r, c)] * nb.coupling_per_s;
                    }
                } else {
                    m[(row0 + r, row0 + c)] += phi[(r, c)];
                }
            }
            // mu = C xi + D x (the measured, not yet re-anchored, state).
            for c in 0..STATE_DIM {
                m[(row0 + r, row0 + c)] += gamma[(r, 0)] * law.d[(0, c)];
            }
            for c in 0..nx {
                m[(row0 + r, xi_offset + c)] += gamma[(r, 0)] * law.c[(0, c)];
            }
            for nb in neighbours {
                m[(row0 + r, P * nb.area + state_index::FREQUENCY)] +=
                    gamma[(r, INPUT_DIM - 1)] * nb.coupling_per_s;
            }
        }
        // xi(k+1) = A xi + B x_i
        for r in 0..nx {
            for c in 0..nx {
                m[(xi_offset + r, xi_offset + c)] = law.a[(r, c)];
            }
            for c in 0..STATE_DIM {
                m[(xi_offset + r, row0 + c)] = law.b[(r, c)];
            }
        }
        xi_offset += nx;
    }
    let Some(eig) = plant_node::analysis::eigenvalues(&m) else {
        return f64::NAN;
    };
    let mut moduli: Vec<f64> = eig.iter().map(|l| l.norm()).collect();
    if let Some(pos) = moduli
        .iter()
        .enumerate()
        .min_by(|(_, x), (_, y)| (*x - 1.0).abs().partial_cmp(&(*y - 1.0).abs()).unwrap())
        .map(|(i, _)| i)
    {
        moduli.remove(pos);
    }
    moduli.into_iter().fold(0.0, f64::max)
}
