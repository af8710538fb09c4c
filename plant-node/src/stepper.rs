//! Discrete-time stepping of one area: the single code path of the in-process simulator and of
//! the plant node.
//!
//! Scheme: with every nonlinearity off (the default) the area's linear dynamics are discretised
//! exactly under a zero-order hold of its inputs (`Phi = e^{A' h}`, `Gamma = int_0^h e^{A' s} ds G`,
//! from the matrix exponential of the augmented matrix `[[A', G], [0, 0]] h`). The inputs held over
//! a step are the command, the three disturbances and the tie-line derivative
//! `2 pi sum_j T_ij (df_i - df_j)` formed from the frequencies of *both* ends at the start of the
//! step (so `A'` is `A` without its tie-line/frequency entry): a plant node knows nothing of its
//! neighbours but their sampled df, and sampling both ends alike keeps the physical invariant
//! `sum_i dP_tie,i = const` exact, which holding only the far end would break (and with it the
//! steady-state frequency). The tie-line row is thus forward Euler; that sampling is the only
//! discretisation error (first order in `h`), which the tests measure against a fine reference.
//! With a nonlinearity on, the area is integrated by classical RK4 with `rk4_substeps` substeps
//! per step, inputs held the same way.

use nalgebra::{DMatrix, SMatrix};
use serde::{Deserialize, Serialize};

use crate::model::{state_index, AreaModel, AreaState, INPUT_DIM, STATE_DIM};

/// Optional plant nonlinearities; all off by default.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Nonlinearities {
    /// Governor rate constraint |dP_g/dt| <= limit (pu/s); 0.0017 pu/s is 10 %/min.
    pub governor_rate_limit_pu_per_s: Option<f64>,
    /// Governor dead band on df (pu); 0.0006 pu is 0.036 Hz at 60 Hz.
    pub governor_deadband_pu: Option<f64>,
    /// Saturation |mu| <= limit (pu) applied by the plant to the received command.
    pub command_limit_pu: Option<f64>,
    /// RK4 substeps per step when a state nonlinearity is on.
    pub rk4_substeps: Option<u32>,
}

impl Nonlinearities {
    fn has_state_nonlinearity(&self) -> bool {
        self.governor_rate_limit_pu_per_s.is_some() || self.governor_deadband_pu.is_some()
    }
}

/// Inputs held over one step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepInput {
    pub command_pu: f64,
    pub load_pu: f64,
    pub pv_input_pu: f64,
    pub wind_input_pu: f64,
    /// `sum_j 2 pi T_ij df_j` over the neighbours, from their shared frequency deviations.
    pub neighbour_coupling: f64,
}

impl StepInput {
    fn vector(&self) -> SMatrix<f64, INPUT_DIM, 1> {
        SMatrix::<f64, INPUT_DIM, 1>::new(
            self.command_pu,
            self.load_pu,
            self.pv_input_pu,
            self.wind_input_pu,
            self.neighbour_coupling,
        )
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StepperError {
    #[error("step_s must be finite and in (0, 10] s, got {0}")]
    BadStep(f64),
    #[error("the model has a non-finite coefficient")]
    NonFiniteModel,
}

/// Steps one area forward by a fixed step.
#[derive(Debug, Clone)]
pub struct AreaStepper {
    model: AreaModel,
    step_s: f64,
    phi: SMatrix<f64, STATE_DIM, STATE_DIM>,
    gamma: SMatrix<f64, STATE_DIM, INPUT_DIM>,
    /// `A` without the tie-line row's own-frequency entry (that term is sampled like the far end).
    held_a: SMatrix<f64, STATE_DIM, STATE_DIM>,
    own_coupling: f64,
    input_matrix: SMatrix<f64, STATE_DIM, INPUT_DIM>,
    nonlinear: Nonlinearities,
}

impl AreaStepper {
    pub fn new(
        model: AreaModel,
        step_s: f64,
        nonlinear: Nonlinearities,
    ) -> Result<Self, StepperError> {
        if !(step_s.is_finite() && step_s > 0.0 && step_s <= 10.0) {
            return Err(StepperError::BadStep(step_s));
        }
        if model.a.iter().chain(model.b.iter()).any(|v| !v.is_finite()) {
            return Err(StepperError::NonFiniteModel);
        }
        let input_matrix = model.input_matrix();
        let own_coupling = model.a[(state_index::TIE_LINE, state_index::FREQUENCY)];
        let mut held = model.a;
        held[(state_index::TIE_LINE, state_index::FREQUENCY)] = 0.0;
        let (phi, gamma) = zoh_discretise(&held, &input_matrix, step_s);
        // Fold the sampled own frequency of the tie-line input into Phi.
        let mut phi_folded = phi;
        for r in 0..STATE_DIM {
            phi_folded[(r, state_index::FREQUENCY)] -= gamma[(r, INPUT_DIM - 1)] * own_coupling;
        }
        Ok(AreaStepper {
            model,
            step_s,
            phi: phi_folded,
            gamma,
            held_a: held,
            own_coupling,
            input_matrix,
            nonlinear,
        })
    }

    pub fn model(&self) -> &AreaModel {
        &self.model
    }

    /// `(Phi, Gamma)` of the linear step `x(k+1) = Phi x(k) + Gamma u(k)`; Gamma's columns follow
    /// [`StepInput`]'s order (the last one multiplies the neighbours' coupling `sum_j c_j df_j`).
    pub fn discretisation(
        &self,
    ) -> (
        SMatrix<f64, STATE_DIM, STATE_DIM>,
        SMatrix<f64, STATE_DIM, INPUT_DIM>,
    ) {
        (self.phi, self.gamma)
    }

    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// The command as the plant applies it (after the optional saturation).
    pub fn applied_command(&self, command_pu: f64) -> f64 {
        match self.nonlinear.command_limit_pu {
            Some(limit) => command_pu.clamp(-limit, limit),
            None => command_pu,
        }
    }

    /// `x(k+1)` from `x(k)` and the inputs held over the step.
    pub fn step(&self, x: &AreaState, input: &StepInput) -> AreaState {
        let mut input = *input;
        input.command_pu = self.applied_command(input.command_pu);
        if self.nonlinear.has_state_nonlinearity() {
            let n = self.nonlinear.rk4_substeps.unwrap_or(10).max(1);
            let h = self.step_s / n as f64;
            let mut u = input.vector();
            u[INPUT_DIM - 1] -= self.own_coupling * x[state_index::FREQUENCY];
            let mut x = *x;
            for _ in 0..n {
                let k1 = self.derivative(&x, &u);
                let k2 = self.derivative(&(x + k1 * (h / 2.0)), &u);
                let k3 = self.derivative(&(x + k2 * (h / 2.0)), &u);
                let k4 = self.derivative(&(x + k3 * h), &u);
                x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            x
        } else {
            self.phi * x + self.gamma * input.vector()
        }
    }

    /// The (possibly nonlinear) right-hand side with the inputs `u`.
    fn derivative(&self, x: &AreaState, u: &SMatrix<f64, INPUT_DIM, 1>) -> AreaState {
        use state_index::{FREQUENCY, GOVERNOR};
        let mut dx = self.held_a * x + self.input_matrix * u;
        if let Some(band) = self.nonlinear.governor_deadband_pu {
            // Replace the governor's view of df by its dead-banded value (no jump at the edges).
            let df = x[FREQUENCY];
            let banded = if df.abs() <= band {
                0.0
            } else {
                df - band * df.signum()
            };
            dx[GOVERNOR] += self.model.a[(GOVERNOR, FREQUENCY)] * (banded - df);
        }
        if let Some(limit) = self.nonlinear.governor_rate_limit_pu_per_s {
            dx[GOVERNOR] = dx[GOVERNOR].clamp(-limit, limit);
        }
        dx
    }
}

/// Exact zero-order-hold discretisation of `x' = A x + G u` over `h`.
pub fn zoh_discretise<const N: usize, const M: usize>(
    a: &SMatrix<f64, N, N>,
    g: &SMatrix<f64, N, M>,
    h: f64,
) -> (SMatrix<f64, N, N>, SMatrix<f64, N, M>) {
    let mut aug = DMatrix::<f64>::zeros(N + M, N + M);
    aug.view_mut((0, 0), (N, N)).copy_from(&(a * h));
    aug.view_mut((0, N), (N, M)).copy_from(&(g * h));
    let e = aug.exp();
    let phi = SMatrix::<f64, N, N>::from_fn(|r, c| e[(r, c)]);
    let gamma = SMatrix::<f64, N, M>::from_fn(|r, c| e[(r, N + c)]);
    (phi, gamma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets::Preset;

    #[test]
    fn zoh_matches_scalar_closed_form() {
        // x' = -2 x + 3 u: x(h) = e^{-2h} x0 + 3 (1 - e^{-2h}) / 2 u.
        let a = SMatrix::<f64, 1, 1>::new(-2.0);
        let g = SMatrix::<f64, 1, 1>::new(3.0);
        let h = 0.37;
        let (phi, gamma) = zoh_discretise(&a, &g, h);
        assert!((phi[0] - (-2.0 * h).exp()).abs() < 1e-14);
        assert!((gamma[0] - 1.5 * (1.0 - (-2.0 * h).exp())).abs() < 1e-14);
    }

    #[test]
    fn rejects_bad_step() {
        let sys = Preset::Ieee39FourArea.system();
        let m = sys.model.areas[0].clone();
        assert!(AreaStepper::new(m.clone(), 0.0, Nonlinearities::default()).is_err());
        assert!(AreaStepper::new(m, f64::NAN, Nonlinearities::default()).is_err());
    }

    #[test]
    fn rk4_path_agrees_with_exact_path_when_nonlinearities_are_inactive() {
        // A dead band of zero leaves the dynamics linear but forces the RK4 path.
        let sys = Preset::Ieee39FourArea.system();
        let m = sys.model.areas[0].clone();
        let exact = AreaStepper::new(m.clone(), 0.01, Nonlinearities::default()).unwrap();
        let nl = Nonlinearities {
            governor_deadband_pu: Some(0.0),
            rk4_substeps: Some(4),
            ..Default::default()
        };
        let rk4 = AreaStepper::new(m, 0.01, nl).unwrap();
        let input = StepInput {
            command_pu: 0.1,
            load_pu: 0.5,
            pv_input_pu: 0.25,
            wind_input_pu: 0.8,
            neighbour_coupling: 0.01,
        };
        let (mut xa, mut xb) = (AreaState::zeros(), AreaState::zeros());
        for _ in 0..500 {
            xa = exact.step(&xa, &input);
            xb = rk4.step(&xb, &input);
        }
        let err = (xa - xb).amax();
        assert!(err < 1e-8, "RK4 (h/4) vs exact ZOH differ by {err}");
    }

    #[test]
    fn rate_limit_bounds_the_governor_slope() {
        let sys = Preset::Ieee39FourArea.system();
        let m = sys.model.areas[0].clone();
        let nl = Nonlinearities {
            governor_rate_limit_pu_per_s: Some(0.0017),
            ..Default::default()
        };
        let s = AreaStepper::new(m, 0.1, nl).unwrap();
        let input = StepInput {
            load_pu: 1.0,
            ..Default::default()
        };
        let mut x = AreaState::zeros();
        for _ in 0..100 {
            let next = s.step(&x, &input);
            let slope = (next[state_index::GOVERNOR] - x[state_index::GOVERNOR]) / 0.1;
            assert!(slope.abs() <= 0.0017 + 1e-12, "slope {slope}");
            x = next;
        }
    }

    #[test]
    fn command_saturation_is_applied() {
        let sys = Preset::Ieee39FourArea.system();
        let nl = Nonlinearities {
            command_limit_pu: Some(0.2),
            ..Default::default()
        };
        let s = AreaStepper::new(sys.model.areas[0].clone(), 0.01, nl).unwrap();
        assert_eq!(s.applied_command(5.0), 0.2);
        assert_eq!(s.applied_command(-5.0), -0.2);
        assert_eq!(s.applied_command(0.1), 0.1);
    }
}
