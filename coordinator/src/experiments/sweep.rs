//! `sweep`: the grid delay x loss x controller, one in-process run per cell.

use anyhow::{Context, Result};
use indicatif::ProgressBar;
use serde::Serialize;

use super::{
    check_delays, check_losses, delay_override, delay_steps, derive, loss_override, metrics,
    par_map_until, Channel, ControllerChoice, RunMetrics, CONTROLLER_CHOICES,
};
use crate::scenario::Scenario;
use crate::sim::simulate;

#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// Fixed one-way delays (s) on `delay_channel`.
    pub delays_s: Vec<f64>,
    /// Bernoulli loss probabilities on `loss_channel`.
    pub losses: Vec<f64>,
    pub controllers: Vec<ControllerChoice>,
    pub delay_channel: Channel,
    pub loss_channel: Channel,
    pub jobs: usize,
}

impl SweepSpec {
    pub fn validate(&self) -> Result<()> {
        check_delays("--delay", &self.delays_s)?;
        check_losses("--loss", &self.losses)?;
        if self.controllers.is_empty() {
            anyhow::bail!("--controller: give at least one controller ({CONTROLLER_CHOICES})");
        }
        Ok(())
    }
}

/// One cell of the grid.
#[derive(Debug, Clone, Serialize)]
pub struct SweepCell {
    pub controller: String,
    pub delay_s: f64,
    /// What the delay becomes in-process: ceil(delay_s / step_s) steps.
    pub delay_steps: u64,
    pub loss: f64,
    #[serde(flatten)]
    pub metrics: RunMetrics,
    /// The `--set` overrides that reproduce this cell with `coordinator simulate --controller
    /// <controller>`: the sweep's own (`base_overrides`), then the cell's delay and loss.
    pub overrides: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SweepResult {
    pub schema: &'static str,
    pub scenario: String,
    /// Build, command line, start time, noise seed (crate::provenance).
    pub provenance: crate::provenance::Provenance,
    /// The `--set` the sweep was given (`provenance.overrides`), under every cell: each cell's
    /// `overrides` starts with them.
    pub base_overrides: Vec<String>,
    pub step_s: f64,
    pub duration_s: f64,
    pub delay_channel: Channel,
    pub loss_channel: Channel,
    /// Seed of the loss channel's draws (the scenario's `impairments.<channel>.seed`).
    pub loss_seed: u64,
    pub delays_s: Vec<f64>,
    pub losses: Vec<f64>,
    pub controllers: Vec<String>,
    pub stability_criterion: &'static str,
    /// Controller-major, then delay, then loss. An interrupted sweep has only the first
    /// `cells_done` of them.
    pub cells: Vec<SweepCell>,
    /// False when the sweep was interrupted (Ctrl-C) before every cell ran.
    pub complete: bool,
    pub cells_done: usize,
    pub cells_planned: usize,
    pub wall_s: f64,
}

pub const STABILITY_CRITERION: &str = "every state finite and |x| <= 10 pu, and the peak of \
sum_i(|df_i| + |dP_tie,i|) over the last window <= 1.5 x the peak of the window before it \
(or <= 1e-6); windows of min(20 s, T/4) (coordinator::indices::is_stable)";

impl SweepResult {
    /// The cell of controller index `c`, delay index `d`, loss index `l`.
    pub fn cell(&self, c: usize, d: usize, l: usize) -> &SweepCell {
        self.get_cell(c, d, l)
            .expect("the cell of a complete sweep")
    }

    /// [`SweepResult::cell`], None for a cell an interrupted sweep did not reach.
    pub fn get_cell(&self, c: usize, d: usize, l: usize) -> Option<&SweepCell> {
        self.cells
            .get((c * self.delays_s.len() + d) * self.losses.len() + l)
    }

    pub fn csv(&self) -> String {
        let mut s = String::from(
            "controller,delay_channel,delay_s,delay_steps,loss_channel,loss,ISE,ITAE,IAE,peak_abs_df,stable,command_fallback_fraction\n",
        );
        for c in &self.cells {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{}\n",
                c.controller,
                self.delay_channel.name(),
                super::csv_f64(c.delay_s),
                c.delay_steps,
                self.loss_channel.name(),
                super::csv_f64(c.loss),
                super::csv_f64(c.metrics.ise),
                super::csv_f64(c.metrics.itae),
                super::csv_f64(c.metrics.iae),
                super::csv_f64(c.metrics.peak_abs_df),
                c.metrics.stable,
                super::csv_f64(c.metrics.command_fallback_fraction)
            ));
        }
        s
    }

    /// One Markdown table per controller: rows are loss rates, columns delays, cells ISE,
    /// `unstable` or (interrupted sweep) `not run`; a stable cell whose plants ran on their
    /// command fallback for more than [`super::FALLBACK_WARNING_FRACTION`] of the area-steps is
    /// marked with a dagger, explained under its table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        for (ci, name) in self.controllers.iter().enumerate() {
            let mut marked = false;
            s.push_str(&format!(
                "{name}: ISE (delay on {}, loss on {})\n\n| loss \\ delay |",
                self.delay_channel.name(),
                self.loss_channel.name()
            ));
            for d in &self.delays_s {
                s.push_str(&format!(" {d} s |"));
            }
            s.push_str("\n|---|");
            s.push_str(&"---|".repeat(self.delays_s.len()));
            s.push('\n');
            for (li, l) in self.losses.iter().enumerate() {
                s.push_str(&format!("| {l} |"));
                for di in 0..self.delays_s.len() {
                    match self.get_cell(ci, di, li) {
                        Some(c) if c.metrics.stable => {
                            let mark = c.metrics.stable_mostly_on_command_fallback();
                            marked |= mark;
                            s.push_str(&format!(
                                " {}{} |",
                                super::fmt4(c.metrics.ise),
                                if mark { " \u{2020}" } else { "" }
                            ))
                        }
                        Some(_) => s.push_str(" unstable |"),
                        None => s.push_str(" not run |"),
                    }
                }
                s.push('\n');
            }
            if marked {
                s.push_str(&format!(
                    "\n\u{2020} the plants ran on their mu = 0 command fallback for more than {:.0} % \
                     of the area-steps (command_fallback_fraction in sweep.csv): the grid without \
                     its controllers\n",
                    super::FALLBACK_WARNING_FRACTION * 100.0
                ));
            }
            s.push('\n');
        }
        s
    }
}

/// Runs every cell of the grid on `spec.jobs` threads.
pub fn run_sweep(base: &Scenario, spec: &SweepSpec, bar: &ProgressBar) -> Result<SweepResult> {
    run_sweep_until(base, spec, bar, &|| false)
}

/// [`run_sweep`] that starts no new cell once `stop` returns true: the result then holds the
/// cells that finished (a prefix of the grid) with `complete` false.
pub fn run_sweep_until(
    base: &Scenario,
    spec: &SweepSpec,
    bar: &ProgressBar,
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<SweepResult> {
    spec.validate()?;
    let started = std::time::Instant::now();
    let h = base.step_s();
    // In-process a delay is a whole number of steps: delays closer than a step are one cell run
    // again (a grid of 0.1 ms at a 10 ms step ran each cell about 100 times).
    let distinct: std::collections::BTreeSet<u64> =
        spec.delays_s.iter().map(|&d| delay_steps(d, h)).collect();
    if distinct.len() < spec.delays_s.len() {
        tracing::warn!(
            "--delay: {} delays are {} distinct whole steps of time.step_s = {h} s; the others \
             repeat a cell",
            spec.delays_s.len(),
            distinct.len()
        );
    }
    let mut jobs = Vec::new();
    for &kind in &spec.controllers {
        for &d in &spec.delays_s {
            for &l in &spec.losses {
                jobs.push((kind, d, l));
            }
        }
    }
    let cells = par_map_until(
        &jobs,
        spec.jobs,
        bar,
        stop,
        |&(kind, d, l)| -> Result<SweepCell> {
            let mut overrides = Vec::new();
            if d > 0.0 {
                overrides.push(delay_override(spec.delay_channel, d));
            }
            if l > 0.0 {
                overrides.push(loss_override(spec.loss_channel, l));
            }
            let scenario = derive(base, &overrides)?;
            let name = kind.label(&scenario);
            let trace = simulate(&scenario, &kind.config(&scenario))
                .with_context(|| format!("{name} at delay {d} s, loss {l}"))?;
            Ok(SweepCell {
                controller: name,
                delay_s: d,
                delay_steps: delay_steps(d, h),
                loss: l,
                metrics: metrics(&trace),
                overrides: scenario.overrides,
            })
        },
    );
    let cells = cells.into_iter().collect::<Result<Vec<_>>>()?;
    bar.finish_and_clear();
    Ok(SweepResult {
        schema: "lfc-sweep/1",
        scenario: base.name().to_string(),
        provenance: crate::provenance::Provenance::of(base),
        base_overrides: base.overrides.clone(),
        step_s: h,
        duration_s: base.file.time.duration_s,
        delay_channel: spec.delay_channel,
        loss_channel: spec.loss_channel,
        loss_seed: loss_seed(base, spec.loss_channel),
        delays_s: spec.delays_s.clone(),
        losses: spec.losses.clone(),
        controllers: spec.controllers.iter().map(|k| k.label(base)).collect(),
        stability_criterion: STABILITY_CRITERION,
        complete: cells.len() == jobs.len(),
        cells_done: cells.len(),
        cells_planned: jobs.len(),
        cells,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

/// The seed of a channel's draws as the scenario sets it (all-areas spec), read from the
/// resolved TOML so that this module does not depend on the impairment structs.
pub fn loss_seed(scenario: &Scenario, channel: Channel) -> u64 {
    let Ok(doc) = scenario.resolved_toml.parse::<toml::Table>() else {
        return 1;
    };
    doc.get("impairments")
        .and_then(|i| i.get(channel.name()))
        .and_then(|c| c.get("seed"))
        .and_then(|s| s.as_integer())
        .map(|s| s as u64)
        .unwrap_or(1)
}
