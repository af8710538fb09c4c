//! Disturbance schedules: piecewise-constant steps per area for load, PV input and wind input,
//! time-series profiles (linear or held between samples), and optional zero-mean Gaussian
//! noise with a seed; all three add.
//!
//! Noise is drawn every `sample_period_s` and held, from a counter-based generator (a hash of
//! seed, area, channel and sample index), so any step's value can be computed on its own, by any
//! process, in any order: the coordinator's blocks and the simulator see identical numbers.

use controller_node::impairment::{splitmix64, unit_open};

use std::sync::Arc;

use crate::scenario::{DisturbanceSection, Interpolation, NoiseSection, ProfileSpec, StepEvent};

/// Values held over one step: load, PV input, wind input (pu).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DisturbanceValue {
    pub load_pu: f64,
    pub pv_input_pu: f64,
    pub wind_input_pu: f64,
}

#[derive(Debug, Clone)]
struct Step {
    from_s: f64,
    until_s: f64,
    value_pu: f64,
}

/// A profile's samples (shared by the areas an `"all"` profile drives).
#[derive(Debug)]
struct Profile {
    times_s: Vec<f64>,
    values_pu: Vec<f64>,
    hold: bool,
}

impl Profile {
    fn of(spec: &ProfileSpec) -> Profile {
        // Checked at load: at least two samples of two finite numbers, times increasing.
        Profile {
            times_s: spec.samples.iter().map(|s| s[0]).collect(),
            values_pu: spec.samples.iter().map(|s| s[1]).collect(),
            hold: spec.interpolation == Interpolation::Hold,
        }
    }

    fn first_s(&self) -> f64 {
        self.times_s[0]
    }

    fn last_s(&self) -> f64 {
        self.times_s[self.times_s.len() - 1]
    }

    /// The value at a step's start: on [first, last), 0 outside (half open, like a step).
    /// `t_edge` (the start nudged inside, as for the steps) picks the span and the samples
    /// around it; `t` itself is interpolated, so a step on a sample reads its value exactly.
    fn at(&self, t_edge: f64, t: f64) -> f64 {
        if !(t_edge >= self.first_s() && t_edge < self.last_s()) {
            return 0.0;
        }
        // The last sample at or before t_edge; t_edge < last, so there is one after it.
        let i = self.times_s.partition_point(|x| *x <= t_edge) - 1;
        let (t0, v0) = (self.times_s[i], self.values_pu[i]);
        if self.hold {
            return v0;
        }
        let (t1, v1) = (self.times_s[i + 1], self.values_pu[i + 1]);
        let fraction = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        v0 + (v1 - v0) * fraction
    }
}

#[derive(Debug, Clone)]
pub struct DisturbanceSchedule {
    step_s: f64,
    /// [area][channel] -> steps
    steps: Vec<[Vec<Step>; 3]>,
    /// [area][channel] -> profiles
    profiles: Vec<[Vec<Arc<Profile>>; 3]>,
    noise: NoiseSection,
}

impl DisturbanceSchedule {
    pub fn new(section: &DisturbanceSection, areas: usize, step_s: f64) -> Self {
        let mut profiles: Vec<[Vec<Arc<Profile>>; 3]> =
            (0..areas).map(|_| Default::default()).collect();
        for spec in &section.profile {
            let profile = Arc::new(Profile::of(spec));
            for (area, slot) in profiles.iter_mut().enumerate() {
                if spec.area.includes(area) {
                    slot[spec.kind.channel()].push(Arc::clone(&profile));
                }
            }
        }
        let mut steps: Vec<[Vec<Step>; 3]> = (0..areas).map(|_| Default::default()).collect();
        for (channel, events) in [&section.load, &section.pv, &section.wind]
            .iter()
            .enumerate()
        {
            for ev in events.iter() {
                for (area, slot) in steps.iter_mut().enumerate() {
                    if ev.area.includes(area) {
                        slot[channel].push(step_of(ev));
                    }
                }
            }
        }
        DisturbanceSchedule {
            step_s,
            steps,
            profiles,
            noise: section.noise.clone(),
        }
    }

    /// The value applied over step `k` (time `k * step_s`).
    pub fn at_step(&self, area: usize, k: u64) -> DisturbanceValue {
        // Evaluated at the step's start time; a tiny offset keeps k*h exactly on an edge inside.
        let t = k as f64 * self.step_s + 1e-9 * self.step_s;
        let mut v = [0.0; 3];
        for (channel, slot) in v.iter_mut().enumerate() {
            *slot = self.steps[area][channel]
                .iter()
                .filter(|s| s.from_s <= t && t < s.until_s)
                .map(|s| s.value_pu)
                .sum();
            for p in &self.profiles[area][channel] {
                *slot += p.at(t, k as f64 * self.step_s);
            }
        }
        if self.noise.enabled {
            let j = (t / self.noise.sample_period_s).floor() as u64;
            let stds = [
                self.noise.load_std_pu,
                self.noise.pv_std_pu,
                self.noise.wind_std_pu,
            ];
            for (channel, slot) in v.iter_mut().enumerate() {
                if stds[channel] > 0.0 {
                    *slot += stds[channel]
                        * standard_normal(self.noise.seed, area as u64, channel as u64, j);
                }
            }
        }
        DisturbanceValue {
            load_pu: v[0],
            pv_input_pu: v[1],
            wind_input_pu: v[2],
        }
    }

    /// Steps at or after which area `area`'s value may differ from step `after`'s: every step
    /// within one of an edge (k h + 1e-9 h can round either way), the first one above `after`.
    fn next_change_after(&self, area: usize, after: u64) -> u64 {
        if self.noise.enabled {
            return after + 1;
        }
        let next = after.saturating_add(1) as f64 * self.step_s;
        // A profile may change at every step between its first sample and its last (one step
        // of margin on either side for the rounding of k h).
        let profiles = self.profiles[area].iter().flatten();
        if profiles
            .clone()
            .any(|p| next >= p.first_s() - self.step_s && next <= p.last_s() + self.step_s)
        {
            return after + 1;
        }
        let profile_edges = profiles.flat_map(|p| [p.first_s(), p.last_s()]);
        self.steps[area]
            .iter()
            .flatten()
            .flat_map(|s| [s.from_s, s.until_s])
            .chain(profile_edges)
            .filter(|e| e.is_finite())
            .flat_map(|e| {
                let c = (e / self.step_s).round().max(0.0) as u64;
                [c.saturating_sub(1), c, c + 1]
            })
            .filter(|&k| k > after)
            .min()
            .unwrap_or(u64::MAX)
    }

    /// Times (s) at which any scheduled step or profile begins or ends, sorted.
    pub fn event_times(&self) -> Vec<f64> {
        let profile_edges = self
            .profiles
            .iter()
            .flat_map(|a| a.iter().flatten())
            .flat_map(|p| [p.first_s(), p.last_s()]);
        let mut t: Vec<f64> = self
            .steps
            .iter()
            .flat_map(|a| a.iter().flatten())
            .flat_map(|s| [s.from_s, s.until_s])
            .chain(profile_edges)
            .filter(|t| t.is_finite())
            .collect();
        t.sort_by(|a, b| a.partial_cmp(b).unwrap());
        t.dedup();
        t
    }
}

/// Reads a schedule step by step in increasing order: [`DisturbanceSchedule::at_step`] is
/// evaluated only at steps next to an edge (or every step with noise), and held in between.
///
/// Why: `at_step` walks the area's event lists every call; at a thousand areas those lists
/// are several cache lines per area and step. The values are `at_step`'s own, bit for bit.
#[derive(Debug, Clone)]
pub struct DisturbanceCursor {
    /// Per area: the value and the first step it may no longer hold for.
    held: Vec<(DisturbanceValue, u64)>,
}

impl DisturbanceCursor {
    pub fn new(schedule: &DisturbanceSchedule) -> Self {
        DisturbanceCursor {
            held: (0..schedule.steps.len())
                .map(|area| {
                    (
                        schedule.at_step(area, 0),
                        schedule.next_change_after(area, 0),
                    )
                })
                .collect(),
        }
    }

    /// `schedule.at_step(area, k)`; for each area, `k` must not decrease between calls.
    pub fn at_step(
        &mut self,
        schedule: &DisturbanceSchedule,
        area: usize,
        k: u64,
    ) -> DisturbanceValue {
        let (value, until) = &mut self.held[area];
        if k >= *until {
            *value = schedule.at_step(area, k);
            *until = schedule.next_change_after(area, k);
        }
        *value
    }
}

fn step_of(ev: &StepEvent) -> Step {
    Step {
        from_s: ev.from_s,
        until_s: ev.until_s.unwrap_or(f64::INFINITY),
        value_pu: ev.value_pu,
    }
}

/// A standard normal sample determined by its coordinates (Box-Muller on two hashed uniforms).
pub fn standard_normal(seed: u64, area: u64, channel: u64, index: u64) -> f64 {
    let key = splitmix64(seed ^ splitmix64(area ^ splitmix64(channel ^ splitmix64(index))));
    let u1 = unit_open(splitmix64(key));
    let u2 = unit_open(splitmix64(key ^ 0xA5A5_A5A5_A5A5_A5A5));
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{AreaSelector, DisturbanceKind};

    fn ev(area: AreaSelector, from: f64, until: Option<f64>, v: f64) -> StepEvent {
        StepEvent {
            area,
            from_s: from,
            until_s: until,
            value_pu: v,
        }
    }

    #[test]
    fn steps_are_half_open_and_add() {
        let section = DisturbanceSection {
            load: vec![
                ev(AreaSelector::One(1), 1.0, Some(2.0), 0.5),
                ev(AreaSelector::Named("all".into()), 1.5, None, 0.25),
            ],
            ..Default::default()
        };
        let s = DisturbanceSchedule::new(&section, 2, 0.5);
        let load = |a, k| s.at_step(a, k).load_pu;
        assert_eq!(load(0, 1), 0.0); // t = 0.5
        assert_eq!(load(0, 2), 0.5); // t = 1.0: the step has begun
        assert_eq!(load(0, 3), 0.75); // t = 1.5
        assert_eq!(load(0, 4), 0.25); // t = 2.0: the first step has ended
        assert_eq!(load(1, 3), 0.25);
        assert_eq!(s.event_times(), vec![1.0, 1.5, 2.0]);
    }

    fn profile(
        area: AreaSelector,
        kind: DisturbanceKind,
        samples: &[(f64, f64)],
        interpolation: Interpolation,
    ) -> ProfileSpec {
        ProfileSpec {
            kind,
            area,
            file: None,
            samples: samples.iter().map(|&(t, v)| vec![t, v]).collect(),
            interpolation,
        }
    }

    #[test]
    fn profiles_interpolate_or_hold_on_their_span_and_add_to_the_steps() {
        let samples = [(1.0, 0.0), (2.0, 1.0), (4.0, -1.0)];
        let section = DisturbanceSection {
            pv: vec![ev(AreaSelector::One(1), 0.0, None, 0.5)],
            profile: vec![
                profile(
                    AreaSelector::One(1),
                    DisturbanceKind::Pv,
                    &samples,
                    Interpolation::Linear,
                ),
                profile(
                    AreaSelector::Named("all".into()),
                    DisturbanceKind::Wind,
                    &samples,
                    Interpolation::Hold,
                ),
            ],
            ..Default::default()
        };
        let s = DisturbanceSchedule::new(&section, 2, 0.25);
        let pv = |a, k| s.at_step(a, k).pv_input_pu;
        let wind = |a, k| s.at_step(a, k).wind_input_pu;
        // Before the first sample only the step; then the line; 0 from the last sample on.
        assert_eq!(pv(0, 3), 0.5); // t = 0.75
        assert_eq!(pv(0, 4), 0.5); // t = 1.0: the first sample's value, 0
        assert!((pv(0, 6) - 1.0).abs() < 1e-8); // t = 1.5: halfway to 1.0
        assert!((pv(0, 8) - 1.5).abs() < 1e-8); // t = 2.0: the second sample
        assert!((pv(0, 12) - 0.5).abs() < 1e-8); // t = 3.0: halfway down to -1
        assert_eq!(pv(0, 16), 0.5); // t = 4.0: past the span
        assert_eq!(pv(1, 8), 0.0); // the PV profile is area 1's alone
                                   // Held: each sample's value until the next.
        for a in 0..2 {
            assert_eq!(wind(a, 3), 0.0);
            assert_eq!(wind(a, 4), 0.0);
            assert_eq!(wind(a, 7), 0.0); // t = 1.75
            assert_eq!(wind(a, 8), 1.0); // t = 2.0
            assert_eq!(wind(a, 15), 1.0); // t = 3.75
            assert_eq!(wind(a, 16), 0.0); // t = 4.0
        }
        assert_eq!(s.event_times(), vec![0.0, 1.0, 4.0]);
    }

    #[test]
    fn cursor_reads_exactly_what_at_step_gives() {
        // Edges on, next to and between step boundaries (0.1 is not exact in binary).
        let section = DisturbanceSection {
            load: vec![
                ev(AreaSelector::One(1), 0.3, Some(0.7), 0.5),
                ev(AreaSelector::Named("all".into()), 0.1 * 3.0, None, 0.25),
                ev(AreaSelector::One(2), 1.234_567, Some(1.234_568), -0.125),
            ],
            pv: vec![ev(AreaSelector::One(2), 2.0 / 3.0, Some(1.9999999999), 0.1)],
            profile: vec![
                profile(
                    AreaSelector::One(3),
                    DisturbanceKind::Wind,
                    &[(0.35, 0.0), (0.9, 1.0), (1.3, 0.2)],
                    Interpolation::Linear,
                ),
                profile(
                    AreaSelector::Named("all".into()),
                    DisturbanceKind::Load,
                    &[(2.05, 0.1), (2.5, -0.1), (2.7, 0.0)],
                    Interpolation::Hold,
                ),
            ],
            ..Default::default()
        };
        for step_s in [0.1, 0.01, 1e-3 / 3.0] {
            let s = DisturbanceSchedule::new(&section, 3, step_s);
            let mut cursor = DisturbanceCursor::new(&s);
            let steps = (3.0 / step_s) as u64;
            let mut changes = 0;
            for k in 0..steps {
                for area in 0..3 {
                    let want = s.at_step(area, k);
                    if k > 0 && want != s.at_step(area, k - 1) {
                        changes += 1;
                    }
                    assert_eq!(cursor.at_step(&s, area, k), want, "area {area} step {k}");
                }
            }
            assert!(changes >= 6, "the schedule must change values ({changes})");
        }
    }

    #[test]
    fn noise_is_zero_mean_unit_variance_and_reproducible() {
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|j| standard_normal(7, 1, 0, j)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "variance {var}");
        assert_eq!(standard_normal(7, 1, 0, 5), standard_normal(7, 1, 0, 5));
        assert_ne!(standard_normal(7, 1, 0, 5), standard_normal(8, 1, 0, 5));
        assert_ne!(standard_normal(7, 1, 0, 5), standard_normal(7, 2, 0, 5));
    }
}
