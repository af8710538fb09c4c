//! Linear analysis of the interconnected plant: the full-system matrix, its spectrum, and an
//! exact coupled reference used to measure the per-area discretisation error.

use nalgebra::{DMatrix, DVector};

use crate::model::{state_index, SystemModel, DISTURBANCE_DIM, STATE_DIM};

/// The `7N x 7N` matrix of the interconnected plant with `mu = 0`.
pub fn open_loop_matrix(system: &SystemModel) -> DMatrix<f64> {
    let n = system.area_count();
    let mut a = DMatrix::<f64>::zeros(STATE_DIM * n, STATE_DIM * n);
    for (i, area) in system.areas.iter().enumerate() {
        a.view_mut((STATE_DIM * i, STATE_DIM * i), (STATE_DIM, STATE_DIM))
            .copy_from(&area.a);
        for nb in &area.neighbours {
            a[(
                STATE_DIM * i + state_index::TIE_LINE,
                STATE_DIM * nb.area + state_index::FREQUENCY,
            )] -= nb.coupling_per_s;
        }
    }
    a
}

/// Eigenvalues of a square matrix, from a real Schur decomposition with a bounded number of
/// iterations (nalgebra's unbounded default can loop forever on defective matrices); None when
/// it does not converge.
pub fn eigenvalues(a: &DMatrix<f64>) -> Option<Vec<nalgebra::Complex<f64>>> {
    let scale = a.amax().max(1.0);
    let schur = nalgebra::linalg::Schur::try_new(a.clone(), 1e-14 * scale, 100_000)?;
    Some(schur.complex_eigenvalues().iter().copied().collect())
}

/// Largest real part of the eigenvalues of a square matrix (NaN if they cannot be computed).
pub fn max_real_eigenvalue(a: &DMatrix<f64>) -> f64 {
    eigenvalues(a).map_or(f64::NAN, |e| {
        e.iter().map(|l| l.re).fold(f64::NEG_INFINITY, f64::max)
    })
}

/// Largest real part of the open-loop spectrum, ignoring the structural zero of the conserved
/// sum of tie-line flows (sum_i dP_tie,i' = 0 for any symmetric topology).
pub fn open_loop_growth_rate(system: &SystemModel) -> f64 {
    let a = open_loop_matrix(system);
    let Some(eig) = eigenvalues(&a) else {
        return f64::NAN;
    };
    let mut eig: Vec<f64> = eig.iter().map(|l| l.re).collect();
    eig.sort_by(|x, y| y.partial_cmp(x).unwrap());
    // Drop one eigenvalue closest to zero (the conserved mode).
    if let Some(pos) = eig
        .iter()
        .enumerate()
        .min_by(|(_, x), (_, y)| x.abs().partial_cmp(&y.abs()).unwrap())
        .map(|(i, _)| i)
    {
        eig.remove(pos);
    }
    eig.first().copied().unwrap_or(f64::NEG_INFINITY)
}

/// Exact ZOH of the *coupled* system (neighbour frequencies not held) with `mu = 0` and
/// disturbances held per step: the reference the per-area scheme is measured against.
pub struct CoupledReference {
    phi: DMatrix<f64>,
    gamma: DMatrix<f64>,
}

impl CoupledReference {
    pub fn new(system: &SystemModel, step_s: f64) -> Self {
        let n = system.area_count();
        let ns = STATE_DIM * n;
        let nd = DISTURBANCE_DIM * n;
        let a = open_loop_matrix(system);
        let mut aug = DMatrix::<f64>::zeros(ns + nd, ns + nd);
        aug.view_mut((0, 0), (ns, ns)).copy_from(&(a * step_s));
        for (i, area) in system.areas.iter().enumerate() {
            aug.view_mut(
                (STATE_DIM * i, ns + DISTURBANCE_DIM * i),
                (STATE_DIM, DISTURBANCE_DIM),
            )
            .copy_from(&(area.e * step_s));
        }
        let e = aug.exp();
        CoupledReference {
            phi: e.view((0, 0), (ns, ns)).into_owned(),
            gamma: e.view((0, ns), (ns, nd)).into_owned(),
        }
    }

    pub fn step(&self, x: &DVector<f64>, disturbances: &DVector<f64>) -> DVector<f64> {
        &self.phi * x + &self.gamma * disturbances
    }
}
