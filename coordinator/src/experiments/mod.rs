//! Experiments as commands: `sweep` (a delay x loss x controller grid), `margin` (the largest
//! delay and the largest loss rate a controller survives, by bisection) and `montecarlo` (plant
//! parameters drawn around the nominal while the controllers keep the nominal model).
//!
//! Every run is in-process (`sim::simulate` / `sim::simulate_with`) and every impairment is set
//! through the scenario's own override strings (`impairments.<channel>.delay_s=...`), so an
//! experiment's cell is exactly what `coordinator simulate --set ...` runs (the docs print the
//! command for each). Runs are independent, so they go to `--jobs` threads.
//!
//! One stability criterion everywhere: [`crate::indices::is_stable`] (every state finite and
//! below 10 pu, and the peak of sum_i(|df_i| + |dP_tie,i|) over the last window at most 1.5
//! times the peak of the window before it, or below 1e-6; windows of min(20 s, T/4)).

pub mod cli;
pub mod margin;
pub mod montecarlo;
pub mod sweep;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Result};
use controller_node::{ControllerConfig, ControllerKind};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use crate::indices::{indices, is_stable};
use crate::scenario::Scenario;
use crate::trace::RunTrace;

/// A data channel of the loop, as named in the scenario's `[impairments]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Channel {
    /// plant -> controller (`area/<i>/meas`)
    Measurement,
    /// controller -> plant (`area/<i>/cmd`)
    Command,
    /// plant -> neighbour plant (`area/<i>/freq`)
    Frequency,
}

impl Channel {
    pub const ALL: [Channel; 3] = [Channel::Measurement, Channel::Command, Channel::Frequency];

    pub fn name(self) -> &'static str {
        match self {
            Channel::Measurement => "measurement",
            Channel::Command => "command",
            Channel::Frequency => "frequency",
        }
    }

    pub fn from_name(name: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// `impairments.<channel>.delay_s=<seconds>`.
pub fn delay_override(channel: Channel, delay_s: f64) -> String {
    format!("impairments.{}.delay_s={delay_s:?}", channel.name())
}

/// A delay of whole steps, written so that the runtime's ceil(d / step_s) gives back `steps`.
pub fn delay_steps_override(channel: Channel, steps: u64, step_s: f64) -> String {
    delay_override(channel, round_sig(steps as f64 * step_s))
}

/// `impairments.<channel>.loss_probability=<p>` (Bernoulli).
pub fn loss_override(channel: Channel, probability: f64) -> String {
    format!(
        "impairments.{}.loss_probability={probability:?}",
        channel.name()
    )
}

/// Uniform jitter of `steps` whole steps' width on `channel`: each message's delay is the
/// channel's `delay_s` plus U[0, width) (`impairments.<channel>.jitter = "uniform"`,
/// `jitter_s`).
pub fn jitter_steps_overrides(channel: Channel, steps: u64, step_s: f64) -> [String; 2] {
    [
        format!("impairments.{}.jitter=\"uniform\"", channel.name()),
        format!(
            "impairments.{}.jitter_s={:?}",
            channel.name(),
            round_sig(steps as f64 * step_s)
        ),
    ]
}

/// `impairments.<channel>.seed=<seed>`.
pub fn seed_override(channel: Channel, seed: u64) -> String {
    format!("impairments.{}.seed={seed}", channel.name())
}

/// Steps a delay of `delay_s` becomes in-process and in lockstep: ceil(d / step_s), with the
/// runtime's epsilon (0.05 s at 10 ms steps is 5 steps, not 6).
pub fn delay_steps(delay_s: f64, step_s: f64) -> u64 {
    (delay_s / step_s - 1e-9).ceil().max(0.0) as u64
}

/// `base` with more overrides applied on top of the ones it was loaded with (re-resolved from
/// its resolved TOML, so it validates exactly like `--set`).
pub fn derive(base: &Scenario, overrides: &[String]) -> Result<Scenario> {
    if overrides.is_empty() {
        return Ok(base.clone());
    }
    let mut s = Scenario::from_str(&base.resolved_toml, &base.source, overrides)
        .map_err(anyhow::Error::new)?;
    // The replay list is the base's `--set` and then the cell's, as if given on one command
    // line (`resolved_toml` has the base's applied already).
    s.overrides = base.overrides.iter().chain(&s.overrides).cloned().collect();
    Ok(s)
}

/// The scenario's controller section with `kind` in every area (the areas' own tunings kept).
pub fn config_for(scenario: &Scenario, kind: ControllerKind) -> ControllerConfig {
    scenario.file.controller.uniform(kind)
}

/// What `--controller` names: one law on every area, or `mixed`, the scenario's
/// `[controller]` as written, each area on its own kind (`[controller.area.<i>] kind`).
/// Every result's controller name ([`ControllerConfig::label`]) is a choice that reruns it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerChoice {
    Every(ControllerKind),
    Mixed,
}

/// The `--controller` names, for messages.
pub const CONTROLLER_CHOICES: &str = "gitsmc, pi, none, mixed";

impl ControllerChoice {
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            controller_node::laws::MIXED_LABEL => Some(ControllerChoice::Mixed),
            other => ControllerKind::from_name(other).map(ControllerChoice::Every),
        }
    }

    /// The configuration this choice runs on `scenario`.
    pub fn config(self, scenario: &Scenario) -> ControllerConfig {
        match self {
            ControllerChoice::Every(kind) => config_for(scenario, kind),
            ControllerChoice::Mixed => scenario.file.controller.clone(),
        }
    }

    /// The name its results go by on `scenario`.
    pub fn label(self, scenario: &Scenario) -> String {
        self.config(scenario).label(scenario.area_count())
    }
}

impl From<ControllerKind> for ControllerChoice {
    fn from(kind: ControllerKind) -> Self {
        ControllerChoice::Every(kind)
    }
}

/// What every experiment reports of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunMetrics {
    #[serde(rename = "ISE")]
    pub ise: f64,
    #[serde(rename = "ITAE")]
    pub itae: f64,
    #[serde(rename = "IAE")]
    pub iae: f64,
    /// max over areas and time of |df| (pu); +inf when a sample is not finite.
    pub peak_abs_df: f64,
    /// [`crate::indices::is_stable`].
    pub stable: bool,
    /// Share of the area-steps a plant stepped on its mu = 0 command fallback (commands lost
    /// or refused past the plant's timeout): how much of the run the controllers were out of
    /// the loop. A cell can be stable at a high loss rate because the plants ran without them.
    pub command_fallback_fraction: f64,
}

impl RunMetrics {
    /// A stable run whose plants were on their command fallback for more than
    /// [`FALLBACK_WARNING_FRACTION`] of the area-steps: its stability is the grid's without
    /// the controllers (the sweep's tables and heat map mark it).
    pub fn stable_mostly_on_command_fallback(&self) -> bool {
        self.stable && self.command_fallback_fraction > FALLBACK_WARNING_FRACTION
    }
}

pub fn metrics(trace: &RunTrace) -> RunMetrics {
    let ix = indices(trace);
    let peak_abs_df = trace
        .areas
        .iter()
        .flat_map(|a| a.frequency())
        .fold(0.0f64, |m, f| {
            if f.is_finite() {
                m.max(f.abs())
            } else {
                f64::INFINITY
            }
        });
    RunMetrics {
        ise: ix.ise,
        itae: ix.itae,
        iae: ix.iae,
        peak_abs_df,
        stable: is_stable(trace),
        command_fallback_fraction: command_fallback_fraction(trace),
    }
}

/// Above this share of area-steps on the command fallback, `margin` warns and the sweep's
/// tables and heat map mark the cell: what held the grid was its governors' droop, not its
/// controllers.
pub const FALLBACK_WARNING_FRACTION: f64 = 0.5;

/// [`RunMetrics::command_fallback_fraction`]; 0 for a trace without steps.
pub fn command_fallback_fraction(trace: &RunTrace) -> f64 {
    let area_steps = trace.areas.len() * trace.len().saturating_sub(1);
    if area_steps == 0 {
        return 0.0;
    }
    let fallback: u64 = trace.network.iter().map(|a| a.fallback_steps).sum();
    fallback as f64 / area_steps as f64
}

/// Parses a controller list (`gitsmc,pi,none`); `arg` names the option in the error.
pub fn parse_controllers(arg: &str, names: &[String]) -> Result<Vec<ControllerChoice>> {
    if names.is_empty() {
        bail!("{arg}: give at least one controller ({CONTROLLER_CHOICES})");
    }
    let mut out = Vec::new();
    for n in names {
        let n = n.trim();
        let Some(k) = ControllerChoice::from_name(n) else {
            bail!("{arg} {n}: unknown controller; allowed are {CONTROLLER_CHOICES}");
        };
        if !out.contains(&k) {
            out.push(k);
        }
    }
    Ok(out)
}

/// Parses a list of numbers: `0,0.05,0.1` or a range `start:stop:step` (inclusive of stop,
/// within half a step), or a mix (`0,0.1:0.5:0.1`). `arg` names the option in errors.
pub fn parse_list(arg: &str, text: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let num = |s: &str| -> Result<f64> {
            let v: f64 = s
                .trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("{arg} {text}: `{s}` is not a number"))?;
            if !v.is_finite() {
                bail!("{arg} {text}: `{s}` is not finite");
            }
            Ok(v)
        };
        let parts: Vec<&str> = item.split(':').collect();
        match parts.as_slice() {
            [v] => out.push(num(v)?),
            [a, b, step] => {
                let (a, b, step) = (num(a)?, num(b)?, num(step)?);
                if step <= 0.0 || b < a {
                    bail!(
                        "{arg} {item}: a range is start:stop:step with stop >= start and step > 0"
                    );
                }
                let n = ((b - a) / step + 0.5).floor() as usize;
                if n > 10_000 {
                    bail!("{arg} {item}: more than 10,000 values");
                }
                // Rounded to 12 significant digits so that 0.1 * 3 prints as 0.3.
                out.extend((0..=n).map(|k| round_sig(a + step * k as f64)));
            }
            _ => bail!("{arg} {item}: expected a number or start:stop:step"),
        }
    }
    if out.is_empty() {
        bail!("{arg}: give at least one value");
    }
    Ok(out)
}

fn round_sig(v: f64) -> f64 {
    format!("{v:.12e}").parse().unwrap_or(v)
}

/// Checks that every delay is a valid `delay_s` (0 <= d <= 3600 s).
pub fn check_delays(arg: &str, delays_s: &[f64]) -> Result<()> {
    for &d in delays_s {
        if !(d.is_finite() && (0.0..=3600.0).contains(&d)) {
            bail!("{arg} {d}: a delay must be in 0 <= d <= 3600 s");
        }
    }
    Ok(())
}

/// Checks that every loss rate is a probability.
pub fn check_losses(arg: &str, losses: &[f64]) -> Result<()> {
    for &p in losses {
        if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
            bail!("{arg} {p}: a loss rate must be in 0 <= p <= 1");
        }
    }
    Ok(())
}

/// `--jobs`: the given number, else the machine's available parallelism.
pub fn jobs_or_default(jobs: Option<usize>) -> Result<usize> {
    match jobs {
        Some(0) => bail!("--jobs 0: give at least one job"),
        Some(j) => Ok(j),
        None => Ok(std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)),
    }
}

/// A progress bar on stderr (drawn only when stderr is a terminal), or a hidden one.
pub fn progress(len: u64, what: &str, visible: bool) -> ProgressBar {
    let bar = if visible {
        ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} runs, {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// `f` over `items` on `jobs` threads; results in item order. The bar advances once per item.
pub fn par_map<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    bar: &ProgressBar,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let results = par_map_until(items, jobs, bar, &|| false, f);
    assert_eq!(results.len(), items.len(), "every item ran");
    results
}

/// [`par_map`] that stops taking new items once `stop` returns true (Ctrl-C: see
/// [`interrupted`]). Items already started run to the end, so what comes back is the results of
/// a prefix of `items`, in order: a thread only ever takes the next index and always finishes
/// it, hence no gaps.
pub fn par_map_until<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    bar: &ProgressBar,
    stop: &(dyn Fn() -> bool + Sync),
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    let threads = jobs.clamp(1, items.len().max(1));
    std::thread::scope(|s| {
        let (alive, watch) = std::sync::mpsc::channel::<()>();
        for _ in 0..threads {
            let alive = alive.clone();
            s.spawn(|| {
                let _alive = alive;
                loop {
                    if stop() {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= items.len() {
                        break;
                    }
                    let r = f(&items[i]);
                    results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(r);
                    bar.inc(1);
                }
            });
        }
        drop(alive);
        // A run can take minutes: say at once that the interrupt was seen and what it waits
        // for, rather than look hung until the runs in progress end. The channel disconnects
        // when the last worker returns.
        let mut told = false;
        while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) =
            watch.recv_timeout(std::time::Duration::from_millis(50))
        {
            if !told && stop() {
                told = true;
                bar.suspend(|| {
                    eprintln!(
                        "interrupted: taking no new runs; waiting for the ones in progress, then \
                         writing what finished"
                    )
                });
            }
        }
    });
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map_while(|r| r)
        .collect()
}

/// The stop condition of an experiment run from the command line: SIGINT, SIGTERM or SIGHUP
/// (after [`transport::install_signal_handlers`]).
pub fn interrupted() -> bool {
    transport::shutdown_requested()
}

/// A float for CSV: shortest round-trip form, `nan`/`inf` spelled out.
pub(crate) fn csv_f64(v: f64) -> String {
    if v.is_nan() {
        "nan".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else {
        format!("{v:?}")
    }
}

/// A number for tables: 4 significant digits.
pub(crate) fn fmt4(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    format!("{v:.3e}")
}
