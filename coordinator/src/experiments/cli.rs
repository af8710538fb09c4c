//! The `sweep`, `margin` and `montecarlo` subcommands: arguments, printing, result files.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Serialize;

use super::margin::{jitter_margin_on, loss_margin, JitterMargin, LossMargin};
use super::montecarlo::{run_montecarlo_until, MonteCarloSpec};
use super::sweep::{run_sweep_until, SweepSpec, STABILITY_CRITERION};
use super::{
    interrupted, jobs_or_default, par_map_until, parse_controllers, parse_list, progress, Channel,
};
use crate::compare::{delay_margin_on, DelayMargin};
use crate::output::{count, create_dir, write_file};
use crate::plots::{
    write_heat_map, write_margin_plot, write_spread_plot, HeatMap, HeatPanel, MarginBar,
    MarginPanel, SpreadGroup, SpreadPanel,
};
use crate::scenario::Scenario;
use crate::{out, outln};

fn load(path: &Path, set: &[String]) -> Result<Scenario> {
    Scenario::load(path, set).map_err(anyhow::Error::new)
}

/// The complete scenario every run of the experiment starts from, as beside `simulate`'s
/// results (`Scenario::complete_toml`); written first, so an interrupted run has it too.
fn write_resolved(out: &Path, scenario: &Scenario) -> Result<()> {
    write_file(
        &out.join("scenario.resolved.toml"),
        scenario.complete_toml(),
    )
}

fn show_progress() -> bool {
    std::io::stderr().is_terminal()
}

/// Ctrl-C (SIGINT, SIGTERM, SIGHUP) ends an experiment with what finished written rather than
/// losing every finished run: the handlers only set a flag the run loops poll.
fn catch_interrupts() {
    transport::install_signal_handlers();
}

/// A plot an interrupted experiment does not draw (a partial grid would show the cells that
/// did not run as unstable) must not be left from an earlier run beside the partial results.
fn remove_stale(path: &Path) -> Result<()> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            Err(e).with_context(|| format!("removing the stale {}", path.display()))
        }
        _ => Ok(()),
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
    pub scenario: PathBuf,
    /// Fixed one-way delays in seconds: `0,0.05,0.1` or `0:0.2:0.02` (start:stop:step).
    #[arg(long, default_value = "0", allow_hyphen_values = true)]
    pub delay: String,
    /// Bernoulli loss probabilities in [0, 1], same syntax.
    #[arg(long, default_value = "0", allow_hyphen_values = true)]
    pub loss: String,
    /// Controllers, comma separated (gitsmc, pi, none; mixed: the scenario's per-area kinds).
    #[arg(long, value_delimiter = ',', default_value = "gitsmc,pi")]
    pub controller: Vec<String>,
    /// Channel of both the delay and the loss (overrides the two defaults below).
    #[arg(long, value_enum)]
    pub channel: Option<Channel>,
    /// Channel the delay is applied to.
    #[arg(long, value_enum, default_value = "command")]
    pub delay_channel: Channel,
    /// Channel the loss is applied to.
    #[arg(long, value_enum, default_value = "measurement")]
    pub loss_channel: Channel,
    /// Parallel runs (default: available parallelism).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Results directory (sweep.json, sweep.csv, sweep.md, sweep.png).
    #[arg(long, default_value = "results/sweep")]
    pub out: PathBuf,
    /// Print the JSON result on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn sweep(args: &SweepArgs, set: &[String]) -> Result<()> {
    let delays_s = parse_list("--delay", &args.delay)?;
    let losses = parse_list("--loss", &args.loss)?;
    let controllers = parse_controllers("--controller", &args.controller)?;
    let spec = SweepSpec {
        delays_s,
        losses,
        controllers,
        delay_channel: args.channel.unwrap_or(args.delay_channel),
        loss_channel: args.channel.unwrap_or(args.loss_channel),
        jobs: jobs_or_default(args.jobs)?,
    };
    spec.validate()?;
    let scenario = load(&args.scenario, set)?;
    let out = &args.out;
    // Before the runs, not after: an --out that cannot be made fails in a moment, not once
    // every cell has been computed and thrown away.
    create_dir(out)?;
    write_resolved(out, &scenario)?;
    let total = spec.controllers.len() * spec.delays_s.len() * spec.losses.len();
    let bar = progress(total as u64, "sweep", show_progress());
    catch_interrupts();
    let result = run_sweep_until(&scenario, &spec, &bar, &interrupted)?;
    write_file(
        &out.join("sweep.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    write_file(&out.join("sweep.csv"), result.csv())?;
    let table = result.table();
    write_file(&out.join("sweep.md"), &table)?;
    if result.complete {
        write_sweep_plot(out, &result)?;
    } else {
        remove_stale(&out.join("sweep.png"))?;
    }
    if args.json {
        outln!("{}", serde_json::to_string(&result)?);
    } else {
        outln!(
            "scenario {} ({} s, step {} s): {} in {:.2} s on {}; loss seed {}",
            result.scenario,
            result.duration_s,
            result.step_s,
            count(result.cells.len() as u64, "run", "runs"),
            result.wall_s,
            count(spec.jobs as u64, "job", "jobs"),
            result.loss_seed
        );
        outln!("stable = {STABILITY_CRITERION}\n");
        out!("{table}");
        outln!("results in {}", out.display());
    }
    if !result.complete {
        eprintln!(
            "sweep interrupted: {} of {} cells ran (sweep.json: \"complete\": false; no sweep.png)",
            result.cells_done, result.cells_planned
        );
        bail!("interrupted; partial results written to {}", out.display());
    }
    Ok(())
}

/// `f` of each cell of controller `ci`, as `[loss][delay]`: a heat-map panel's layout.
fn cell_grid<T>(
    result: &super::sweep::SweepResult,
    ci: usize,
    f: impl Fn(&super::RunMetrics) -> T,
) -> Vec<Vec<T>> {
    (0..result.losses.len())
        .map(|li| {
            (0..result.delays_s.len())
                .map(|di| f(&result.cell(ci, di, li).metrics))
                .collect()
        })
        .collect()
}

fn write_sweep_plot(out: &Path, result: &super::sweep::SweepResult) -> Result<()> {
    let x_labels: Vec<String> = result.delays_s.iter().map(|d| format!("{d}")).collect();
    let y_labels: Vec<String> = result.losses.iter().map(|l| format!("{l}")).collect();
    let panels: Vec<HeatPanel> = result
        .controllers
        .iter()
        .enumerate()
        .map(|(ci, name)| HeatPanel {
            title: name.clone(),
            values: cell_grid(result, ci, |m| m.stable.then_some(m.ise)),
            marked: cell_grid(result, ci, |m| m.stable_mostly_on_command_fallback()),
        })
        .collect();
    let mark_desc = format!(
        "\u{2020} over {:.0} % on the mu = 0 fallback",
        super::FALLBACK_WARNING_FRACTION * 100.0
    );
    let x_desc = format!("delay on the {} channel (s)", result.delay_channel.name());
    let y_desc = format!("loss rate on the {} channel", result.loss_channel.name());
    write_heat_map(
        &out.join("sweep.png"),
        &HeatMap {
            title: format!("ISE over delay x loss, scenario {}", result.scenario),
            x_desc: &x_desc,
            x_labels: &x_labels,
            y_desc: &y_desc,
            y_labels: &y_labels,
            colour_desc: "ISE",
            mark_desc: &mark_desc,
            panels: &panels,
        },
    )
    .context("writing sweep.png")?;
    Ok(())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Quantity {
    Delay,
    Loss,
    /// Uniform jitter U[0, J) on top of the channel's fixed delay, its draws seeded by --seed.
    Jitter,
    /// Delay and loss.
    Both,
    /// Delay, loss and jitter.
    All,
}

impl Quantity {
    /// Whether `--quantity self` runs the search of `q` (one of delay, loss, jitter).
    fn includes(self, q: Quantity) -> bool {
        self == q || self == Quantity::All || (self == Quantity::Both && q != Quantity::Jitter)
    }

    fn name(self) -> &'static str {
        match self {
            Quantity::Delay => "delay",
            Quantity::Loss => "loss",
            Quantity::Jitter => "jitter",
            Quantity::Both => "both",
            Quantity::All => "all",
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct MarginArgs {
    /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
    pub scenario: PathBuf,
    /// Controllers, comma separated (gitsmc, pi, none; mixed: the scenario's per-area kinds).
    #[arg(long, value_delimiter = ',', default_value = "gitsmc,pi")]
    pub controller: Vec<String>,
    /// Channel(s) to impair, comma separated (measurement, command, frequency).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "command")]
    pub channel: Vec<Channel>,
    /// Which margin: the fixed delay, the Bernoulli loss rate, the uniform jitter width, both
    /// (delay and loss) or all three.
    #[arg(long, value_enum, default_value = "delay")]
    pub quantity: Quantity,
    /// Delay and jitter search limit in seconds.
    #[arg(long, default_value_t = 5.0, allow_hyphen_values = true)]
    pub max_delay_s: f64,
    /// Seed of the loss and jitter draws (`impairments.<channel>.seed`): the loss and jitter
    /// margins are those of this seed's pattern.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Resolution of the loss margin.
    #[arg(long, default_value_t = 0.01)]
    pub loss_tolerance: f64,
    /// Step of the scan from 0 that precedes the bisection (a multiple of the tolerance): an
    /// unstable rate between two stable scan points further apart than this can be missed.
    #[arg(long, default_value_t = 0.05)]
    pub loss_scan_step: f64,
    /// Parallel searches (default: available parallelism).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Results directory (margin.json, margin.csv, margin.png).
    #[arg(long, default_value = "results/margin")]
    pub out: PathBuf,
    /// Print JSON on stdout instead of the lines: the array of margins for --quantity delay,
    /// loss or jitter, the whole margin.json for both and all.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct MarginResult {
    pub schema: &'static str,
    pub scenario: String,
    /// Build, command line, start time, noise seed (crate::provenance).
    pub provenance: crate::provenance::Provenance,
    /// The `--set` the margin was given (`provenance.overrides`): a bracket end is rerun with
    /// them and then its `delay_s` or `loss_probability` (and the loss seed).
    pub base_overrides: Vec<String>,
    pub step_s: f64,
    pub duration_s: f64,
    pub stability_criterion: &'static str,
    pub delay: Vec<DelayMargin>,
    pub loss: Vec<LossMargin>,
    pub jitter: Vec<JitterMargin>,
    /// False when interrupted (Ctrl-C): `delay`, `loss` and `jitter` then hold the searches that
    /// finished, the first `searches_done` of the planned order (quantity, channel, controller).
    pub complete: bool,
    pub searches_done: usize,
    pub searches_planned: usize,
}

enum Search {
    Delay(DelayMargin),
    Loss(LossMargin),
    Jitter(JitterMargin),
}

pub fn margin(args: &MarginArgs, set: &[String]) -> Result<()> {
    let kinds = parse_controllers("--controller", &args.controller)?;
    if !(args.max_delay_s.is_finite() && args.max_delay_s > 0.0 && args.max_delay_s <= 3600.0) {
        bail!(
            "--max-delay-s {}: must be in 0 < d <= 3600 s",
            args.max_delay_s
        );
    }
    let min = super::margin::LOSS_TOLERANCE_MIN;
    if !(min..=0.5).contains(&args.loss_tolerance) {
        bail!(
            "--loss-tolerance {:?}: must be in [{min}, 0.5]",
            args.loss_tolerance
        );
    }
    if !(args.loss_scan_step >= args.loss_tolerance && args.loss_scan_step <= 1.0) {
        bail!(
            "--loss-scan-step {}: must be in [--loss-tolerance, 1]",
            args.loss_scan_step
        );
    }
    if args.channel.is_empty() {
        bail!("--channel: give at least one channel");
    }
    let jobs = jobs_or_default(args.jobs)?;
    let scenario = load(&args.scenario, set)?;
    // Before the searches: an --out that cannot be made fails at once, not after them.
    create_dir(&args.out)?;
    write_resolved(&args.out, &scenario)?;
    let limit = (args.max_delay_s / scenario.step_s()).round().max(1.0) as u32;
    let mut searches = Vec::new();
    for q in [Quantity::Delay, Quantity::Loss, Quantity::Jitter] {
        if !args.quantity.includes(q) {
            continue;
        }
        for &ch in &args.channel {
            for &k in &kinds {
                searches.push((q, ch, k));
            }
        }
    }
    let bar = progress(searches.len() as u64, "margin", show_progress());
    catch_interrupts();
    // A search is the unit: one interrupted half-way has no margin to report, so the ones in
    // progress run to their end and only those that finished are written.
    let results = par_map_until(
        &searches,
        jobs,
        &bar,
        &interrupted,
        |&(q, ch, k)| -> Result<Search> {
            let cfg = k.config(&scenario);
            Ok(match q {
                Quantity::Delay => Search::Delay(delay_margin_on(&scenario, &cfg, ch, limit)?),
                Quantity::Jitter => {
                    Search::Jitter(jitter_margin_on(&scenario, &cfg, ch, args.seed, limit)?)
                }
                _ => Search::Loss(loss_margin(
                    &scenario,
                    &cfg,
                    ch,
                    args.seed,
                    args.loss_tolerance,
                    args.loss_scan_step,
                )?),
            })
        },
    );
    bar.finish_and_clear();
    let mut result = MarginResult {
        schema: "lfc-margin/1",
        scenario: scenario.name().to_string(),
        provenance: crate::provenance::Provenance::of(&scenario),
        base_overrides: scenario.overrides.clone(),
        step_s: scenario.step_s(),
        duration_s: scenario.file.time.duration_s,
        stability_criterion: STABILITY_CRITERION,
        delay: Vec::new(),
        loss: Vec::new(),
        jitter: Vec::new(),
        complete: results.len() == searches.len(),
        searches_done: results.len(),
        searches_planned: searches.len(),
    };
    for r in results {
        match r? {
            Search::Delay(m) => result.delay.push(m),
            Search::Loss(m) => result.loss.push(m),
            Search::Jitter(m) => result.jitter.push(m),
        }
    }
    write_margin_files(&args.out, &result, limit)?;
    print_margins(args, &result)?;
    if !result.complete {
        let finished: Vec<String> = searches[..result.searches_done]
            .iter()
            .map(|(q, ch, k)| format!("{} {} on {}", k.label(&scenario), q.name(), ch.name()))
            .collect();
        eprintln!(
            "margin interrupted: {} of {} searches finished{} (margin.json: \"complete\": false)",
            result.searches_done,
            result.searches_planned,
            if finished.is_empty() {
                ", none: nothing to report".to_string()
            } else {
                format!(": {}", finished.join(", "))
            }
        );
        bail!(
            "interrupted; partial results written to {}",
            args.out.display()
        );
    }
    Ok(())
}

fn print_margins(args: &MarginArgs, result: &MarginResult) -> Result<()> {
    if args.json {
        match args.quantity {
            // The bare arrays have no room for a `complete` flag: margin.json and stderr say
            // when they are partial.
            Quantity::Delay => outln!("{}", serde_json::to_string(&result.delay)?),
            Quantity::Loss => outln!("{}", serde_json::to_string(&result.loss)?),
            Quantity::Jitter => outln!("{}", serde_json::to_string(&result.jitter)?),
            Quantity::Both | Quantity::All => outln!("{}", serde_json::to_string(&result)?),
        }
        return Ok(());
    }
    for m in &result.delay {
        outln!("{}", delay_line(m));
    }
    let horizon = result.duration_s / 20.0;
    if result
        .delay
        .iter()
        .any(|m| m.stable_s.unwrap_or(0.0) > horizon)
    {
        eprintln!(
            "warning: a delay margin above {horizon} s (1/20 of the {} s run) is not trustworthy: \
             the delayed response to the last disturbances falls into the windows the stability \
             test compares; rerun with a longer --set time.duration_s",
            result.duration_s
        );
    }
    for m in &result.loss {
        outln!("{}", loss_line(m));
    }
    for m in &result.loss {
        if let Some(warning) = fallback_warning(m) {
            eprintln!("{warning}");
        }
    }
    for m in &result.jitter {
        outln!("{}", jitter_line(m));
    }
    outln!("results in {}", args.out.display());
    Ok(())
}

/// One delay margin, worded like [`loss_line`]: `gitsmc   delay margin on command 0.140 s (...)`.
pub fn delay_line(m: &DelayMargin) -> String {
    let runs = count(m.evaluations as u64, "run", "runs");
    match (m.stable_s, m.unstable_steps) {
        (None, _) => format!(
            "{:<8} unstable on {} even without delay ({runs})",
            m.controller, m.channel
        ),
        (Some(s), Some(u)) => format!(
            "{:<8} delay margin on {} {:.3} s ({} stable, {} unstable; resolution {} s, {runs})",
            m.controller,
            m.channel,
            s,
            count(m.stable_steps.unwrap_or(0) as u64, "step", "steps"),
            u,
            m.tolerance_s,
        ),
        (Some(s), None) => format!(
            "{:<8} stable on {} at every delay up to the search limit {:.3} s ({runs})",
            m.controller, m.channel, s
        ),
    }
}

/// One jitter margin, worded like [`delay_line`]: `gitsmc   jitter margin on command 0.200 s (...)`.
pub fn jitter_line(m: &JitterMargin) -> String {
    let runs = count(m.evaluations as u64, "run", "runs");
    match (m.stable_s, m.unstable_steps) {
        (None, _) => format!(
            "{:<8} unstable on {} even without jitter ({runs})",
            m.controller, m.channel
        ),
        (Some(s), Some(u)) => format!(
            "{:<8} jitter margin on {} {:.3} s (uniform width: {} stable, {} unstable; resolution {} s, seed {}, {runs})",
            m.controller,
            m.channel,
            s,
            count(m.stable_steps.unwrap_or(0) as u64, "step", "steps"),
            u,
            m.tolerance_s,
            m.seed,
        ),
        (Some(s), None) => format!(
            "{:<8} stable on {} at every jitter width up to the search limit {:.3} s (seed {}, {runs})",
            m.controller, m.channel, s, m.seed
        ),
    }
}

/// The warning for a loss margin reached with the controllers mostly out of the loop.
pub fn fallback_warning(m: &LossMargin) -> Option<String> {
    let (rate, fraction) = (
        m.stable_probability?,
        m.command_fallback_fraction_at_margin?,
    );
    (fraction > super::FALLBACK_WARNING_FRACTION).then(|| {
        format!(
            "warning: {} on {} at loss {rate}: the plants ran on their mu = 0 command fallback \
             for {:.1} % of the area-steps (lost commands time out after \
             resilience.command_timeout_s), so that stability is the governors' droop holding \
             the grid without its controllers, not a margin of {}",
            m.controller,
            m.channel,
            fraction * 100.0,
            m.controller
        )
    })
}

/// One loss margin: `gitsmc   loss margin on command 0.88 (...)`, to the resolution's decimals;
/// with the share of the run at the margin spent on the command fallback when there was any.
pub fn loss_line(m: &LossMargin) -> String {
    let line = loss_line_without_fallback(m);
    match m.command_fallback_fraction_at_margin {
        Some(f) if f > 0.0 => format!("{line}; command fallback {:.1} % of area-steps", f * 100.0),
        _ => line,
    }
}

fn loss_line_without_fallback(m: &LossMargin) -> String {
    let runs = count(m.evaluations as u64, "run", "runs");
    let p = |v: f64| format!("{v:.*}", crate::output::decimals_for(m.tolerance));
    match (m.stable_probability, m.unstable_probability) {
        (None, _) => format!(
            "{:<8} unstable on {} even without loss ({runs})",
            m.controller, m.channel
        ),
        (Some(s), Some(u)) => format!(
            "{:<8} loss margin on {} {} (stable at {}, unstable at {}; resolution {}, seed {}, {runs})",
            m.controller,
            m.channel,
            p(s),
            p(s),
            p(u),
            m.tolerance,
            m.seed
        ),
        (Some(_), None) => format!(
            "{:<8} stable on {} at every loss rate up to 1 (seed {}, {runs})",
            m.controller, m.channel, m.seed
        ),
    }
}

fn write_margin_files(out: &Path, result: &MarginResult, limit_steps: u32) -> Result<()> {
    create_dir(out)?;
    write_file(
        &out.join("margin.json"),
        serde_json::to_string_pretty(result)?,
    )?;
    let opt = |v: Option<f64>| v.map_or(String::new(), super::csv_f64);
    let mut csv =
        String::from("controller,channel,quantity,stable,unstable,tolerance,seed,evaluations,command_fallback_fraction_at_margin\n");
    for m in &result.delay {
        csv.push_str(&format!(
            "{},{},delay_s,{},{},{},,{},\n",
            m.controller,
            m.channel,
            opt(m.stable_s),
            opt(m.unstable_steps.map(|u| u as f64 * result.step_s)),
            m.tolerance_s,
            m.evaluations
        ));
    }
    for m in &result.loss {
        csv.push_str(&format!(
            "{},{},loss,{},{},{},{},{},{}\n",
            m.controller,
            m.channel,
            opt(m.stable_probability),
            opt(m.unstable_probability),
            m.tolerance,
            m.seed,
            m.evaluations,
            opt(m.command_fallback_fraction_at_margin)
        ));
    }
    for m in &result.jitter {
        csv.push_str(&format!(
            "{},{},jitter_s,{},{},{},{},{},{}\n",
            m.controller,
            m.channel,
            opt(m.stable_s),
            opt(m.unstable_steps.map(|u| u as f64 * result.step_s)),
            m.tolerance_s,
            m.seed,
            m.evaluations,
            opt(m.command_fallback_fraction_at_margin)
        ));
    }
    write_file(&out.join("margin.csv"), csv)?;
    let h = result.step_s;
    let mut panels = Vec::new();
    if !result.delay.is_empty() {
        panels.push(MarginPanel {
            title: format!(
                "Delay margin (bar: largest stable delay; whisker: to the first unstable; resolution {h} s)"
            ),
            x_desc: "fixed one-way delay (s, log scale)".into(),
            log_x: true,
            bars: result
                .delay
                .iter()
                .map(|m| {
                    let who = (m.controller.as_str(), m.channel.as_str());
                    step_bar(who, m.stable_s, m.unstable_steps, h, limit_steps, "delay")
                })
                .collect(),
        });
    }
    if !result.loss.is_empty() {
        let seed = result.loss[0].seed;
        panels.push(MarginPanel {
            title: format!(
                "Loss margin (Bernoulli, seed {seed}; whisker: to the first unstable rate)"
            ),
            x_desc: "loss probability".into(),
            log_x: false,
            bars: result
                .loss
                .iter()
                .map(|m| MarginBar {
                    label: format!("{} / {}", m.controller, m.channel),
                    stable: m.stable_probability,
                    unstable: m.unstable_probability,
                    text: match (m.stable_probability, m.unstable_probability) {
                        (None, _) => "unstable without loss".into(),
                        (Some(s), Some(u)) => format!("{s} (unstable at {u})"),
                        (Some(_), None) => "stable up to 1".into(),
                    },
                })
                .collect(),
        });
    }
    if !result.jitter.is_empty() {
        let seed = result.jitter[0].seed;
        panels.push(MarginPanel {
            title: format!(
                "Jitter margin (uniform width, seed {seed}; whisker: to the first unstable; resolution {h} s)"
            ),
            x_desc: "jitter width J, delay + U[0, J) (s, log scale)".into(),
            log_x: true,
            bars: result
                .jitter
                .iter()
                .map(|m| {
                    let who = (m.controller.as_str(), m.channel.as_str());
                    step_bar(who, m.stable_s, m.unstable_steps, h, limit_steps, "jitter")
                })
                .collect(),
        });
    }
    if panels.is_empty() {
        return remove_stale(&out.join("margin.png"));
    }
    write_margin_plot(
        &out.join("margin.png"),
        &format!("Stability margins, scenario {}", result.scenario),
        &panels,
    )
    .context("writing margin.png")?;
    Ok(())
}

/// The bar of a margin searched in whole steps of `step_s` (delay, jitter) for `(controller,
/// channel)`.
fn step_bar(
    (controller, channel): (&str, &str),
    stable_s: Option<f64>,
    unstable_steps: Option<u32>,
    step_s: f64,
    limit_steps: u32,
    quantity: &str,
) -> MarginBar {
    let unstable = unstable_steps.map(|u| u as f64 * step_s);
    MarginBar {
        label: format!("{controller} / {channel}"),
        stable: stable_s,
        unstable,
        text: match (stable_s, unstable) {
            (None, _) => format!("unstable without {quantity}"),
            (Some(s), Some(u)) => format!("{s:.2} s (unstable at {u:.2} s)"),
            (Some(_), None) => format!("> {:.2} s (search limit)", limit_steps as f64 * step_s),
        },
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct MonteCarloArgs {
    /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
    pub scenario: PathBuf,
    /// Number of perturbed plants, in 1..=1000000.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Half-width of the uniform parameter draw, in percent of the nominal value, in [0, 100).
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    pub spread: f64,
    /// Controllers, comma separated (gitsmc, pi, none; mixed: the scenario's per-area kinds); each runs on every sampled plant.
    #[arg(long, value_delimiter = ',', default_value = "gitsmc,pi")]
    pub controller: Vec<String>,
    /// Seed of the parameter draws (the same seed draws the same plants).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Each sample also draws its own seeds for every impairment channel and for the noise
    /// (from --seed and the sample): the spread of the network's and the noise's randomness,
    /// alone with --spread 0.
    #[arg(long)]
    pub vary_seeds: bool,
    /// Parallel runs (default: available parallelism).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Results directory (montecarlo.json, montecarlo.csv, montecarlo.md, montecarlo.png).
    #[arg(long, default_value = "results/montecarlo")]
    pub out: PathBuf,
    /// Print the JSON result on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn montecarlo(args: &MonteCarloArgs, set: &[String]) -> Result<()> {
    let spec = MonteCarloSpec {
        samples: args.samples,
        spread_percent: args.spread,
        controllers: parse_controllers("--controller", &args.controller)?,
        seed: args.seed,
        jobs: jobs_or_default(args.jobs)?,
        vary_seeds: args.vary_seeds,
    };
    spec.validate()?;
    let scenario = load(&args.scenario, set)?;
    if spec.vary_seeds
        && scenario
            .file
            .impairments
            .is_transparent(scenario.area_count())
        && !scenario.file.disturbances.noise.enabled
    {
        eprintln!(
            "warning: --vary-seeds: no channel is impaired and the noise is off, so the samples' \
             own seeds change nothing (set impairments.<channel>.* or disturbances.noise.enabled)"
        );
    }
    let out = &args.out;
    // Before the samples: an --out that cannot be made fails at once, not after them.
    create_dir(out)?;
    write_resolved(out, &scenario)?;
    let bar = progress(spec.samples as u64, "montecarlo", show_progress());
    catch_interrupts();
    let result = run_montecarlo_until(&scenario, &spec, &bar, &interrupted)?;
    write_file(
        &out.join("montecarlo.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    write_file(&out.join("montecarlo.csv"), result.csv())?;
    let table = result.table();
    write_file(&out.join("montecarlo.md"), &table)?;
    let panel = |title: &str, get: fn(&super::RunMetrics) -> f64| SpreadPanel {
        title: title.to_string(),
        y_desc: format!("{title} (log scale)"),
        groups: result
            .controllers
            .iter()
            .enumerate()
            .map(|(ci, name)| {
                let s = &result.summary[ci];
                SpreadGroup {
                    label: format!("{name} ({}/{} stable)", s.stable, s.samples),
                    values: result
                        .runs
                        .iter()
                        .map(|r| &r.results[ci])
                        .filter(|m| m.stable)
                        .map(get)
                        .collect(),
                    nominal: Some(get(&s.nominal)),
                }
            })
            .collect(),
    };
    write_spread_plot(
        &out.join("montecarlo.png"),
        &format!(
            "Monte Carlo: {} within +-{} % (seed {}); box p5-p95, whiskers min-max, diamond nominal",
            result.samples_label(), result.spread_percent, result.seed
        ),
        &[
            panel("ISE", |m| m.ise),
            panel("ITAE", |m| m.itae),
            panel("peak |df| (pu)", |m| m.peak_abs_df),
        ],
    )
    .context("writing montecarlo.png")?;
    if args.json {
        outln!("{}", serde_json::to_string(&result)?);
    } else {
        outln!(
            "scenario {}: {} x {} in {:.2} s on {}",
            result.scenario,
            result.samples_label(),
            count(result.controllers.len() as u64, "controller", "controllers"),
            result.wall_s,
            count(spec.jobs as u64, "job", "jobs")
        );
        out!("{table}");
        outln!("results in {}", out.display());
    }
    if !result.complete {
        eprintln!(
            "montecarlo interrupted: {} of {} samples ran (montecarlo.json: \"complete\": false)",
            result.samples_done, result.samples
        );
        bail!("interrupted; partial results written to {}", out.display());
    }
    Ok(())
}
