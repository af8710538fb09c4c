//! `montecarlo`: the plant's parameters drawn around the nominal, the controllers designed on
//! the nominal model.
//!
//! Sample s draws, for every area, H, D, R, T_t and T_g, and for every tie line T_ij, each as
//! nominal * (1 + P/100 * u) with u uniform in [-1, 1), from ChaCha8 seeded with `seed` on stream
//! s (so a sample does not depend on the number of samples or of threads). Every controller runs
//! on the same perturbed plant of a sample (paired comparison) with its laws built from the
//! scenario's nominal model (`sim::laws` on the unperturbed scenario), the plant steppers from
//! the perturbed one. Spread 0 reproduces `simulate` exactly.
//!
//! With `vary_seeds`, sample s also gets its own seeds for every impairment channel (the three
//! defaults and each area's own) and for the disturbance noise, hashed from (seed, s, which):
//! the Monte Carlo then spans the network's and the noise's draws too, or only them at spread
//! 0 (a loss rate's verdict over many loss patterns instead of one). Each sample lists those
//! seeds as `seed_overrides`, so `simulate --set <base_overrides> --set <each>` reruns it at
//! spread 0.

use anyhow::{bail, Context, Result};
use indicatif::ProgressBar;
use plant_node::model::{AreaParams, TieLine};
use plant_node::presets::PlantSystem;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::{metrics, par_map_until, ControllerChoice, RunMetrics, CONTROLLER_CHOICES};
use crate::scenario::Scenario;
use crate::sim::{laws, simulate_with, steppers};

#[derive(Debug, Clone)]
pub struct MonteCarloSpec {
    pub samples: usize,
    /// Half-width of the uniform draw, in percent of the nominal value.
    pub spread_percent: f64,
    pub controllers: Vec<ControllerChoice>,
    pub seed: u64,
    pub jobs: usize,
    /// Each sample draws its own impairment and noise seeds (module docs).
    pub vary_seeds: bool,
}

impl MonteCarloSpec {
    pub fn validate(&self) -> Result<()> {
        if self.samples == 0 || self.samples > 1_000_000 {
            bail!("--samples {}: must be in 1..=1000000", self.samples);
        }
        if !(self.spread_percent.is_finite() && (0.0..100.0).contains(&self.spread_percent)) {
            bail!(
                "--spread {}: must be in 0 <= P < 100 (percent)",
                self.spread_percent
            );
        }
        if self.controllers.is_empty() {
            bail!("--controller: give at least one controller ({CONTROLLER_CHOICES})");
        }
        Ok(())
    }
}

/// The multiplicative factors of one sample.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AreaFactors {
    pub inertia_h: f64,
    pub damping_d: f64,
    pub droop_r: f64,
    pub turbine_time: f64,
    pub governor_time: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Sample {
    pub index: usize,
    pub areas: Vec<AreaFactors>,
    /// One factor per tie line, in the preset's order.
    pub tie_lines: Vec<f64>,
    /// Per controller, in the spec's order.
    pub results: Vec<RunMetrics>,
    /// The sample's own impairment and noise seeds as `--set` overrides (with `vary_seeds`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub seed_overrides: Vec<String>,
}

/// Sample `index`'s seeds for every channel of `base`'s `[impairments]` (defaults and areas)
/// and for its noise where that is on, as overrides: each a hash of (seed, index, the field).
pub fn sample_seed_overrides(base: &Scenario, seed: u64, index: usize) -> Vec<String> {
    use controller_node::impairment::splitmix64;
    let imp = &base.file.impairments;
    let mut fields: Vec<String> = ["measurement", "command", "frequency"]
        .iter()
        .map(|ch| format!("impairments.{ch}.seed"))
        .collect();
    for (area, a) in &imp.area {
        for (ch, spec) in [
            ("measurement", &a.measurement),
            ("command", &a.command),
            ("frequency", &a.frequency),
        ] {
            if spec.is_some() {
                fields.push(format!("impairments.area.{area}.{ch}.seed"));
            }
        }
    }
    if base.file.disturbances.noise.enabled {
        fields.push("disturbances.noise.seed".into());
    }
    fields
        .into_iter()
        .map(|field| {
            // FNV-1a of the field's name, so that each field draws its own stream.
            let name = field.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
            });
            let value = splitmix64(seed ^ splitmix64(index as u64 ^ splitmix64(name)));
            // Within i64, which a TOML integer holds.
            format!("{field}={}", value >> 1)
        })
        .collect()
}

/// min, 5th percentile, median, 95th percentile, max (linear interpolation between order
/// statistics).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Spread {
    pub min: f64,
    pub p5: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let pos = p * (v.len() - 1) as f64;
            let (i, frac) = (pos.floor() as usize, pos - pos.floor());
            if i + 1 < v.len() {
                v[i] + frac * (v[i + 1] - v[i])
            } else {
                v[i]
            }
        };
        Some(Spread {
            min: v[0],
            p5: q(0.05),
            median: q(0.5),
            p95: q(0.95),
            max: v[v.len() - 1],
        })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ControllerSpread {
    pub controller: String,
    /// The run on the nominal plant.
    pub nominal: RunMetrics,
    pub samples: usize,
    pub stable: usize,
    pub fraction_stable: f64,
    /// Over the stable samples only (an unstable run's indices say only when it blew up).
    #[serde(rename = "ISE")]
    pub ise: Option<Spread>,
    #[serde(rename = "ITAE")]
    pub itae: Option<Spread>,
    pub peak_abs_df: Option<Spread>,
}

#[derive(Debug, Clone, Serialize)]
pub struct MonteCarloResult {
    pub schema: &'static str,
    pub scenario: String,
    /// Build, command line, start, the `--set` applied to every sample (crate::provenance).
    pub provenance: crate::provenance::Provenance,
    /// The `--set` the run was given (`provenance.overrides`), under every sample.
    pub base_overrides: Vec<String>,
    /// Samples planned (`--samples`).
    pub samples: usize,
    /// Samples that ran: `samples` unless interrupted (Ctrl-C), then the first this-many, and
    /// `summary` is over them.
    pub samples_done: usize,
    /// False when the run was interrupted before every sample ran.
    pub complete: bool,
    pub spread_percent: f64,
    pub seed: u64,
    /// Each sample ran with its own impairment and noise seeds (`Sample::seed_overrides`).
    pub vary_seeds: bool,
    pub parameters: &'static str,
    pub controllers: Vec<String>,
    pub stability_criterion: &'static str,
    pub summary: Vec<ControllerSpread>,
    pub runs: Vec<Sample>,
    pub wall_s: f64,
}

impl MonteCarloResult {
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "sample,controller,ISE,ITAE,IAE,peak_abs_df,stable,command_fallback_fraction",
        );
        let areas = self.runs.first().map_or(0, |r| r.areas.len());
        let lines = self.runs.first().map_or(0, |r| r.tie_lines.len());
        for a in 1..=areas {
            s.push_str(&format!(",H{a},D{a},R{a},Tt{a},Tg{a}"));
        }
        for l in 1..=lines {
            s.push_str(&format!(",T_line{l}"));
        }
        s.push('\n');
        use super::csv_f64 as f;
        for r in &self.runs {
            for (name, m) in self.controllers.iter().zip(&r.results) {
                s.push_str(&format!(
                    "{},{name},{},{},{},{},{},{}",
                    r.index,
                    f(m.ise),
                    f(m.itae),
                    f(m.iae),
                    f(m.peak_abs_df),
                    m.stable,
                    f(m.command_fallback_fraction)
                ));
                for a in &r.areas {
                    s.push_str(&format!(
                        ",{},{},{},{},{}",
                        f(a.inertia_h),
                        f(a.damping_d),
                        f(a.droop_r),
                        f(a.turbine_time),
                        f(a.governor_time)
                    ));
                }
                for t in &r.tie_lines {
                    s.push_str(&format!(",{}", f(*t)));
                }
                s.push('\n');
            }
        }
        s
    }

    /// "100 samples", or "37 of 100 samples (interrupted)".
    pub fn samples_label(&self) -> String {
        if self.complete {
            crate::output::count(self.samples as u64, "sample", "samples")
        } else {
            format!(
                "{} of {} samples (interrupted)",
                self.samples_done, self.samples
            )
        }
    }

    pub fn table(&self) -> String {
        let mut s = format!(
            "{}, parameters within +-{} % (seed {}){}; spreads over stable samples\n\n\
             | controller | stable | ISE nominal | ISE min / p5 / median / p95 / max | ITAE median | peak abs(df) median / max |\n|---|---|---|---|---|---|\n",
            self.samples_label(),
            self.spread_percent,
            self.seed,
            if self.vary_seeds {
                ", each sample with its own impairment and noise seeds"
            } else {
                ""
            }
        );
        use super::fmt4 as f;
        for c in &self.summary {
            let (ise, itae, df) = (c.ise, c.itae, c.peak_abs_df);
            s.push_str(&format!(
                "| {} | {}/{} ({:.1} %) | {} | {} | {} | {} |\n",
                c.controller,
                c.stable,
                c.samples,
                100.0 * c.fraction_stable,
                f(c.nominal.ise),
                ise.map_or("-".into(), |x| format!(
                    "{} / {} / {} / {} / {}",
                    f(x.min),
                    f(x.p5),
                    f(x.median),
                    f(x.p95),
                    f(x.max)
                )),
                itae.map_or("-".into(), |x| f(x.median)),
                df.map_or("-".into(), |x| format!("{} / {}", f(x.median), f(x.max))),
            ));
        }
        s
    }
}

/// The perturbed physical parameters of sample `index`.
pub fn perturb(
    params: &[AreaParams],
    tie_lines: &[TieLine],
    spread_percent: f64,
    seed: u64,
    index: usize,
) -> (Vec<AreaParams>, Vec<TieLine>, Vec<AreaFactors>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    let s = spread_percent / 100.0;
    let mut factor = || 1.0 + s * rng.gen_range(-1.0..1.0);
    let mut out = params.to_vec();
    let mut factors = Vec::with_capacity(params.len());
    for p in &mut out {
        let f = AreaFactors {
            inertia_h: factor(),
            damping_d: factor(),
            droop_r: factor(),
            turbine_time: factor(),
            governor_time: factor(),
        };
        p.inertia_h_s *= f.inertia_h;
        p.damping_d_pu *= f.damping_d;
        p.droop_r_pu *= f.droop_r;
        p.turbine_time_s *= f.turbine_time;
        p.governor_time_s *= f.governor_time;
        factors.push(f);
    }
    let mut lines = tie_lines.to_vec();
    let mut line_factors = Vec::with_capacity(lines.len());
    for l in &mut lines {
        let f = factor();
        l.sync_coefficient_pu *= f;
        line_factors.push(f);
    }
    (out, lines, factors, line_factors)
}

/// The scenario with sample `index`'s plant (the controllers still read `base`'s model).
pub fn perturbed_scenario(
    base: &Scenario,
    spread_percent: f64,
    seed: u64,
    index: usize,
) -> Result<(Scenario, Vec<AreaFactors>, Vec<f64>)> {
    let Some(params) = base.system.params.as_ref() else {
        bail!(
            "montecarlo: preset {} is given as printed matrices and has no physical parameters to draw",
            base.system.preset
        );
    };
    let (p, lines, factors, line_factors) =
        perturb(params, &base.system.tie_lines, spread_percent, seed, index);
    let mut s = base.clone();
    s.system = PlantSystem::from_params(&base.system.preset, p, lines);
    Ok((s, factors, line_factors))
}

pub fn run_montecarlo(
    base: &Scenario,
    spec: &MonteCarloSpec,
    bar: &ProgressBar,
) -> Result<MonteCarloResult> {
    run_montecarlo_until(base, spec, bar, &|| false)
}

/// [`run_montecarlo`] that starts no new sample once `stop` returns true: the result then holds
/// the samples that finished (the first `samples_done`) with `complete` false.
pub fn run_montecarlo_until(
    base: &Scenario,
    spec: &MonteCarloSpec,
    bar: &ProgressBar,
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<MonteCarloResult> {
    spec.validate()?;
    let started = std::time::Instant::now();
    // Nominal reference runs, and a check that the preset has parameters.
    perturbed_scenario(base, 0.0, spec.seed, 0)?;
    let configs: Vec<_> = spec
        .controllers
        .iter()
        .map(|&k| (k.label(base), k.config(base)))
        .collect();
    let nominal = configs
        .iter()
        .map(|(name, c)| -> Result<RunMetrics> {
            let st = steppers(base)?;
            let mut l = laws(base, c)?;
            Ok(metrics(&simulate_with(base, &st, &mut l, name)))
        })
        .collect::<Result<Vec<_>>>()?;
    let indices: Vec<usize> = (0..spec.samples).collect();
    let runs = par_map_until(&indices, spec.jobs, bar, stop, |&i| -> Result<Sample> {
        let (plant, areas, tie_lines) =
            perturbed_scenario(base, spec.spread_percent, spec.seed, i)?;
        let st = steppers(&plant).with_context(|| format!("sample {i}"))?;
        let seed_overrides = if spec.vary_seeds {
            sample_seed_overrides(base, spec.seed, i)
        } else {
            Vec::new()
        };
        // The run's channels and noise: the base's, or with the sample's own seeds.
        let run = super::derive(base, &seed_overrides).with_context(|| format!("sample {i}"))?;
        let mut results = Vec::with_capacity(configs.len());
        for (name, c) in &configs {
            let mut l = laws(base, c)?;
            results.push(metrics(&simulate_with(&run, &st, &mut l, name)));
        }
        Ok(Sample {
            index: i,
            areas,
            tie_lines,
            results,
            seed_overrides,
        })
    });
    let runs = runs.into_iter().collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    let summary = configs
        .iter()
        .enumerate()
        .map(|(ci, (name, _))| {
            let stable: Vec<&RunMetrics> = runs
                .iter()
                .map(|r| &r.results[ci])
                .filter(|m| m.stable)
                .collect();
            let of = |f: fn(&RunMetrics) -> f64| {
                Spread::of(&stable.iter().map(|m| f(m)).collect::<Vec<_>>())
            };
            ControllerSpread {
                controller: name.clone(),
                nominal: nominal[ci],
                samples: runs.len(),
                stable: stable.len(),
                // 0 of 0 when interrupted before the first sample, not NaN (null in the JSON).
                fraction_stable: stable.len() as f64 / runs.len().max(1) as f64,
                ise: of(|m| m.ise),
                itae: of(|m| m.itae),
                peak_abs_df: of(|m| m.peak_abs_df),
            }
        })
        .collect();
    Ok(MonteCarloResult {
        schema: "lfc-montecarlo/1",
        scenario: base.name().to_string(),
        provenance: crate::provenance::Provenance::of(base),
        base_overrides: base.overrides.clone(),
        samples: spec.samples,
        samples_done: runs.len(),
        complete: runs.len() == spec.samples,
        spread_percent: spec.spread_percent,
        seed: spec.seed,
        vary_seeds: spec.vary_seeds,
        parameters: "per area H, D, R, T_t, T_g and per tie line T_ij, each nominal * (1 + P/100 * U[-1, 1)); ChaCha8, seed, stream = sample",
        controllers: configs.iter().map(|(name, _)| name.clone()).collect(),
        stability_criterion: super::sweep::STABILITY_CRITERION,
        summary,
        runs,
        wall_s: started.elapsed().as_secs_f64(),
    })
}
