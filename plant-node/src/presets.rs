//! Named model presets. Every number and every choice is explained in docs/paper-fidelity.md.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::model::{
    neighbours_of, state_index, AreaModel, AreaParams, StateMatrix, SystemModel, TieLine,
    DISTURBANCE_DIM, STATE_DIM,
};

/// A plant system: its local models, and the physical parameters where it was built from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantSystem {
    pub preset: String,
    /// Physical parameters per area (absent for a preset given as printed matrices).
    pub params: Option<Vec<AreaParams>>,
    pub tie_lines: Vec<TieLine>,
    pub model: SystemModel,
}

impl PlantSystem {
    pub fn from_params(preset: &str, params: Vec<AreaParams>, tie_lines: Vec<TieLine>) -> Self {
        let model = SystemModel::from_params(&params, &tie_lines);
        PlantSystem {
            preset: preset.to_string(),
            params: Some(params),
            tie_lines,
            model,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// Reconstructed from the paper's Tables 1 and 2 (the default).
    Ieee39FourArea,
    /// Appendix B's matrices exactly as printed, with physical tie-line coupling.
    PaperAppendixB,
    /// Two identical areas with typical textbook values.
    TwoAreaTextbook,
    /// Generated benchmark grid `sparse-random-<N>`: N areas, a random spanning tree plus N/2
    /// random extra lines (average degree about 3, seed fixed), parameters drawn within +-10 %
    /// of the ieee39-4area rows (see [`sparse_random_system`]).
    SparseRandom(usize),
}

/// Name prefix of the generated [`Preset::SparseRandom`] grids (`sparse-random-64`, ...).
pub const SPARSE_RANDOM_PREFIX: &str = "sparse-random-";

pub const PRESET_NAMES: [&str; 3] = ["ieee39-4area", "paper-appendix-b", "two-area-textbook"];

impl Preset {
    pub fn from_name(name: &str) -> Option<Preset> {
        match name {
            "ieee39-4area" => Some(Preset::Ieee39FourArea),
            "paper-appendix-b" => Some(Preset::PaperAppendixB),
            "two-area-textbook" => Some(Preset::TwoAreaTextbook),
            other => other
                .strip_prefix(SPARSE_RANDOM_PREFIX)
                .and_then(|n| n.parse::<usize>().ok())
                .filter(|&n| (2..=100_000).contains(&n))
                .map(Preset::SparseRandom),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Preset::Ieee39FourArea => PRESET_NAMES[0],
            Preset::PaperAppendixB => PRESET_NAMES[1],
            Preset::TwoAreaTextbook => PRESET_NAMES[2],
            Preset::SparseRandom(n) => sparse_random_name(n),
        }
    }

    /// Physical parameters, for presets built from them.
    pub fn params(self) -> Option<Vec<AreaParams>> {
        match self {
            Preset::Ieee39FourArea => Some(ieee39_params()),
            Preset::TwoAreaTextbook => Some(two_area_params()),
            Preset::PaperAppendixB => None,
            Preset::SparseRandom(n) => Some(sparse_random_params(n)),
        }
    }

    pub fn tie_lines(self) -> Vec<TieLine> {
        match self {
            Preset::Ieee39FourArea | Preset::PaperAppendixB => ieee39_tie_lines(),
            Preset::TwoAreaTextbook => vec![line(0, 1, 0.0707)],
            Preset::SparseRandom(n) => sparse_random_tie_lines(n),
        }
    }

    pub fn system(self) -> PlantSystem {
        match self.params() {
            Some(params) => PlantSystem::from_params(self.name(), params, self.tie_lines()),
            None => appendix_b_system(),
        }
    }
}

fn line(a: usize, b: usize, t: f64) -> TieLine {
    TieLine {
        area_a: a,
        area_b: b,
        sync_coefficient_pu: t,
    }
}

/// Tie lines of Table 1 (T13, T23, T24, T34), 0-based.
fn ieee39_tie_lines() -> Vec<TieLine> {
    vec![
        line(0, 2, 1.3272),
        line(1, 2, 0.2959),
        line(1, 3, 0.6128),
        line(2, 3, 0.3959),
    ]
}

/// K_E of the reconstructed preset. The paper's K_E = 5 makes the tables' plant unstable on its
/// own (largest eigenvalue about +0.70 /s); see docs/paper-fidelity.md for the sweep behind 0.5.
pub const IEEE39_ACE_INTEGRAL_GAIN: f64 = 0.5;

fn ieee39_params() -> Vec<AreaParams> {
    // (H, R, T_t, T_g): H is the MVA-weighted inertia of each area's generators (Table 2, with
    // area 2's swapped beta/H fixed and area 3's repeated 6.6706 replaced by G4..G7's 5.8457);
    // R, T_t, T_g are Table 2's equivalents.
    let rows = [
        (10.0, 0.0471, 0.3742, 0.0804),
        (6.6706, 0.0528, 0.3766, 0.0760),
        (5.8457, 0.0486, 0.3862, 0.0750),
        (6.4515, 0.0487, 0.4070, 0.0798),
    ];
    rows.iter()
        .map(|&(h, r, tt, tg)| AreaParams {
            inertia_h_s: h,
            damping_d_pu: 1.0,
            droop_r_pu: r,
            bias_beta_pu: 1.0 + 1.0 / r,
            turbine_time_s: tt,
            turbine_gain: 1.0,
            governor_time_s: tg,
            governor_gain: 1.0,
            ace_integral_gain: IEEE39_ACE_INTEGRAL_GAIN,
            pv_time_s: 1.8,
            pv_gain: 1.0,
            wind_time_s: 1.5,
            wind_gain: 1.0,
        })
        .collect()
}

fn two_area_params() -> Vec<AreaParams> {
    let area = AreaParams {
        inertia_h_s: 5.0,
        damping_d_pu: 0.8,
        droop_r_pu: 0.05,
        bias_beta_pu: 0.8 + 1.0 / 0.05,
        turbine_time_s: 0.5,
        turbine_gain: 1.0,
        governor_time_s: 0.2,
        governor_gain: 1.0,
        ace_integral_gain: 0.3,
        pv_time_s: 1.8,
        pv_gain: 1.0,
        wind_time_s: 1.5,
        wind_gain: 1.0,
    };
    vec![area.clone(), area]
}

/// Appendix B as printed. Rows not printed there (disturbance inputs) follow the same printed
/// numbers: load enters df through the printed 1/(2H), PV and wind with gain 1 and the printed
/// 1/T. The tie-line rows are physical (neighbours' df, -2 pi T_ij), see docs/paper-fidelity.md.
fn appendix_b_system() -> PlantSystem {
    // (gamma, 1/(2H), 1/T_t, K_E beta, K_g/(R T_g), K_g/T_g in A, B entry, table beta)
    let printed = [
        (8.33, 5.0, 2.67, 11.15, 264.07, 12.43, 12.43, 22.2314),
        (5.70, 3.33, 2.65, 99.69, 279.36, 13.15, 13.15, 19.9394),
        (12.68, 2.92, 2.58, 107.88, 423.37, 13.33, 20.57, 21.5761),
        (6.33, 3.22, 2.45, 107.66, 257.31, 12.53, 12.53, 21.5339),
    ];
    let tie_lines = ieee39_tie_lines();
    let areas = printed
        .iter()
        .enumerate()
        .map(|(i, &(gamma, m, kt, keb, kgr, kg, b_entry, beta))| {
            use state_index::*;
            let mut a = StateMatrix::zeros();
            a[(TIE_LINE, FREQUENCY)] = gamma;
            a[(FREQUENCY, TIE_LINE)] = -m;
            a[(FREQUENCY, FREQUENCY)] = -m;
            a[(FREQUENCY, MECHANICAL)] = m;
            a[(FREQUENCY, PV)] = m;
            a[(FREQUENCY, WIND)] = m;
            a[(MECHANICAL, MECHANICAL)] = -kt;
            a[(MECHANICAL, GOVERNOR)] = kt;
            a[(ACE_INTEGRAL, TIE_LINE)] = 5.0;
            a[(ACE_INTEGRAL, FREQUENCY)] = keb;
            a[(GOVERNOR, FREQUENCY)] = -kgr;
            a[(GOVERNOR, ACE_INTEGRAL)] = -kg;
            a[(GOVERNOR, GOVERNOR)] = -kg;
            a[(PV, PV)] = -25.0;
            a[(WIND, WIND)] = -23.81;
            let mut b = SVector::<f64, STATE_DIM>::zeros();
            b[GOVERNOR] = b_entry;
            let mut e = SMatrix::<f64, STATE_DIM, DISTURBANCE_DIM>::zeros();
            e[(FREQUENCY, 0)] = -m;
            e[(PV, 1)] = 25.0;
            e[(WIND, 2)] = 23.81;
            AreaModel {
                a,
                b,
                e,
                neighbours: neighbours_of(i, &tie_lines),
                bias_beta_pu: beta,
            }
        })
        .collect();
    PlantSystem {
        preset: Preset::PaperAppendixB.name().to_string(),
        params: None,
        tie_lines,
        model: SystemModel { areas },
    }
}

/// `sparse-random-<n>` as a `&'static str` (one small leak per distinct `n`, cached).
fn sparse_random_name(n: usize) -> &'static str {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static NAMES: OnceLock<Mutex<HashMap<usize, &'static str>>> = OnceLock::new();
    let mut names = NAMES
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    names
        .entry(n)
        .or_insert_with(|| Box::leak(format!("{SPARSE_RANDOM_PREFIX}{n}").into_boxed_str()))
}

/// Seed of the generated grids: fixed, so `sparse-random-<n>` is the same grid everywhere.
const SPARSE_RANDOM_SEED: u64 = 0x5EED_1FC0;

/// A tiny deterministic generator (splitmix64), so the grid does not depend on a crate version.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// Area parameters of `sparse-random-<n>`: area i starts from ieee39-4area row `i mod 4` and
/// scales H, R, T_t and T_g by independent factors in [0.9, 1.1); beta stays D + 1/R.
fn sparse_random_params(n: usize) -> Vec<AreaParams> {
    let base = ieee39_params();
    let mut rng = SplitMix(SPARSE_RANDOM_SEED ^ 0xA11A);
    (0..n)
        .map(|i| {
            let mut p = base[i % base.len()].clone();
            p.inertia_h_s *= rng.range(0.9, 1.1);
            p.droop_r_pu *= rng.range(0.9, 1.1);
            p.turbine_time_s *= rng.range(0.9, 1.1);
            p.governor_time_s *= rng.range(0.9, 1.1);
            p.bias_beta_pu = p.damping_d_pu + 1.0 / p.droop_r_pu;
            p
        })
        .collect()
}

/// Tie lines of `sparse-random-<n>`: a random spanning tree (area i >= 1 joins a uniformly drawn
/// earlier area) plus `n / 2` extra lines between distinct, not yet connected areas, so the
/// average degree is about 3. T_ij is drawn in [0.3, 1.33), the span of Table 1's values.
fn sparse_random_tie_lines(n: usize) -> Vec<TieLine> {
    use std::collections::HashSet;
    let mut rng = SplitMix(SPARSE_RANDOM_SEED ^ n as u64);
    let mut seen: HashSet<(usize, usize)> = HashSet::new();
    let mut lines = Vec::with_capacity(n + n / 2);
    let mut add = |a: usize, b: usize, rng: &mut SplitMix, lines: &mut Vec<TieLine>| {
        let key = (a.min(b), a.max(b));
        if a != b && seen.insert(key) {
            lines.push(line(key.0, key.1, rng.range(0.3, 1.33)));
            true
        } else {
            false
        }
    };
    for i in 1..n {
        let j = rng.below(i);
        add(i, j, &mut rng, &mut lines);
    }
    let extra = n / 2;
    let mut added = 0;
    let mut attempts = 0;
    while added < extra && attempts < 100 * n {
        attempts += 1;
        let (a, b) = (rng.below(n), rng.below(n));
        if add(a, b, &mut rng, &mut lines) {
            added += 1;
        }
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_is_d_plus_inverse_droop() {
        for p in ieee39_params() {
            assert!((p.bias_beta_pu - (p.damping_d_pu + 1.0 / p.droop_r_pu)).abs() < 1e-12);
        }
        let betas: Vec<f64> = ieee39_params().iter().map(|p| p.bias_beta_pu).collect();
        for (b, table) in betas.iter().zip([22.2314, 19.9394, 21.5761, 21.5339]) {
            assert!((b - table).abs() < 1e-3, "{b} vs Table 2's {table}");
        }
    }

    #[test]
    fn reconstructed_gamma_matches_appendix_b_row_one() {
        let sys = Preset::Ieee39FourArea.system();
        for (area, printed) in sys.model.areas.iter().zip([8.33, 5.70, 12.68, 6.33]) {
            let gamma = area.a[(state_index::TIE_LINE, state_index::FREQUENCY)];
            assert!((gamma - printed).abs() < 0.01, "{gamma} vs {printed}");
        }
    }

    #[test]
    fn every_preset_builds_and_names_round_trip() {
        for name in PRESET_NAMES {
            let p = Preset::from_name(name).unwrap();
            assert_eq!(p.name(), name);
            let sys = p.system();
            assert!(sys.model.area_count() >= 2);
            for a in &sys.model.areas {
                assert!(!a.neighbours.is_empty());
            }
        }
        assert!(Preset::from_name("nope").is_none());
    }

    #[test]
    fn sparse_random_is_connected_sparse_and_reproducible() {
        let p = Preset::from_name("sparse-random-64").unwrap();
        assert_eq!(p, Preset::SparseRandom(64));
        assert_eq!(p.name(), "sparse-random-64");
        assert!(Preset::from_name("sparse-random-1").is_none());
        assert!(Preset::from_name("sparse-random-x").is_none());
        let sys = p.system();
        assert_eq!(sys.model.area_count(), 64);
        assert_eq!(sys, Preset::SparseRandom(64).system());
        let degree = 2.0 * sys.tie_lines.len() as f64 / 64.0;
        assert!((2.5..=3.5).contains(&degree), "average degree {degree}");
        // Connected: a flood fill from area 0 reaches every area.
        let mut reached = [false; 64];
        let mut stack = vec![0usize];
        while let Some(a) = stack.pop() {
            if !std::mem::replace(&mut reached[a], true) {
                stack.extend(sys.model.areas[a].neighbours.iter().map(|n| n.area));
            }
        }
        assert!(reached.iter().all(|&r| r));
    }
}
