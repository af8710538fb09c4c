//! The `coordinator` command: simulate, compare (and later run, sweep ...).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use controller_node::{ControllerConfig, ControllerKind};
use coordinator::experiments::{config_for, ControllerChoice, CONTROLLER_CHOICES};
use coordinator::output::{count, create_dir, write_file};
use coordinator::report::{area_table, index_table, summarize, write_csv, Summary};
use coordinator::scenario::Scenario;
use coordinator::sim::{linear_spectral_radius, simulate};
use coordinator::trace::RunTrace;
use coordinator::{out, outln};

#[derive(Parser)]
#[command(
    name = "coordinator",
    version,
    about = "Distributed real-time LFC testbed: scenarios, runs, reports"
)]
struct Cli {
    /// Override any scenario field: --set dotted.path=value, e.g. controller.pi.kp=0.5 or
    /// time.duration_s=20 (repeatable; for every subcommand that reads a scenario, not
    /// bench-compare).
    #[arg(long = "set", global = true, value_name = "KEY=VALUE")]
    set: Vec<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in one process (no network).
    Simulate {
        /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
        scenario: PathBuf,
        /// Controller(s) to run on every area; comma separated (gitsmc,pi,none; mixed: the
        /// scenario's per-area kinds). Default: the scenario's [controller] as written.
        #[arg(long, value_delimiter = ',')]
        controller: Vec<String>,
        /// Results directory (CSV, JSON summary, PNG plots).
        #[arg(long, default_value = "results/simulate")]
        out: PathBuf,
        /// Print the JSON summary on stdout (an array when several controllers run).
        #[arg(long)]
        json: bool,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
    /// Run the scenario distributed: one plant and one controller process per area over Zenoh.
    Run {
        /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
        scenario: PathBuf,
        /// Time mode: lockstep (deterministic, data driven, bit-identical to simulate) or
        /// realtime (plants paced by the wall clock times --speed; overruns, jitter, latency).
        #[arg(long, value_enum, default_value = "lockstep")]
        mode: ModeArg,
        /// Controller law for every area: gitsmc, pi or none, or mixed (the scenario's
        /// per-area kinds; default: the scenario's [controller] as written).
        #[arg(long)]
        controller: Option<String>,
        /// Realtime speed factor, simulated seconds per wall-clock second, in [0.001, 10000]
        /// (1 = wall clock; default: the scenario's runtime.speed_factor, 1 unless set).
        /// Realtime only: lockstep runs as fast as the nodes can.
        #[arg(long)]
        speed: Option<f64>,
        /// Results directory (CSV, JSON summary, run.mcap recording, PNG plots,
        /// scenario.resolved.toml, nodes/ configs, logs/ node logs).
        #[arg(long, default_value = "results/run")]
        out: PathBuf,
        /// Print the JSON summary on stdout instead of the tables.
        #[arg(long)]
        json: bool,
        /// Drive nodes started by hand (configs are written to OUT/nodes/) instead of spawning.
        #[arg(long)]
        attach: bool,
        /// A node an outside process provides (hardware-in-the-loop stand-in), e.g.
        /// `--external controller-1`: not spawned, waited for (repeatable).
        #[arg(long, value_name = "ROLE-AREA")]
        external: Vec<String>,
        /// Directory of the plant-node and controller-node binaries (default: next to this one).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
        /// Run id used in the key expressions lfc/<run>/... (default: generated).
        #[arg(long)]
        run_id: Option<String>,
        /// Give up when no step progress is seen for this many wall-clock seconds, in (0, 86400].
        #[arg(long, default_value_t = 60.0)]
        stall_timeout_s: f64,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        #[command(flatten)]
        zenoh: transport::ZenohArgs,
    },
    /// The largest fixed delay (one step resolution) and, separately, the largest loss rate
    /// (fixed seed) on a channel at which a controller stays stable (in-process, bisection).
    Margin(coordinator::experiments::cli::MarginArgs),
    /// The grid delay x loss x controller, in parallel: ISE, ITAE, peak |df|, stable per cell.
    Sweep(coordinator::experiments::cli::SweepArgs),
    /// Plant parameters drawn within +-P % while the controllers keep the nominal model.
    Montecarlo(coordinator::experiments::cli::MonteCarloArgs),
    /// Per-node Zenoh configs, a CA and certificates, and access-control rules for a scenario
    /// (mutual TLS through one router; docs/deploy.md).
    DeployConfig {
        /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
        scenario: PathBuf,
        /// Directory for the CA, the certificates (certs/), the per-node Zenoh configs
        /// (ROLE-I.json5, router.json5, coordinator.json5) and deployment.json.
        #[arg(long)]
        out: PathBuf,
        /// Router endpoint the nodes connect to, tls/HOST:PORT (repeatable; default
        /// tls/127.0.0.1:7447). Its hosts go into the router's certificate.
        #[arg(long = "router", value_name = "ENDPOINT")]
        routers: Vec<String>,
        /// Endpoint the router listens on (repeatable; default tls/0.0.0.0:PORT).
        #[arg(long = "router-listen", value_name = "ENDPOINT")]
        router_listen: Vec<String>,
        /// Pin the rules to one run id (default: any run id).
        #[arg(long)]
        run_id: Option<String>,
        /// Write access_control disabled (TLS only): a baseline, not a deployment.
        #[arg(long)]
        no_acl: bool,
        /// Directory the configs name for ca.pem and certs/ (default: OUT, absolute).
        #[arg(long)]
        cert_dir: Option<PathBuf>,
        /// Validity of the CA and the certificates, in days.
        #[arg(long, default_value_t = 365)]
        valid_days: u32,
        /// Also issue a certificate with no rights (repeatable), e.g. for a monitoring tool.
        #[arg(long = "extra-cert", value_name = "NAME")]
        extra_certs: Vec<String>,
    },
    /// Every speed figure (in-process vs scipy, scaling, recorder, batch, lockstep and realtime
    /// over Zenoh) beside the baseline it is judged against, in one invocation (results/bench/;
    /// docs/benchmarks.md).
    Bench(coordinator::bench::BenchArgs),
    /// Two bench.json files side by side: each figure with NEW/BASE, both targets' verdicts,
    /// and a warning first when they ran on different machines.
    BenchCompare {
        /// The earlier bench.json.
        base: PathBuf,
        /// The later bench.json.
        new: PathBuf,
    },
    /// The scenario's exact discrete-time hybrid model as JSON, for peer tools (scripts/peers/).
    ExportModel(coordinator::bench::ExportArgs),
    /// Rebuild a run's results from its recording (run.mcap): the trace, indices, summary, CSV
    /// and plots, also from the unfinished recording of a run whose coordinator died.
    Report {
        /// The recording, e.g. results/paper/run.mcap.
        recording: PathBuf,
        /// Results directory (default: `report/` beside the recording).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the JSON summary on stdout.
        #[arg(long)]
        json: bool,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
    },
    /// GITSMC vs the paper-style PI vs an ISE-optimal PI, as the paper's table.
    Compare {
        /// Scenario file (TOML), e.g. deploy/scenarios/paper.toml.
        scenario: PathBuf,
        /// Results directory (compare.md, compare.json, each controller's CSV and JSON summary,
        /// PNG plots).
        #[arg(long, default_value = "results/compare")]
        out: PathBuf,
        /// Print compare.json on stdout instead of the table.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ModeArg {
    Lockstep,
    Realtime,
}

fn main() {
    // The start time every result's provenance gives (a long sweep is written much later).
    coordinator::provenance::mark_start();
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // Same runtime layout as the spawned nodes (launch.rs); set before any thread exists.
        std::env::set_var("ZENOH_RUNTIME", coordinator::launch::ZENOH_RUNTIME_HANDOVER);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(transport::stderr_colours())
        .init();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Bench(a) => coordinator::bench::cmd_bench(&a, &cli.set),
        Command::BenchCompare { base, new } => {
            if let Some(s) = cli.set.first() {
                anyhow::bail!("--set {s}: bench-compare reads no scenario (only two bench.json)");
            }
            coordinator::bench_compare::cmd_bench_compare(&base, &new)
        }
        Command::ExportModel(a) => coordinator::bench::cmd_export(&a, &cli.set),
        Command::Simulate {
            scenario,
            controller,
            out,
            json,
            no_plots,
        } => cmd_simulate(&scenario, &cli.set, &controller, &out, json, no_plots),
        Command::Compare {
            scenario,
            out,
            json,
        } => cmd_compare(&scenario, &cli.set, &out, json),
        Command::Report {
            recording,
            out,
            json,
            no_plots,
        } => {
            if let Some(s) = cli.set.first() {
                anyhow::bail!(
                    "--set {s}: report rebuilds the run the recording holds, with its own scenario"
                );
            }
            let out =
                out.unwrap_or_else(|| recording.parent().unwrap_or(Path::new(".")).join("report"));
            cmd_report(&recording, &out, json, no_plots)
        }
        Command::DeployConfig {
            scenario,
            out,
            routers,
            router_listen,
            run_id,
            no_acl,
            cert_dir,
            valid_days,
            extra_certs,
        } => {
            let scenario = load(&scenario, &cli.set)?;
            let opts = coordinator::deploy::DeployOptions {
                out,
                routers,
                router_listen,
                run_id,
                acl: !no_acl,
                cert_dir,
                valid_days,
                extra_certs,
            };
            coordinator::deploy::cmd_deploy_config(&scenario, &opts)
        }
        Command::Margin(args) => coordinator::experiments::cli::margin(&args, &cli.set),
        Command::Sweep(args) => coordinator::experiments::cli::sweep(&args, &cli.set),
        Command::Montecarlo(args) => coordinator::experiments::cli::montecarlo(&args, &cli.set),
        Command::Run {
            scenario,
            mode,
            controller,
            speed,
            out,
            json,
            attach,
            external,
            bin_dir,
            run_id,
            stall_timeout_s,
            no_plots,
            zenoh,
        } => {
            let scenario = load(&scenario, &cli.set)?;
            let controller = match controller {
                Some(name) => choice(&name)?.config(&scenario),
                None => scenario.file.controller.clone(),
            };
            let speed_factor = speed.unwrap_or(scenario.file.runtime.speed_factor);
            let allowed = coordinator::scenario::SPEED_FACTOR_RANGE;
            let (lo, hi) = (*allowed.start(), *allowed.end());
            if !allowed.contains(&speed_factor) {
                anyhow::bail!("--speed {speed_factor:?}: outside the allowed range [{lo}, {hi}]");
            }
            if !(stall_timeout_s.is_finite()
                && stall_timeout_s > 0.0
                && stall_timeout_s <= 86_400.0)
            {
                anyhow::bail!(
                    "--stall-timeout-s {stall_timeout_s:?}: outside the allowed range (0, 86400]"
                );
            }
            let areas = scenario.area_count();
            for name in &external {
                let known = name
                    .split_once('-')
                    .filter(|(role, _)| *role == "plant" || *role == "controller")
                    .and_then(|(_, area)| area.parse::<usize>().ok())
                    .is_some_and(|area| (1..=areas).contains(&area));
                if !known {
                    anyhow::bail!(
                        "--external {name}: not a node of this scenario; allowed are plant-I and \
                         controller-I with I in 1..={areas}"
                    );
                }
            }
            let opts = coordinator::distributed::RunOptions {
                mode: match mode {
                    ModeArg::Lockstep => coordinator::distributed::TimeMode::Lockstep,
                    ModeArg::Realtime => coordinator::distributed::TimeMode::Realtime,
                },
                speed_factor,
                controller,
                out,
                attach,
                external,
                zenoh,
                bin_dir,
                run_id,
                stall_timeout_s,
            };
            cmd_run(&scenario, &opts, json, no_plots)
        }
    }
}

fn load(path: &Path, set: &[String]) -> Result<Scenario> {
    Scenario::load(path, set).map_err(anyhow::Error::new)
}

fn choice(name: &str) -> Result<ControllerChoice> {
    ControllerChoice::from_name(name.trim())
        .with_context(|| format!("--controller {name}: allowed are {CONTROLLER_CHOICES}"))
}

/// The configurations `--controller` names; none named: the scenario's, as written.
fn parse_controllers(scenario: &Scenario, names: &[String]) -> Result<Vec<ControllerConfig>> {
    if names.is_empty() {
        return Ok(vec![scenario.file.controller.clone()]);
    }
    names
        .iter()
        .map(|n| Ok(choice(n)?.config(scenario)))
        .collect()
}

fn run_inprocess(scenario: &Scenario, cfg: &ControllerConfig) -> Result<(RunTrace, Summary)> {
    let started = Instant::now();
    let trace = simulate(scenario, cfg)?;
    let wall = started.elapsed().as_secs_f64();
    let summary = summarize(
        scenario,
        &trace,
        "inprocess",
        wall,
        linear_spectral_radius(scenario, cfg),
    );
    Ok((trace, summary))
}

fn write_run(out: &Path, trace: &RunTrace, summary: &Summary, scenario: &Scenario) -> Result<()> {
    create_dir(out)?;
    let stem = &summary.controller;
    // Smallest first: on a full disk the summary (a few KB) still gets written when the
    // trace (tens of MB) no longer fits.
    write_file(
        &out.join(format!("{stem}.summary.json")),
        serde_json::to_string_pretty(summary)?,
    )?;
    write_file(
        &out.join("scenario.resolved.toml"),
        scenario.complete_toml(),
    )?;
    let csv = out.join(format!("{stem}.csv"));
    write_csv(&csv, trace).with_context(|| format!("writing {}", csv.display()))?;
    Ok(())
}

fn cmd_simulate(
    path: &Path,
    set: &[String],
    controllers: &[String],
    out: &Path,
    json: bool,
    no_plots: bool,
) -> Result<()> {
    let scenario = load(path, set)?;
    let configs = parse_controllers(&scenario, controllers)?;
    let mut runs = Vec::new();
    for config in &configs {
        let (trace, summary) = run_inprocess(&scenario, config)?;
        write_run(out, &trace, &summary, &scenario)?;
        runs.push((trace, summary));
    }
    if !no_plots {
        let traces: Vec<&RunTrace> = runs.iter().map(|(t, _)| t).collect();
        coordinator::plots::write_plots(out, &traces).context("writing plots")?;
    }
    let summaries: Vec<&Summary> = runs.iter().map(|(_, s)| s).collect();
    if json {
        if summaries.len() == 1 {
            outln!("{}", serde_json::to_string(summaries[0])?);
        } else {
            outln!("{}", serde_json::to_string(&summaries)?);
        }
    } else {
        outln!(
            "scenario {} ({} areas, {} steps of {} s)",
            scenario.name(),
            scenario.area_count(),
            scenario.steps,
            scenario.step_s()
        );
        out!("{}", index_table(&summaries));
        for s in &summaries {
            outln!("\n{}:", s.controller);
            out!("{}", area_table(s));
        }
        outln!("\nresults in {}", out.display());
    }
    Ok(())
}

fn cmd_report(recording: &Path, out: &Path, json: bool, no_plots: bool) -> Result<()> {
    let r = coordinator::replay::replay(recording)?;
    let mut summary = summarize(&r.scenario, &r.trace, &r.mode, 0.0, None);
    let steps = summary.steps;
    if !summary.complete {
        summary.stop_reason = Some(format!(
            "rebuilt from {} recording that ends at step {steps} of {}",
            if r.finished { "a" } else { "an unfinished" },
            summary.steps_planned
        ));
    }
    write_run(out, &r.trace, &summary, &r.scenario)?;
    if !no_plots {
        coordinator::plots::write_plots(out, &[&r.trace]).context("writing plots")?;
    }
    if json {
        outln!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    outln!(
        "recording {} ({}): scenario {}, {} ({} areas), {} of {} steps{}",
        recording.display(),
        if r.finished {
            "finished"
        } else {
            "unfinished: read up to where it was cut"
        },
        r.scenario.name(),
        r.mode,
        r.scenario.area_count(),
        steps,
        summary.steps_planned,
        if r.skipped > 0 {
            format!("; {} measurement messages not usable, skipped", r.skipped)
        } else {
            String::new()
        }
    );
    out!("{}", index_table(&[&summary]));
    outln!("\n{}:", summary.controller);
    out!("{}", area_table(&summary));
    outln!(
        "\nresults in {} ({}; the nodes' process figures and the transport's latencies are in the live run's summary only)",
        out.display(),
        if r.trace.network.is_empty() {
            "no channel counters: the recording lacks a node's status report"
        } else {
            "channel counters and fallbacks from the nodes' last recorded status reports"
        }
    );
    Ok(())
}

fn cmd_compare(path: &Path, set: &[String], out: &Path, json: bool) -> Result<()> {
    let scenario = load(path, set)?;
    create_dir(out)?;
    write_file(
        &out.join("scenario.resolved.toml"),
        scenario.complete_toml(),
    )?;
    // The search is most of the time; Ctrl-C there keeps the two runs that finished.
    transport::install_signal_handlers();
    let (g_trace, mut gitsmc) =
        run_inprocess(&scenario, &config_for(&scenario, ControllerKind::Gitsmc))?;
    let (p_trace, mut pi) = run_inprocess(&scenario, &config_for(&scenario, ControllerKind::Pi))?;
    gitsmc.controller = "gitsmc".into();
    pi.controller = "pi-paper".into();
    let Some(search) = coordinator::compare::ise_optimal_pi_until(
        &scenario,
        &scenario.file.controller,
        &transport::shutdown_requested,
    )?
    else {
        return compare_interrupted(out, &scenario, [(g_trace, gitsmc), (p_trace, pi)]);
    };
    let mut best_cfg = config_for(&scenario, ControllerKind::Pi);
    best_cfg.pi.kp = search.kp;
    best_cfg.pi.ki = search.ki;
    let (b_trace, mut best) = run_inprocess(&scenario, &best_cfg)?;
    best.controller = "pi-ise-optimal".into();
    // A scenario whose areas run different laws: its own mix beside the whole-grid kinds.
    let areas = scenario.area_count();
    let mix = if scenario.file.controller.label(areas) == controller_node::laws::MIXED_LABEL {
        Some(run_inprocess(&scenario, &scenario.file.controller)?)
    } else {
        None
    };
    let mut traces = vec![g_trace, p_trace, b_trace];
    let mut summaries = vec![&gitsmc, &pi, &best];
    if let Some((t, s)) = &mix {
        traces.push(t.clone());
        summaries.push(s);
    }
    for (t, s) in traces.iter_mut().zip(&summaries) {
        t.controller = s.controller.clone();
        write_run(out, t, s, &scenario)?;
    }
    coordinator::plots::write_plots(out, &traces.iter().collect::<Vec<_>>())?;
    let rel = |a: f64, b: f64| 100.0 * (b - a) / b;
    let mut md = String::new();
    md.push_str(&format!("# {}: GITSMC vs PI\n\n", scenario.name()));
    md.push_str(&format!(
        "paper-style PI: kp = {}, ki = {}; ISE-optimal PI: kp = {:.4}, ki = {:.4} ({} runs searched)\n\n",
        pi_gain(&scenario).0, pi_gain(&scenario).1, search.kp, search.ki, search.evaluations
    ));
    md.push_str("| index | GITSMC | PI (paper-style) | improvement | PI (ISE-optimal) | improvement |\n|---|---|---|---|---|---|\n");
    let rows = [
        (
            "ITAE",
            gitsmc.indices.itae,
            pi.indices.itae,
            best.indices.itae,
        ),
        ("IAE", gitsmc.indices.iae, pi.indices.iae, best.indices.iae),
        (
            "ITSE",
            gitsmc.indices.itse,
            pi.indices.itse,
            best.indices.itse,
        ),
        ("ISE", gitsmc.indices.ise, pi.indices.ise, best.indices.ise),
    ];
    for (name, g, p, b) in rows {
        md.push_str(&format!(
            "| {name} | {g:.6e} | {p:.6e} | {:+.1} % | {b:.6e} | {:+.1} % |\n",
            rel(g, p),
            rel(g, b)
        ));
    }
    md.push_str("\nimprovement = (PI - GITSMC) / PI: positive means GITSMC is lower (better).\n");
    if let Some((_, m)) = &mix {
        let laws: Vec<String> = m
            .areas
            .iter()
            .map(|a| format!("area {} {}", a.area, a.controller))
            .collect();
        md.push_str(&format!(
            "\nThe scenario's own areas ({}):\n\n| index | mixed | GITSMC in every area | PI (paper-style) in every area |\n|---|---|---|---|\n",
            laws.join(", ")
        ));
        for (name, x, g, p) in [
            ("ITAE", m.indices.itae, gitsmc.indices.itae, pi.indices.itae),
            ("IAE", m.indices.iae, gitsmc.indices.iae, pi.indices.iae),
            ("ITSE", m.indices.itse, gitsmc.indices.itse, pi.indices.itse),
            ("ISE", m.indices.ise, gitsmc.indices.ise, pi.indices.ise),
        ] {
            md.push_str(&format!("| {name} | {x:.6e} | {g:.6e} | {p:.6e} |\n"));
        }
    }
    write_file(&out.join("compare.md"), &md)?;
    let result = serde_json::json!({
        "schema": "lfc-compare/1",
        "scenario": scenario.name(),
        "provenance": coordinator::provenance::Provenance::of(&scenario),
        "base_overrides": scenario.overrides,
        "complete": true,
        "gitsmc": gitsmc,
        "pi_paper": pi,
        "pi_ise_optimal": best,
        "pi_search": search,
        // The scenario as written, when its areas run different laws (null otherwise).
        "mixed": mix.as_ref().map(|(_, s)| s),
        "improvement_percent": {
            "vs_pi_paper": {"ITAE": rel(gitsmc.indices.itae, pi.indices.itae), "IAE": rel(gitsmc.indices.iae, pi.indices.iae), "ITSE": rel(gitsmc.indices.itse, pi.indices.itse), "ISE": rel(gitsmc.indices.ise, pi.indices.ise)},
            "vs_pi_ise_optimal": {"ITAE": rel(gitsmc.indices.itae, best.indices.itae), "IAE": rel(gitsmc.indices.iae, best.indices.iae), "ITSE": rel(gitsmc.indices.itse, best.indices.itse), "ISE": rel(gitsmc.indices.ise, best.indices.ise)},
        }
    });
    write_file(
        &out.join("compare.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    if json {
        outln!("{}", serde_json::to_string(&result)?);
    } else {
        out!("{md}");
        outln!("\nresults in {}", out.display());
    }
    Ok(())
}

/// `compare` stopped during the PI search: the two runs that finished are written as usual,
/// and compare.json / compare.md say that the comparison itself is missing (overwriting an
/// earlier run's, which would otherwise pass for this one's).
fn compare_interrupted(
    out: &Path,
    scenario: &Scenario,
    finished: [(RunTrace, Summary); 2],
) -> Result<()> {
    let mut names = Vec::new();
    for (mut t, s) in finished {
        t.controller = s.controller.clone();
        write_run(out, &t, &s, scenario)?;
        names.push(s);
    }
    let result = serde_json::json!({
        "schema": "lfc-compare/1",
        "scenario": scenario.name(),
        "provenance": coordinator::provenance::Provenance::of(scenario),
        "base_overrides": scenario.overrides,
        "complete": false,
        "interrupted": true,
        "finished": names.iter().map(|s| s.controller.as_str()).collect::<Vec<_>>(),
        "gitsmc": names[0],
        "pi_paper": names[1],
        "pi_ise_optimal": null,
        "pi_search": null,
    });
    write_file(
        &out.join("compare.json"),
        serde_json::to_string_pretty(&result)?,
    )?;
    write_file(
        &out.join("compare.md"),
        format!(
            "# {}: GITSMC vs PI\n\ninterrupted during the ISE-optimal PI search: no comparison. \
             Finished: gitsmc and pi-paper (gitsmc.summary.json, pi-paper.summary.json).\n",
            scenario.name()
        ),
    )?;
    eprintln!(
        "compare interrupted during the ISE-optimal PI search: gitsmc and pi-paper finished and \
         were written; no comparison (compare.json: \"complete\": false)"
    );
    anyhow::bail!("interrupted; partial results written to {}", out.display())
}

fn cmd_run(
    scenario: &Scenario,
    opts: &coordinator::distributed::RunOptions,
    json: bool,
    no_plots: bool,
) -> Result<()> {
    transport::install_signal_handlers();
    let started = Instant::now();
    let (outcome, error) = match coordinator::distributed::run_distributed(scenario, opts) {
        Ok(o) => (o, None),
        Err(e) => match e.downcast::<coordinator::distributed::RunFailed>() {
            Ok(failed) => {
                let msg = failed.message.clone();
                (*failed.outcome, Some(msg))
            }
            Err(e) => return Err(e),
        },
    };
    let wall = started.elapsed().as_secs_f64();
    let mut summary = summarize(
        scenario,
        &outcome.trace,
        opts.mode.name(),
        wall,
        linear_spectral_radius(scenario, &opts.controller),
    );
    summary.nodes = Some(outcome.nodes.clone());
    summary.transport = Some(outcome.transport.clone());
    if outcome.interrupted || error.is_some() {
        summary.complete = false;
        summary.stop_reason = Some(match &error {
            Some(e) => e.clone(),
            None => "interrupted".to_string(),
        });
    }
    // Whatever happened, what was recorded is written.
    write_run(&opts.out, &outcome.trace, &summary, scenario)?;
    if !no_plots && outcome.trace.len() > 1 {
        if let Err(e) = coordinator::plots::write_plots(&opts.out, &[&outcome.trace]) {
            eprintln!("warning: plots not written: {e}");
        }
    }
    if json {
        outln!("{}", serde_json::to_string(&summary)?);
    } else {
        outln!(
            "scenario {} distributed ({}), {} areas, {} steps, {:.2} s wall",
            scenario.name(),
            opts.mode.name(),
            scenario.area_count(),
            outcome.trace.len().saturating_sub(1),
            wall
        );
        out!("{}", index_table(&[&summary]));
        out!("{}", area_table(&summary));
        let t = &outcome.transport;
        let lat = &t["latency_measurement_to_command_s"];
        // The pace only means something in realtime: there, whether the plants kept the
        // requested speed comes first (a run at half the speed is another experiment).
        let pace = match (
            t["speed_factor"].as_f64(),
            t["effective_speed_factor"].as_f64(),
        ) {
            (Some(requested), Some(achieved)) => format!(
                " at speed {achieved:.2} of the {requested} requested{}, {}",
                if achieved < 0.95 * requested {
                    " (the plants could not keep the pace)"
                } else {
                    ""
                },
                count(
                    t["deadline_overruns"].as_u64().unwrap_or(0),
                    "deadline overrun",
                    "deadline overruns"
                )
            ),
            _ => String::new(),
        };
        outln!(
            "\ntransport: {} messages recorded, {:.0} control steps/s{pace}, \
             measurement-to-command p50 {:.3} ms p99 {:.3} ms, {} decode errors, {} rejected \
             (all figures in {}.summary.json)",
            t["recorded_messages"],
            t["control_steps_per_s"].as_f64().unwrap_or(0.0),
            lat["p50_max_over_areas"].as_f64().unwrap_or(0.0) * 1e3,
            lat["p99_max_over_areas"].as_f64().unwrap_or(0.0) * 1e3,
            t["decode_errors"],
            t["rejected"],
            summary.controller
        );
        let ld = &t["loop_delay"];
        if let Some(p99) = ld["command_delay_steps_p99"].as_u64() {
            let margin = match (
                ld["delay_margin_steps"].as_u64(),
                ld["delay_margin_beyond_limit"].as_bool(),
            ) {
                (Some(m), Some(true)) => {
                    format!("stable in-process at every delay up to {m} steps")
                }
                (Some(m), _) => format!("in-process delay margin {m} steps"),
                (None, _) => match ld["delay_margin_error"].as_str() {
                    Some(why) => format!("delay margin {why}"),
                    None => "unstable in-process even with one step of delay".to_string(),
                },
            };
            outln!(
                "loop delay: p50 {} / p99 {p99} / p99.9 {} steps of command delay ({margin}; {})",
                ld["command_delay_steps_p50"],
                ld["command_delay_steps_p999"],
                match ld["p99_within_delay_margin"].as_bool() {
                    Some(true) => "p99 within it",
                    Some(false) => "p99 BEYOND it",
                    None => "not compared",
                }
            );
        }
        let skew = &t["area_clock_skew"];
        if let (Some(max), Some(p99)) = (skew["max_steps"].as_u64(), skew["p99_steps"].as_u64()) {
            outln!(
                "area clock skew: p99 {p99} / max {max} steps ({:.3} s simulated) between two \
                 areas' clocks (neighbours held within {} steps)",
                skew["max_simulated_s"].as_f64().unwrap_or(0.0),
                skew["neighbour_lead_bound_steps"]
            );
        }
        outln!(
            "results in {} (recording {})",
            opts.out.display(),
            outcome.recording.display()
        );
    }
    if outcome.interrupted {
        anyhow::bail!(
            "interrupted; partial results written to {}",
            opts.out.display()
        );
    }
    if let Some(e) = error {
        anyhow::bail!("{e}; partial results written to {}", opts.out.display());
    }
    Ok(())
}

fn pi_gain(s: &Scenario) -> (f64, f64) {
    (s.file.controller.pi.kp, s.file.controller.pi.ki)
}
