//! The continuous-time area model of the paper (its equation 1), written once for every user of it.
//!
//! State order (the paper's `x_i`): tie-line flow, frequency deviation, mechanical power,
//! ACE integral `dE`, governor output, PV output, wind output. All in per-unit.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Number of states of one area.
pub const STATE_DIM: usize = 7;
/// Disturbance inputs of one area: load, PV irradiance input, wind input.
pub const DISTURBANCE_DIM: usize = 3;

/// Indices into an area's state vector.
pub mod state_index {
    pub const TIE_LINE: usize = 0;
    pub const FREQUENCY: usize = 1;
    pub const MECHANICAL: usize = 2;
    pub const ACE_INTEGRAL: usize = 3;
    pub const GOVERNOR: usize = 4;
    pub const PV: usize = 5;
    pub const WIND: usize = 6;
    /// Column names, in state order, as they appear in CSV headers and reports.
    pub const NAMES: [&str; super::STATE_DIM] = [
        "tie_line_pu",
        "frequency_pu",
        "mechanical_pu",
        "ace_integral_pu",
        "governor_pu",
        "pv_pu",
        "wind_pu",
    ];
}

pub type AreaState = SVector<f64, STATE_DIM>;
pub type StateMatrix = SMatrix<f64, STATE_DIM, STATE_DIM>;

/// Physical parameters of one control area (the paper's Tables 1 and 2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AreaParams {
    /// Equivalent inertia constant H (s).
    pub inertia_h_s: f64,
    /// Load damping D (pu power / pu frequency).
    pub damping_d_pu: f64,
    /// Governor speed droop R (pu frequency / pu power).
    pub droop_r_pu: f64,
    /// Frequency bias beta of the ACE (pu power / pu frequency).
    pub bias_beta_pu: f64,
    /// Turbine time constant T_t (s).
    pub turbine_time_s: f64,
    /// Turbine gain K_t.
    pub turbine_gain: f64,
    /// Governor time constant T_g (s).
    pub governor_time_s: f64,
    /// Governor gain K_g.
    pub governor_gain: f64,
    /// Gain K_E of the area's own ACE integrator dE (1/s).
    pub ace_integral_gain: f64,
    /// PV time constant T_PV (s) and gain K_PV.
    pub pv_time_s: f64,
    pub pv_gain: f64,
    /// Wind-turbine time constant T_WT (s) and gain K_WT.
    pub wind_time_s: f64,
    pub wind_gain: f64,
}

/// A symmetric tie line between two areas (0-based indices) with synchronising coefficient T_ij.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TieLine {
    pub area_a: usize,
    pub area_b: usize,
    /// Synchronising torque coefficient T_ij (pu power / rad).
    pub sync_coefficient_pu: f64,
}

/// One neighbour of an area, as seen by that area: its index and 2*pi*T_ij, the weight of the
/// neighbour's frequency deviation in this area's tie-line derivative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Neighbour {
    /// 0-based, `area_index` in files (areas a user reads count from 1).
    #[serde(rename = "area_index")]
    pub area: usize,
    pub coupling_per_s: f64,
}

/// The linear local model of one area: `x' = A x + b mu + E d - e_tie * sum_j c_j df_j`.
///
/// `A` holds only local terms (the paper's A_i); neighbours enter through their frequency
/// deviations alone, so a plant node needs nothing of its neighbours but their `df`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AreaModel {
    pub a: StateMatrix,
    pub b: SVector<f64, STATE_DIM>,
    /// Disturbance input matrix (columns: load, PV input, wind input), the paper's psi_i.
    pub e: SMatrix<f64, STATE_DIM, DISTURBANCE_DIM>,
    pub neighbours: Vec<Neighbour>,
    /// Frequency bias used to form ACE = beta df + dP_tie.
    pub bias_beta_pu: f64,
}

impl AreaModel {
    /// Builds the paper's equation (1) for `area` from physical parameters and the topology.
    pub fn from_params(area: usize, params: &AreaParams, tie_lines: &[TieLine]) -> Self {
        let neighbours = neighbours_of(area, tie_lines);
        let gamma: f64 = neighbours.iter().map(|n| n.coupling_per_s).sum();
        let p = params;
        let m = 1.0 / (2.0 * p.inertia_h_s);
        let kt = p.turbine_gain / p.turbine_time_s;
        let kg = p.governor_gain / p.governor_time_s;
        use state_index::*;
        let mut a = StateMatrix::zeros();
        a[(TIE_LINE, FREQUENCY)] = gamma;
        a[(FREQUENCY, TIE_LINE)] = -m;
        a[(FREQUENCY, FREQUENCY)] = -p.damping_d_pu * m;
        a[(FREQUENCY, MECHANICAL)] = m;
        a[(FREQUENCY, PV)] = m;
        a[(FREQUENCY, WIND)] = m;
        a[(MECHANICAL, MECHANICAL)] = -kt;
        a[(MECHANICAL, GOVERNOR)] = kt;
        a[(ACE_INTEGRAL, TIE_LINE)] = p.ace_integral_gain;
        a[(ACE_INTEGRAL, FREQUENCY)] = p.ace_integral_gain * p.bias_beta_pu;
        a[(GOVERNOR, FREQUENCY)] = -kg / p.droop_r_pu;
        a[(GOVERNOR, ACE_INTEGRAL)] = -kg;
        a[(GOVERNOR, GOVERNOR)] = -kg;
        a[(PV, PV)] = -1.0 / p.pv_time_s;
        a[(WIND, WIND)] = -1.0 / p.wind_time_s;
        let mut b = SVector::<f64, STATE_DIM>::zeros();
        b[GOVERNOR] = kg;
        let mut e = SMatrix::<f64, STATE_DIM, DISTURBANCE_DIM>::zeros();
        e[(FREQUENCY, 0)] = -m;
        e[(PV, 1)] = p.pv_gain / p.pv_time_s;
        e[(WIND, 2)] = p.wind_gain / p.wind_time_s;
        AreaModel {
            a,
            b,
            e,
            neighbours,
            bias_beta_pu: p.bias_beta_pu,
        }
    }

    /// `sum_j c_j df_j`: the whole influence of the neighbours on this area.
    pub fn neighbour_coupling(&self, frequency_of: impl Fn(usize) -> f64) -> f64 {
        self.neighbours
            .iter()
            .map(|n| n.coupling_per_s * frequency_of(n.area))
            .sum()
    }

    /// Input matrix of the exogenous-input vector `[mu, load, pv_in, wind_in, coupling]`.
    pub fn input_matrix(&self) -> SMatrix<f64, STATE_DIM, INPUT_DIM> {
        let mut g = SMatrix::<f64, STATE_DIM, INPUT_DIM>::zeros();
        g.set_column(0, &self.b);
        for k in 0..DISTURBANCE_DIM {
            g.set_column(1 + k, &self.e.column(k));
        }
        g[(state_index::TIE_LINE, INPUT_DIM - 1)] = -1.0;
        g
    }

    /// Area control error of a state.
    pub fn ace(&self, x: &AreaState) -> f64 {
        self.bias_beta_pu * x[state_index::FREQUENCY] + x[state_index::TIE_LINE]
    }
}

/// Length of the input vector of one area step: command, three disturbances, neighbour coupling.
pub const INPUT_DIM: usize = 5;

/// The neighbours of `area` in a symmetric topology.
pub fn neighbours_of(area: usize, tie_lines: &[TieLine]) -> Vec<Neighbour> {
    let mut out: Vec<Neighbour> = Vec::new();
    for line in tie_lines {
        let other = if line.area_a == area {
            line.area_b
        } else if line.area_b == area {
            line.area_a
        } else {
            continue;
        };
        let coupling = 2.0 * std::f64::consts::PI * line.sync_coefficient_pu;
        match out.iter_mut().find(|n| n.area == other) {
            // Parallel lines add their synchronising power.
            Some(n) => n.coupling_per_s += coupling,
            None => out.push(Neighbour {
                area: other,
                coupling_per_s: coupling,
            }),
        }
    }
    out.sort_by_key(|n| n.area);
    out
}

/// The whole interconnected system: one local model per area.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemModel {
    pub areas: Vec<AreaModel>,
}

impl SystemModel {
    pub fn from_params(params: &[AreaParams], tie_lines: &[TieLine]) -> Self {
        SystemModel {
            areas: params
                .iter()
                .enumerate()
                .map(|(i, p)| AreaModel::from_params(i, p, tie_lines))
                .collect(),
        }
    }

    pub fn area_count(&self) -> usize {
        self.areas.len()
    }
}

/// Signed power `sig(x)^a = sign(x) |x|^a`; `x.powf(a)` is NaN for negative `x`.
#[inline]
pub fn signed_power(x: f64, exponent: f64) -> f64 {
    if x == 0.0 {
        0.0
    } else {
        x.signum() * x.abs().powf(exponent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_power_is_odd_and_finite() {
        assert_eq!(signed_power(0.0, 1.7), 0.0);
        assert!((signed_power(4.0, 0.5) - 2.0).abs() < 1e-15);
        assert!((signed_power(-4.0, 0.5) + 2.0).abs() < 1e-15);
        for x in [-3.0, -1e-9, 1e-9, 2.5] {
            let y = signed_power(x, 1.7);
            assert!(y.is_finite());
            assert_eq!(y.signum(), x.signum());
            assert!((signed_power(-x, 1.7) + y).abs() < 1e-15);
        }
        // The plain powf would be NaN here: the reason the helper exists.
        assert!((-2.0f64).powf(1.7).is_nan());
    }

    #[test]
    fn neighbours_are_symmetric_and_parallel_lines_add() {
        let lines = vec![
            TieLine {
                area_a: 0,
                area_b: 1,
                sync_coefficient_pu: 0.5,
            },
            TieLine {
                area_a: 1,
                area_b: 0,
                sync_coefficient_pu: 0.25,
            },
        ];
        let n0 = neighbours_of(0, &lines);
        let n1 = neighbours_of(1, &lines);
        assert_eq!(n0.len(), 1);
        assert_eq!(n0[0].area, 1);
        assert!((n0[0].coupling_per_s - 2.0 * std::f64::consts::PI * 0.75).abs() < 1e-12);
        assert_eq!(n0[0].coupling_per_s, n1[0].coupling_per_s);
    }
}
