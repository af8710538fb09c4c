//! Discrete-time stepping of one area: the single code path of the in-process simulator and of
//! the plant node.
//!
//! Scheme. Each area carries, besides its seven states, its angle deviation
//! `angle_i = int df_i dt` (pu*s). At the start of every step the tie-line flow is re-anchored to
//! the physical relation `dP_tie,i = sum_j 2 pi T_ij (angle_i - angle_j)` from the angles shared
//! by the neighbours; both ends of a line then start the step from the same flow, and these
//! anchored flows sum to zero to rounding when every area uses the same angles (lockstep; in
//! realtime the neighbours' angles may be a few steps old: a bounded error, not a drift). The
//! flow that `step` returns, and that the plant records and sends as its measurement, is not
//! re-anchored: it is `Phi z + Gamma u` at the end of the step, integrated with the neighbours'
//! df held, so the two ends of a line differ by one step's hold error (paper scenario, 10 ms: max
//! |sum_i dP_tie,i| = 5.4e-5 pu, at t = 300.01 s; docs/paper-fidelity.md). Over the step, with
//! every nonlinearity off (the default), the area's 8-state linear dynamics (seven states and the
//! angle) are discretised exactly under a zero-order hold of the inputs (`Phi = e^{A h}`,
//! `Gamma = int_0^h e^{A s} ds G`, from the matrix exponential of `[[A, G], [0, 0]] h`); the
//! inputs held are the command, the three disturbances and the neighbours' frequency deviations
//! at the start of the step (a plant node knows nothing else of its neighbours). That hold is the
//! only discretisation error; the re-anchoring keeps it from accumulating in the flow, and the
//! error is second order in `h` (ratio 4.0 between 10 and 5 ms, for the anchored and the returned
//! flow alike); the tests measure it against a fine reference. With a nonlinearity on, the 8
//! states are integrated by classical RK4 with `rk4_substeps` substeps per step, inputs held the
//! same way.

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
    /// RK4 substeps per step when a state nonlinearity is on ([`DEFAULT_RK4_SUBSTEPS`] when
    /// absent).
    pub rk4_substeps: Option<u32>,
}

/// `rk4_substeps` when a scenario does not say: named so that the coordinator's complete
/// scenario file can write the value out.
pub const DEFAULT_RK4_SUBSTEPS: u32 = 10;

impl Nonlinearities {
    /// Whether the step integrates with RK4 (`rk4_substeps`) instead of the exact discretisation.
    pub fn has_state_nonlinearity(&self) -> bool {
        self.governor_rate_limit_pu_per_s.is_some() || self.governor_deadband_pu.is_some()
    }
}

/// An area's dynamic state: the seven model states and the angle deviation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    pub x: AreaState,
    /// `int df dt` (pu*s); only differences between areas are physical.
    pub angle_pu_s: f64,
}

impl Default for PlantState {
    fn default() -> Self {
        PlantState {
            x: AreaState::zeros(),
            angle_pu_s: 0.0,
        }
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
    /// `sum_j 2 pi T_ij angle_j` over the neighbours, from their shared angles.
    pub neighbour_angle_coupling: f64,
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
///
/// `repr(C)` keeps what every linear step reads (Phi, Gamma, the coupling weight, the step and
/// the nonlinearity switches) in one contiguous run of cache lines ahead of the cold model: a
/// thousand areas' hot parts then stream through the cache instead of missing line by line.
#[derive(Debug, Clone)]
#[repr(C)]
pub struct AreaStepper {
    phi: SMatrix<f64, PLANT_DIM, PLANT_DIM>,
    gamma: SMatrix<f64, PLANT_DIM, INPUT_DIM>,
    /// `sum_j 2 pi T_ij` of this area (its own weight in the tie-line flow).
    own_coupling: f64,
    step_s: f64,
    nonlinear: Nonlinearities,
    model: AreaModel,
    a8: SMatrix<f64, PLANT_DIM, PLANT_DIM>,
    g8: SMatrix<f64, PLANT_DIM, INPUT_DIM>,
}

/// Seven model states plus the angle.
pub const PLANT_DIM: usize = STATE_DIM + 1;
/// Index of the angle in the 8-state vector.
pub const ANGLE: usize = STATE_DIM;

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
        let mut a8 = SMatrix::<f64, PLANT_DIM, PLANT_DIM>::zeros();
        a8.fixed_view_mut::<STATE_DIM, STATE_DIM>(0, 0)
            .copy_from(&model.a);
        a8[(ANGLE, state_index::FREQUENCY)] = 1.0;
        let mut g8 = SMatrix::<f64, PLANT_DIM, INPUT_DIM>::zeros();
        g8.fixed_view_mut::<STATE_DIM, INPUT_DIM>(0, 0)
            .copy_from(&input_matrix);
        let (phi, gamma) = zoh_discretise(&a8, &g8, step_s);
        Ok(AreaStepper {
            model,
            step_s,
            phi,
            gamma,
            a8,
            g8,
            own_coupling,
            nonlinear,
        })
    }

    pub fn model(&self) -> &AreaModel {
        &self.model
    }

    /// `(Phi, Gamma)` of the linear 8-state step `z(k+1) = Phi z~(k) + Gamma u(k)` where `z~` is the
    /// state after re-anchoring its tie-line flow; Gamma's columns follow [`StepInput`]'s order.
    pub fn discretisation(
        &self,
    ) -> (
        SMatrix<f64, PLANT_DIM, PLANT_DIM>,
        SMatrix<f64, PLANT_DIM, INPUT_DIM>,
    ) {
        (self.phi, self.gamma)
    }

    /// `sum_j 2 pi T_ij` of this area.
    pub fn own_coupling(&self) -> f64 {
        self.own_coupling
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

    /// The tie-line flow both ends of this area's lines agree on, from the angles.
    pub fn anchored_tie_line(&self, own_angle_pu_s: f64, neighbour_angle_coupling: f64) -> f64 {
        self.own_coupling * own_angle_pu_s - neighbour_angle_coupling
    }

    /// `state(k+1)` from `state(k)` and the inputs held over the step.
    pub fn step(&self, state: &PlantState, input: &StepInput) -> PlantState {
        let mut z = SMatrix::<f64, PLANT_DIM, 1>::zeros();
        z.fixed_view_mut::<STATE_DIM, 1>(0, 0).copy_from(&state.x);
        z[ANGLE] = state.angle_pu_s;
        if !self.model.neighbours.is_empty() {
            z[state_index::TIE_LINE] =
                self.anchored_tie_line(state.angle_pu_s, input.neighbour_angle_coupling);
        }
        let mut u = input.vector();
        u[0] = self.applied_command(input.command_pu);
        let next = if self.nonlinear.has_state_nonlinearity() {
            let n = self
                .nonlinear
                .rk4_substeps
                .unwrap_or(DEFAULT_RK4_SUBSTEPS)
                .max(1);
            let h = self.step_s / n as f64;
            for _ in 0..n {
                let k1 = self.derivative(&z, &u);
                let k2 = self.derivative(&(z + k1 * (h / 2.0)), &u);
                let k3 = self.derivative(&(z + k2 * (h / 2.0)), &u);
                let k4 = self.derivative(&(z + k3 * h), &u);
                z += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            }
            z
        } else {
            self.phi * z + self.gamma * u
        };
        PlantState {
            x: next.fixed_view::<STATE_DIM, 1>(0, 0).into_owned(),
            angle_pu_s: next[ANGLE],
        }
    }

    /// The (possibly nonlinear) right-hand side with the inputs `u`.
    fn derivative(
        &self,
        z: &SMatrix<f64, PLANT_DIM, 1>,
        u: &SMatrix<f64, INPUT_DIM, 1>,
    ) -> SMatrix<f64, PLANT_DIM, 1> {
        use state_index::{FREQUENCY, GOVERNOR};
        let mut dz = self.a8 * z + self.g8 * u;
        if let Some(band) = self.nonlinear.governor_deadband_pu {
            // Replace the governor's view of df by its dead-banded value (no jump at the edges).
            let df = z[FREQUENCY];
            let banded = if df.abs() <= band {
                0.0
            } else {
                df - band * df.signum()
            };
            dz[GOVERNOR] += self.model.a[(GOVERNOR, FREQUENCY)] * (banded - df);
        }
        if let Some(limit) = self.nonlinear.governor_rate_limit_pu_per_s {
            dz[GOVERNOR] = dz[GOVERNOR].clamp(-limit, limit);
        }
        dz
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
            neighbour_angle_coupling: 0.02,
        };
        let (mut xa, mut xb) = (PlantState::default(), PlantState::default());
        for _ in 0..500 {
            xa = exact.step(&xa, &input);
            xb = rk4.step(&xb, &input);
        }
        let err = (xa.x - xb.x)
            .amax()
            .max((xa.angle_pu_s - xb.angle_pu_s).abs());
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
        let mut x = PlantState::default();
        for _ in 0..100 {
            let next = s.step(&x, &input);
            let slope = (next.x[state_index::GOVERNOR] - x.x[state_index::GOVERNOR]) / 0.1;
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
