//! The experiment commands: margin (delay and loss) against direct runs, the sweep grid, Monte
//! Carlo, and bad input.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use controller_node::ControllerKind;
use coordinator::compare::delay_margin_on;
use coordinator::experiments::cli::{fallback_warning, loss_line};
use coordinator::experiments::margin::loss_margin;
use coordinator::experiments::montecarlo::{perturbed_scenario, run_montecarlo, MonteCarloSpec};
use coordinator::experiments::sweep::{run_sweep, SweepSpec};
use coordinator::experiments::{config_for, metrics, parse_list, Channel};
use coordinator::indices::is_stable;
use coordinator::scenario::Scenario;
use coordinator::sim::simulate;
use indicatif::ProgressBar;
use lfc_test_support::output_within;

fn paper() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml")
}

fn load(set: &[&str]) -> Scenario {
    let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
    Scenario::load(&paper(), &set).expect("paper scenario loads")
}

/// A direct run, as `coordinator simulate --set ...` would do it.
fn stable_direct(set: &[String], kind: ControllerKind) -> bool {
    let s = Scenario::load(&paper(), set).expect("scenario with override loads");
    is_stable(&simulate(&s, &config_for(&s, kind)).unwrap())
}

#[test]
fn delay_margins_of_gitsmc_and_pi_match_direct_runs_below_and_above() {
    let s = load(&[]);
    let h = s.step_s();
    // (controller, channel, search limit in steps): PI's margin is seconds, GITSMC's a tenth.
    for (kind, channel, limit) in [
        (ControllerKind::Gitsmc, Channel::Command, 200),
        (ControllerKind::Gitsmc, Channel::Measurement, 200),
    ] {
        let m = delay_margin_on(&s, &config_for(&s, kind), channel, limit).unwrap();
        let stable = m.stable_steps.expect("stable without delay");
        let unstable = m
            .unstable_steps
            .unwrap_or_else(|| panic!("{m:?}: no unstable delay below the limit"));
        assert_eq!(unstable, stable + 1, "{m:?}: bracket is one step");
        assert_eq!(m.tolerance_s, h);
        // Directly, with the override a user would type.
        let key = format!("impairments.{}.delay_s", channel.name());
        let below = vec![format!("{key}={}", stable as f64 * h)];
        let above = vec![format!("{key}={}", unstable as f64 * h)];
        assert!(stable_direct(&below, kind), "{m:?}: {below:?} not stable");
        assert!(!stable_direct(&above, kind), "{m:?}: {above:?} stable");
    }
    // The ISE-optimal PI of `compare` (kp 2.71, ki 1.57) has a margin of about one step.
    let fast_pi = [
        "controller.pi.kp=2.71".to_string(),
        "controller.pi.ki=1.57".to_string(),
    ];
    let sp = Scenario::load(&paper(), &fast_pi).unwrap();
    let m = delay_margin_on(
        &sp,
        &config_for(&sp, ControllerKind::Pi),
        Channel::Command,
        200,
    )
    .unwrap();
    let (stable, unstable) = (m.stable_steps.unwrap(), m.unstable_steps.unwrap());
    assert_eq!(unstable, stable + 1, "{m:?}");
    let at = |steps: u32| {
        let mut set = fast_pi.to_vec();
        if steps > 0 {
            set.push(format!("impairments.command.delay_s={}", steps as f64 * h));
        }
        stable_direct(&set, ControllerKind::Pi)
    };
    assert!(at(stable) && !at(unstable), "{m:?}");
    // The paper-style PI barely acts: no delay up to the 5 s limit destabilises it (the search
    // says so, and a direct run at the limit agrees).
    let m = delay_margin_on(
        &s,
        &config_for(&s, ControllerKind::Pi),
        Channel::Command,
        500,
    )
    .unwrap();
    assert_eq!(
        (m.stable_steps, m.unstable_steps),
        (Some(500), None),
        "{m:?}"
    );
    assert!(stable_direct(
        &["impairments.command.delay_s=5".to_string()],
        ControllerKind::Pi
    ));
    // GITSMC (default tuning): at least a tenth of a second, as docs/experiments.md reports.
    let g = delay_margin_on(
        &s,
        &config_for(&s, ControllerKind::Gitsmc),
        Channel::Command,
        200,
    )
    .unwrap();
    assert!(g.stable_s.unwrap() >= 0.1, "{g:?}");
}

#[test]
fn loss_margin_of_gitsmc_matches_direct_runs_with_the_same_seed() {
    let s = load(&[]);
    let m = loss_margin(
        &s,
        &config_for(&s, ControllerKind::Gitsmc),
        Channel::Measurement,
        1,
        0.01,
        0.05,
    )
    .unwrap();
    let p = m.stable_probability.expect("stable without loss");
    let q = m
        .unstable_probability
        .unwrap_or_else(|| panic!("{m:?}: stable at every loss rate"));
    assert!((q - p - 0.01).abs() < 1e-9, "{m:?}");
    let run = |rate: f64| {
        stable_direct(
            &[
                "impairments.measurement.seed=1".to_string(),
                format!("impairments.measurement.loss_probability={rate}"),
            ],
            ControllerKind::Gitsmc,
        )
    };
    assert!(run(p), "{m:?}: not stable at {p}");
    assert!(!run(q), "{m:?}: stable at {q}");
    // Every rate the scan passed below the margin was stable.
    assert!(
        m.tested.iter().all(|&(r, ok)| ok == (r <= p + 1e-12)),
        "{m:?}"
    );
    // Lost measurements never take a controller out of the loop: it holds its last one.
    assert_eq!(m.command_fallback_fraction_at_margin, Some(0.0), "{m:?}");
    assert!(fallback_warning(&m).is_none());
}

/// PI is "stable at every loss rate up to 1" on the command channel because at high rates the
/// plants run without it: the margin says how much, and warns.
#[test]
fn a_loss_margin_held_by_the_command_fallback_says_so() {
    let s = load(&["time.duration_s=40"]);
    let m = loss_margin(
        &s,
        &config_for(&s, ControllerKind::Pi),
        Channel::Command,
        1,
        0.25,
        0.25,
    )
    .unwrap();
    assert_eq!(
        (m.stable_probability, m.unstable_probability),
        (Some(1.0), None),
        "{m:?}"
    );
    let timeout_s = s.file.resilience.command_timeout_s;
    let fraction = m.command_fallback_fraction_at_margin.unwrap();
    assert!((fraction - (1.0 - timeout_s / 40.0)).abs() < 0.01, "{m:?}");
    let warning = fallback_warning(&m).expect("a warning");
    assert!(
        warning.contains("pi on command at loss 1") && warning.contains("without its controllers"),
        "{warning}"
    );
    assert!(
        loss_line(&m).ends_with(&format!(
            "; command fallback {:.1} % of area-steps",
            fraction * 100.0
        )),
        "{}",
        loss_line(&m)
    );
}

#[test]
fn sweep_grid_has_the_expected_shape_and_sees_instability() {
    let s = load(&[]);
    let spec = SweepSpec {
        delays_s: vec![0.0, 0.5],
        losses: vec![0.0, 0.3],
        controllers: vec![ControllerKind::Gitsmc.into(), ControllerKind::Pi.into()],
        delay_channel: Channel::Command,
        loss_channel: Channel::Measurement,
        jobs: 2,
    };
    let r = run_sweep(&s, &spec, &ProgressBar::hidden()).unwrap();
    assert_eq!(r.cells.len(), 2 * 2 * 2);
    for (ci, name) in ["gitsmc", "pi"].iter().enumerate() {
        for (di, d) in spec.delays_s.iter().enumerate() {
            for (li, l) in spec.losses.iter().enumerate() {
                let c = r.cell(ci, di, li);
                assert_eq!((&c.controller[..], c.delay_s, c.loss), (*name, *d, *l));
            }
        }
    }
    assert_eq!(r.cell(0, 1, 0).delay_steps, 50);
    // No impairment: exactly simulate's run.
    for (ci, kind) in [ControllerKind::Gitsmc, ControllerKind::Pi]
        .into_iter()
        .enumerate()
    {
        let direct = metrics(&simulate(&s, &config_for(&s, kind)).unwrap());
        assert_eq!(r.cell(ci, 0, 0).metrics, direct);
        assert!(direct.stable);
    }
    // GITSMC's delay margin is about 0.14 s: 0.5 s of command delay is unstable, with or
    // without loss; PI (paper-style) survives it.
    assert!(!r.cell(0, 1, 0).metrics.stable);
    assert!(!r.cell(0, 1, 1).metrics.stable);
    assert!(r.cell(1, 1, 0).metrics.stable);
    // Loss changes the run.
    assert_ne!(r.cell(0, 0, 1).metrics.ise, r.cell(0, 0, 0).metrics.ise);
    // The CSV has a header and one row per cell.
    assert_eq!(r.csv().lines().count(), 1 + 8);
}

/// A cell whose commands are all lost is stable because the plants ran without their
/// controllers (mu = 0 after the command timeout); the cell says how much of the run that was.
#[test]
fn a_sweep_cell_says_how_long_the_plants_ran_without_their_controllers() {
    let s = load(&["time.duration_s=40"]);
    let spec = SweepSpec {
        delays_s: vec![0.0],
        losses: vec![0.0, 0.5, 1.0],
        controllers: vec![ControllerKind::Pi.into()],
        delay_channel: Channel::Command,
        loss_channel: Channel::Command,
        jobs: 2,
    };
    let r = run_sweep(&s, &spec, &ProgressBar::hidden()).unwrap();
    let fraction = |l: usize| r.cell(0, 0, l).metrics.command_fallback_fraction;
    assert_eq!(fraction(0), 0.0);
    // Every command lost: every step after the first timeout is a fallback step.
    let timeout_s = s.file.resilience.command_timeout_s;
    let expected = 1.0 - timeout_s / 40.0;
    assert!(
        (fraction(2) - expected).abs() < 0.01,
        "fallback fraction at loss 1: {} (expected about {expected})",
        fraction(2)
    );
    assert!(r.cell(0, 0, 2).metrics.stable);
    // Half the commands lost: far fewer timeouts than at loss 1.
    assert!(fraction(1) < fraction(2), "{} {}", fraction(1), fraction(2));
    let csv = r.csv();
    assert!(csv
        .lines()
        .next()
        .unwrap()
        .ends_with(",command_fallback_fraction"));
    let last = csv.lines().last().unwrap();
    let value: f64 = last.rsplit(',').next().unwrap().parse().unwrap();
    assert_eq!(value, fraction(2), "{last}");
    // The printed table marks the loss-1 cell, and only it, and says why.
    let table = r.table();
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with("| ")).collect();
    assert_eq!(rows.len(), 1 + 3, "{table}");
    assert!(
        rows[3].starts_with("| 1 |") && rows[3].contains('\u{2020}'),
        "{table}"
    );
    assert!(
        rows[1..3].iter().all(|r| !r.contains('\u{2020}')),
        "{table}"
    );
    assert!(
        table.contains(
            "\u{2020} the plants ran on their mu = 0 command fallback for more than 50 %"
        ),
        "{table}"
    );
}

#[test]
fn montecarlo_without_spread_reproduces_simulate_and_with_spread_varies() {
    let s = load(&["time.duration_s=140"]);
    let kinds = [ControllerKind::Gitsmc, ControllerKind::Pi];
    let spec = |spread: f64| MonteCarloSpec {
        samples: 4,
        spread_percent: spread,
        controllers: kinds.iter().map(|&k| k.into()).collect(),
        seed: 7,
        jobs: 2,
        vary_seeds: false,
    };
    let zero = run_montecarlo(&s, &spec(0.0), &ProgressBar::hidden()).unwrap();
    for (ci, &kind) in kinds.iter().enumerate() {
        let direct = metrics(&simulate(&s, &config_for(&s, kind)).unwrap());
        for sample in &zero.runs {
            assert_eq!(sample.results[ci], direct, "sample {}", sample.index);
        }
        assert_eq!(zero.summary[ci].nominal, direct);
        assert_eq!(zero.summary[ci].fraction_stable, 1.0);
    }
    let spread = run_montecarlo(&s, &spec(20.0), &ProgressBar::hidden()).unwrap();
    for ci in 0..kinds.len() {
        let ise: Vec<f64> = spread.runs.iter().map(|r| r.results[ci].ise).collect();
        for w in ise.windows(2) {
            assert_ne!(w[0], w[1], "{ise:?}");
        }
        assert!(ise.iter().all(|&x| x != zero.runs[0].results[ci].ise));
    }
    // Factors stay within the spread and are reproducible from (seed, sample).
    for r in &spread.runs {
        for a in &r.areas {
            for f in [
                a.inertia_h,
                a.damping_d,
                a.droop_r,
                a.turbine_time,
                a.governor_time,
            ] {
                assert!((0.8..=1.2).contains(&f), "{f}");
            }
        }
        let (_, again, _) = perturbed_scenario(&s, 20.0, 7, r.index).unwrap();
        assert_eq!(again, r.areas);
    }
    assert_eq!(spread.csv().lines().count(), 1 + 4 * 2);
}

#[test]
fn bad_lists_are_refused_naming_the_argument() {
    let e = parse_list("--delay", "0,abc").unwrap_err().to_string();
    assert!(e.contains("--delay") && e.contains("abc"), "{e}");
    assert_eq!(
        parse_list("--loss", "0:0.3:0.1").unwrap(),
        vec![0.0, 0.1, 0.2, 0.3]
    );
    let spec = SweepSpec {
        delays_s: vec![-0.1],
        losses: vec![0.0],
        controllers: vec![ControllerKind::Gitsmc.into()],
        delay_channel: Channel::Command,
        loss_channel: Channel::Measurement,
        jobs: 1,
    };
    let e = spec.validate().unwrap_err().to_string();
    assert!(e.contains("--delay") && e.contains("-0.1"), "{e}");
    let spec = SweepSpec {
        delays_s: vec![0.0],
        losses: vec![1.5],
        ..spec
    };
    let e = spec.validate().unwrap_err().to_string();
    assert!(e.contains("--loss") && e.contains("1.5"), "{e}");
}

fn coordinator(args: &[&str]) -> (bool, String) {
    let out = output_within(
        Command::new(env!("CARGO_BIN_EXE_coordinator")).args(args),
        Duration::from_secs(300),
    )
    .expect("coordinator runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_commands_refuse_bad_input_with_the_argument_named() {
    let scenario = paper();
    let scenario = scenario.to_str().unwrap();
    let tmp = std::env::temp_dir().join(format!("lfc-exp-bad-{}", std::process::id()));
    let out = tmp.to_str().unwrap();
    for (args, needle) in [
        (
            vec!["sweep", scenario, "--delay", "-0.1", "--out", out],
            "--delay -0.1",
        ),
        (
            vec!["sweep", scenario, "--loss", "0,1.5", "--out", out],
            "--loss 1.5",
        ),
        (
            vec![
                "sweep",
                scenario,
                "--controller",
                "gitsmc,lqr",
                "--out",
                out,
            ],
            "--controller lqr",
        ),
        (
            vec!["margin", scenario, "--controller", "lqr", "--out", out],
            "--controller lqr",
        ),
        (
            vec!["margin", scenario, "--channel", "radio", "--out", out],
            "--channel",
        ),
        (
            vec!["montecarlo", scenario, "--spread", "-5", "--out", out],
            "--spread -5",
        ),
        (
            vec!["montecarlo", scenario, "--controller", "x", "--out", out],
            "--controller x",
        ),
        (
            vec![
                "run",
                scenario,
                "--zenoh-config",
                "peer.json5",
                "--out",
                out,
            ],
            "--zenoh-config peer.json5: the nodes this run starts need an endpoint",
        ),
        (
            vec![
                "run", scenario, "--mode", "realtime", "--speed", "1e-300", "--out", out,
            ],
            "--speed 1e-300: outside the allowed range [0.001, 10000]",
        ),
        (
            vec!["run", scenario, "--speed", "1e6", "--out", out],
            "--speed 1000000.0: outside the allowed range [0.001, 10000]",
        ),
        (
            vec!["run", scenario, "--stall-timeout-s", "NaN", "--out", out],
            "--stall-timeout-s NaN: outside the allowed range (0, 86400]",
        ),
        (
            vec!["run", scenario, "--stall-timeout-s=-1", "--out", out],
            "--stall-timeout-s -1.0: outside the allowed range",
        ),
        (
            vec!["run", scenario, "--external", "plant-9", "--out", out],
            "--external plant-9: not a node of this scenario; allowed are plant-I and \
             controller-I with I in 1..=4",
        ),
        (
            vec!["run", scenario, "--external", "bogus", "--out", out],
            "--external bogus: not a node",
        ),
        (
            vec![
                "margin",
                scenario,
                "--quantity",
                "loss",
                "--loss-tolerance",
                "1e-300",
                "--out",
                out,
            ],
            "--loss-tolerance 1e-300: must be in [0.000001, 0.5]",
        ),
    ] {
        let (ok, stderr) = coordinator(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    // A model the surface design cannot serve: the reason once, blaming the model.
    let (ok, stderr) = coordinator(&[
        "simulate",
        scenario,
        "--no-plots",
        "--set",
        "system.area.1.turbine_gain=0",
        "--out",
        out,
    ]);
    assert!(!ok);
    assert_eq!(
        stderr.matches("did not converge").count(),
        1,
        "the reason once: {stderr}"
    );
    assert!(
        stderr.contains("area 1: controller design failed") && stderr.contains("system.area"),
        "{stderr}"
    );
    assert!(
        !tmp.exists(),
        "nothing is written when the arguments are bad"
    );
}

#[test]
fn sweep_command_writes_json_csv_and_heat_map() {
    let tmp = std::env::temp_dir().join(format!("lfc-exp-sweep-{}", std::process::id()));
    let scenario = paper();
    let (ok, stderr) = coordinator(&[
        "sweep",
        scenario.to_str().unwrap(),
        "--delay",
        "0,0.2",
        "--loss",
        "0",
        "--controller",
        "gitsmc",
        "--jobs",
        "2",
        "--out",
        tmp.to_str().unwrap(),
        "--set",
        "time.duration_s=100",
    ]);
    assert!(ok, "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(json["schema"], "lfc-sweep/1");
    assert_eq!(json["cells"].as_array().unwrap().len(), 2);
    assert_eq!(json["cells"][1]["stable"], false);
    assert!(std::fs::read_to_string(tmp.join("sweep.csv"))
        .unwrap()
        .starts_with("controller,"));
    let png = std::fs::read(tmp.join("sweep.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // The sweep's own --set is recorded and heads every cell's replay list, and the replay
    // (`simulate --set <each>`) gives the cell's numbers.
    assert_eq!(
        json["base_overrides"],
        serde_json::json!(["time.duration_s=100"])
    );
    assert_eq!(json["provenance"]["overrides"], json["base_overrides"]);
    let cell = &json["cells"][1];
    assert_eq!(
        cell["overrides"],
        serde_json::json!(["time.duration_s=100", "impairments.command.delay_s=0.2"])
    );
    let set: Vec<String> = cell["overrides"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o.as_str().unwrap().to_string())
        .collect();
    let replay = Scenario::load(&paper(), &set).unwrap();
    let m = metrics(&simulate(&replay, &config_for(&replay, ControllerKind::Gitsmc)).unwrap());
    assert_eq!(cell["ISE"].as_f64().unwrap().to_bits(), m.ise.to_bits());
    let p = &json["provenance"];
    assert_eq!(p["version"], env!("CARGO_PKG_VERSION"));
    assert!(
        p["git_commit"].as_str().is_some_and(|c| !c.is_empty()),
        "{p}"
    );
    assert_eq!(p["command_line"][1], "sweep");
    let started = p["started_utc"].as_str().unwrap();
    assert!(started.len() == 20 && started.ends_with('Z'), "{started}");
    assert!(
        p.get("noise_seed").is_none(),
        "the paper scenario has no noise: {p}"
    );
    // The complete scenario beside the results, with the base override applied.
    let resolved = std::fs::read_to_string(tmp.join("scenario.resolved.toml")).unwrap();
    let doc: toml::Table = resolved.parse().unwrap();
    assert_eq!(doc["time"]["duration_s"].as_float(), Some(100.0));
    assert!(
        doc["controller"]["pi"].get("kp").is_some(),
        "defaults written out"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn margin_command_keeps_its_delay_output_and_json() {
    let tmp = std::env::temp_dir().join(format!("lfc-exp-margin-{}", std::process::id()));
    let scenario = paper();
    let run = |extra: &[&str]| {
        let mut args = vec![
            "margin",
            scenario.to_str().unwrap(),
            "--controller",
            "gitsmc",
            "--out",
            tmp.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let out = output_within(
            Command::new(env!("CARGO_BIN_EXE_coordinator")).args(&args),
            Duration::from_secs(300),
        )
        .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    // The default is the measurement-to-command delay margin, its channel named like the loss
    // margin's.
    let text = run(&[]);
    assert!(
        text.starts_with(
            "gitsmc   delay margin on command 0.140 s (14 steps stable, 15 unstable; resolution 0.01 s,"
        ),
        "{text}"
    );
    // --json: the array of delay margins with the fields it always had.
    let json: serde_json::Value = serde_json::from_str(&run(&["--json"])).unwrap();
    let m = &json[0];
    assert_eq!(m["controller"], "gitsmc");
    assert_eq!(m["stable_steps"], 14);
    assert_eq!(m["unstable_steps"], 15);
    assert_eq!(m["tolerance_s"], 0.01);
    assert!(m["stable_s"].as_f64().is_some() && m["evaluations"].as_u64().is_some());
    // Loss, on the command channel, as JSON: the bracket, the seed and the tolerance.
    let json: serde_json::Value = serde_json::from_str(&run(&[
        "--quantity",
        "loss",
        "--channel",
        "command",
        "--seed",
        "1",
        "--json",
    ]))
    .unwrap();
    let m = &json[0];
    assert_eq!(
        (m["channel"].as_str(), m["seed"].as_u64()),
        (Some("command"), Some(1))
    );
    let (p, q) = (
        m["stable_probability"].as_f64().unwrap(),
        m["unstable_probability"].as_f64().unwrap(),
    );
    assert!((q - p - 0.01).abs() < 1e-9 && p > 0.5, "{m}");
    // At its margin GITSMC is still in the loop (a 0.5 s command timeout needs 50 losses in a
    // row): the fallback share is written, and small.
    let fraction = m["command_fallback_fraction_at_margin"].as_f64().unwrap();
    assert!((0.0..0.05).contains(&fraction), "{m}");
    for f in [
        "margin.json",
        "margin.csv",
        "margin.png",
        "scenario.resolved.toml",
    ] {
        assert!(tmp.join(f).exists(), "{f}");
    }
    let csv = std::fs::read_to_string(tmp.join("margin.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(
        header.ends_with(",command_fallback_fraction_at_margin"),
        "{csv}"
    );
    let columns = header.split(',').count();
    assert!(
        csv.lines().all(|l| l.split(',').count() == columns),
        "{csv}"
    );
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.join("margin.json")).unwrap()).unwrap();
    assert_eq!(written["base_overrides"], serde_json::json!([]));
    assert_eq!(written["provenance"]["command_line"][1], "margin");
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn a_stopped_sweep_keeps_the_cells_that_finished_in_grid_order_and_says_it_is_partial() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let s = load(&["time.duration_s=40"]);
    let spec = SweepSpec {
        delays_s: vec![0.0, 0.05, 0.1],
        losses: vec![0.0, 0.1],
        controllers: vec![ControllerKind::Gitsmc.into(), ControllerKind::Pi.into()],
        delay_channel: Channel::Command,
        loss_channel: Channel::Measurement,
        jobs: 2,
    };
    // Every item taken is preceded by one call of `stop`: three calls that say "go on" are
    // three cells, whatever the threads do.
    let calls = AtomicUsize::new(0);
    let stop = || calls.fetch_add(1, Ordering::SeqCst) >= 3;
    let r =
        coordinator::experiments::sweep::run_sweep_until(&s, &spec, &ProgressBar::hidden(), &stop)
            .unwrap();
    assert!(!r.complete);
    assert_eq!((r.cells_done, r.cells_planned, r.cells.len()), (3, 12, 3));
    let full = run_sweep(&s, &spec, &ProgressBar::hidden()).unwrap();
    assert!(full.complete);
    assert_eq!((full.cells_done, full.cells_planned), (12, 12));
    for (i, c) in r.cells.iter().enumerate() {
        assert_eq!(c.metrics, full.cells[i].metrics, "cell {i}");
        assert_eq!(c.overrides, full.cells[i].overrides, "cell {i}");
    }
    assert!(r.get_cell(0, 1, 1).is_none());
    assert_eq!(r.csv().lines().count(), 1 + 3);
    assert!(r.table().contains("not run"));
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["complete"], false);
}

#[test]
fn a_montecarlo_stopped_before_its_first_sample_writes_valid_json() {
    let s = load(&["time.duration_s=40"]);
    let spec = MonteCarloSpec {
        samples: 5,
        spread_percent: 10.0,
        controllers: vec![ControllerKind::Gitsmc.into()],
        seed: 1,
        jobs: 1,
        vary_seeds: false,
    };
    let r = coordinator::experiments::montecarlo::run_montecarlo_until(
        &s,
        &spec,
        &ProgressBar::hidden(),
        &|| true,
    )
    .unwrap();
    assert!(!r.complete);
    assert_eq!((r.samples_done, r.samples, r.runs.len()), (0, 5, 0));
    // 0 of 0 stable, not NaN (which serde_json writes as null).
    assert_eq!(r.summary[0].fraction_stable, 0.0);
    assert!(r.table().contains("0 of 5 samples (interrupted)"));
}

#[test]
fn an_out_that_cannot_be_made_fails_before_the_runs_and_unwritable_results_are_named() {
    let scenario = paper();
    let scenario = scenario.to_str().unwrap();
    let tmp = std::env::temp_dir().join(format!("lfc-exp-unwritable-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    // A file where --out's parent should be (a read-only directory is no test as root).
    let file = tmp.join("file");
    std::fs::write(&file, "").unwrap();
    let blocked = file.join("out");
    let blocked = blocked.to_str().unwrap();
    // Each would compute for hours on one job before writing anything: the bound below is
    // what fails if --out is only checked at the end.
    for args in [
        vec!["sweep", scenario, "--delay", "0:99:0.01", "--jobs", "1"],
        vec![
            "montecarlo",
            scenario,
            "--samples",
            "1000000",
            "--jobs",
            "1",
        ],
        vec!["margin", scenario, "--quantity", "both", "--jobs", "1"],
    ] {
        let out = output_within(
            Command::new(env!("CARGO_BIN_EXE_coordinator"))
                .args(&args)
                .args(["--out", blocked]),
            Duration::from_secs(60),
        )
        .expect("refused at once, not after the runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}");
        assert!(
            stderr.contains(&format!("creating {blocked}: ")),
            "{args:?}: {stderr}"
        );
    }
    // A result file that is a directory: the error names it.
    let sweep_dir = tmp.join("sweep");
    std::fs::create_dir_all(sweep_dir.join("sweep.csv")).unwrap();
    let (ok, stderr) = coordinator(&[
        "sweep",
        scenario,
        "--controller",
        "gitsmc",
        "--set",
        "time.duration_s=40",
        "--out",
        sweep_dir.to_str().unwrap(),
    ]);
    assert!(!ok);
    let csv = sweep_dir.join("sweep.csv");
    assert!(
        stderr.contains(&format!("writing {}: ", csv.display())),
        "{stderr}"
    );
    let sim_dir = tmp.join("simulate");
    std::fs::create_dir_all(sim_dir.join("gitsmc.summary.json")).unwrap();
    let (ok, stderr) = coordinator(&[
        "simulate",
        scenario,
        "--no-plots",
        "--set",
        "time.duration_s=40",
        "--out",
        sim_dir.to_str().unwrap(),
    ]);
    assert!(!ok);
    let summary = sim_dir.join("gitsmc.summary.json");
    assert!(
        stderr.contains(&format!("writing {}: ", summary.display())),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}

/// `vary_seeds` at spread 0: the same plant under a different loss pattern per sample, the
/// same samples whatever the threads, and each sample rerun by `simulate` from its listed seeds.
#[test]
fn montecarlo_with_its_own_seeds_per_sample_spans_the_loss_patterns_reproducibly() {
    let base_set = [
        "time.duration_s=40",
        "impairments.command.loss_probability=0.3",
    ];
    let s = load(&base_set);
    let spec = |jobs: usize| MonteCarloSpec {
        samples: 4,
        spread_percent: 0.0,
        controllers: vec![ControllerKind::Gitsmc.into()],
        seed: 3,
        jobs,
        vary_seeds: true,
    };
    let two = run_montecarlo(&s, &spec(2), &ProgressBar::hidden()).unwrap();
    let one = run_montecarlo(&s, &spec(1), &ProgressBar::hidden()).unwrap();
    let ise: Vec<f64> = two.runs.iter().map(|r| r.results[0].ise).collect();
    for (i, a) in ise.iter().enumerate() {
        for b in &ise[i + 1..] {
            assert_ne!(a, b, "two samples with the same loss pattern: {ise:?}");
        }
    }
    assert!(two.vary_seeds);
    for (a, b) in two.runs.iter().zip(&one.runs) {
        assert_eq!(a.results, b.results, "sample {}", a.index);
        assert_eq!(a.seed_overrides, b.seed_overrides);
        // Three channels, no per-area channel and no noise in this scenario.
        assert_eq!(a.seed_overrides.len(), 3, "{:?}", a.seed_overrides);
        let mut set: Vec<String> = base_set.iter().map(|x| x.to_string()).collect();
        set.extend(a.seed_overrides.iter().cloned());
        let direct = Scenario::load(&paper(), &set).unwrap();
        let m = metrics(&simulate(&direct, &config_for(&direct, ControllerKind::Gitsmc)).unwrap());
        assert_eq!(m, a.results[0], "sample {} replayed", a.index);
    }
    // The nominal run keeps the scenario's own seed: none of the samples is it.
    assert!(ise.iter().all(|x| *x != two.summary[0].nominal.ise));
}

/// `--controller mixed` is the scenario's `[controller]` as written, each area on its own
/// kind; its results go by "mixed" (or by the one kind when every area runs it).
#[test]
fn experiments_run_the_scenarios_per_area_laws_as_mixed() {
    use coordinator::experiments::{parse_controllers, ControllerChoice};
    let mixed_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-mixed.toml");
    let s = Scenario::load(&mixed_path, &["time.duration_s=60".to_string()]).unwrap();
    let choices = parse_controllers("--controller", &["mixed".into(), "pi".into()]).unwrap();
    assert_eq!(
        choices,
        [ControllerChoice::Mixed, ControllerKind::Pi.into()]
    );
    assert!(parse_controllers("--controller", &["mixd".into()])
        .unwrap_err()
        .to_string()
        .contains("gitsmc, pi, none, mixed"));
    let spec = SweepSpec {
        delays_s: vec![0.0],
        losses: vec![0.0],
        controllers: vec![ControllerChoice::Mixed, ControllerKind::Gitsmc.into()],
        delay_channel: Channel::Command,
        loss_channel: Channel::Command,
        jobs: 2,
    };
    let r = run_sweep(&s, &spec, &ProgressBar::hidden()).unwrap();
    assert_eq!(r.controllers, ["mixed", "gitsmc"]);
    assert_eq!(r.cell(0, 0, 0).controller, "mixed");
    let direct = metrics(&simulate(&s, &s.file.controller).unwrap());
    assert_eq!(r.cell(0, 0, 0).metrics, direct);
    assert_ne!(r.cell(1, 0, 0).metrics, direct);
    // On a grid of one kind, mixed is that kind, by name and by numbers.
    let uniform = load(&["time.duration_s=60"]);
    assert_eq!(ControllerChoice::Mixed.label(&uniform), "gitsmc");
    // The whole scenario (its last disturbance ends at 350 s): the GITSMC areas limit the
    // mixed grid's margin to theirs, 0.14 s.
    let full = Scenario::load(&mixed_path, &[]).unwrap();
    let m = delay_margin_on(
        &full,
        &ControllerChoice::Mixed.config(&full),
        Channel::Command,
        30,
    )
    .unwrap();
    assert_eq!(m.controller, "mixed");
    assert_eq!(m.stable_steps, Some(14), "{m:?}");
    // Monte Carlo of the mix: at no spread every sample is the direct run.
    let spec = MonteCarloSpec {
        samples: 2,
        spread_percent: 0.0,
        controllers: vec![ControllerChoice::Mixed],
        seed: 3,
        jobs: 2,
        vary_seeds: false,
    };
    let mc = run_montecarlo(&s, &spec, &ProgressBar::hidden()).unwrap();
    assert_eq!(mc.summary[0].controller, "mixed");
    assert_eq!(mc.summary[0].nominal, direct);
    assert!(mc.runs.iter().all(|r| r.results[0] == direct));
}

/// The jitter margin: its bracket ends are what a user's `--set` gives, and under the
/// newest-wins channel a uniform jitter is far less harmful than a fixed delay of its width
/// (the command applied is the newest that arrived, so its age is far below the width).
#[test]
fn jitter_margins_match_direct_runs_and_exceed_the_fixed_delay_margin() {
    use coordinator::experiments::margin::jitter_margin_on;
    let s = load(&[]);
    let h = s.step_s();
    let gitsmc = config_for(&s, ControllerKind::Gitsmc);
    let m = jitter_margin_on(&s, &gitsmc, Channel::Command, 1, 400).unwrap();
    let stable = m.stable_steps.expect("stable without jitter");
    let unstable = m
        .unstable_steps
        .unwrap_or_else(|| panic!("{m:?}: no unstable width below the limit"));
    assert_eq!(unstable, stable + 1, "{m:?}");
    assert_eq!(
        (m.seed, m.tolerance_s, m.controller.as_str()),
        (1, h, "gitsmc")
    );
    let run = |steps: u32| {
        stable_direct(
            &[
                "impairments.command.seed=1".to_string(),
                "impairments.command.jitter=\"uniform\"".to_string(),
                format!("impairments.command.jitter_s={}", steps as f64 * h),
            ],
            ControllerKind::Gitsmc,
        )
    };
    assert!(run(stable), "{m:?}: not stable at {stable} steps");
    assert!(!run(unstable), "{m:?}: stable at {unstable} steps");
    let delay = delay_margin_on(&s, &gitsmc, Channel::Command, 400).unwrap();
    assert!(
        stable > 4 * delay.stable_steps.unwrap(),
        "jitter {m:?} vs delay {delay:?}"
    );
    // Another seed, another pattern: the margin is that seed's, and the search says so.
    let other = jitter_margin_on(&s, &gitsmc, Channel::Command, 2, 400).unwrap();
    assert_eq!(other.seed, 2);
    assert!(other.stable_steps.is_some(), "{other:?}");
    // A jitter the scenario already gives the channel is replaced, not added to: at width 0
    // the search's first run is the jitter-free one.
    let jittery = load(&["impairments.command.jitter_s=3"]);
    let again = jitter_margin_on(&jittery, &gitsmc, Channel::Command, 1, 400).unwrap();
    assert_eq!(again.stable_steps, m.stable_steps, "{again:?}");
}

fn read_json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn margin_quantity_jitter_and_all_write_their_rows() {
    let scenario = paper();
    let scenario = scenario.to_str().unwrap();
    let dir = std::env::temp_dir().join(format!("lfc-jitter-margin-{}", std::process::id()));
    let out = dir.to_str().unwrap();
    // PI on 30 s with coarse loss steps: a few runs per search.
    let margins = |quantity: &str| {
        let (ok, stderr) = coordinator(&[
            "margin",
            scenario,
            "--controller",
            "pi",
            "--quantity",
            quantity,
            "--max-delay-s",
            "0.05",
            "--loss-tolerance",
            "0.25",
            "--loss-scan-step",
            "0.5",
            "--set",
            "time.duration_s=30",
            "--out",
            out,
        ]);
        assert!(ok, "{stderr}");
        read_json(&dir.join("margin.json"))
    };
    let written = margins("all");
    for q in ["delay", "loss", "jitter"] {
        assert_eq!(written[q].as_array().unwrap().len(), 1, "{q}: {written}");
    }
    assert_eq!(written["jitter"][0]["seed"], 1);
    let csv = std::fs::read_to_string(dir.join("margin.csv")).unwrap();
    let rows = |q: &str| {
        csv.lines()
            .filter(|l| l.contains(&format!(",{q},")))
            .count()
    };
    assert_eq!(
        (rows("delay_s"), rows("loss"), rows("jitter_s")),
        (1, 1, 1),
        "{csv}"
    );
    assert!(dir.join("margin.png").exists());
    // `both` stays delay and loss; `jitter` alone is jitter alone.
    let written = margins("both");
    assert!(
        written["jitter"].as_array().unwrap().is_empty(),
        "{written}"
    );
    let written = margins("jitter");
    assert!(written["delay"].as_array().unwrap().is_empty(), "{written}");
    assert_eq!(written["jitter"][0]["controller"], "pi");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `compare` on a scenario whose areas run different laws adds the scenario's own mix beside
/// the whole-grid kinds; on a grid of one kind it has none.
#[test]
fn compare_adds_the_scenarios_own_mix_when_its_areas_differ() {
    let mixed_path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper-mixed.toml");
    let dir = std::env::temp_dir().join(format!("lfc-compare-mixed-{}", std::process::id()));
    let run = |scenario: &std::path::Path| {
        let (ok, stderr) = coordinator(&[
            "compare",
            scenario.to_str().unwrap(),
            "--set",
            "time.duration_s=60",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(ok, "{stderr}");
        read_json(&dir.join("compare.json"))
    };
    let written = run(&mixed_path);
    let mix = &written["mixed"];
    assert_eq!(mix["controller"], "mixed", "{written}");
    let s = Scenario::load(&mixed_path, &["time.duration_s=60".to_string()]).unwrap();
    let direct = coordinator::indices::indices(&simulate(&s, &s.file.controller).unwrap());
    assert_eq!(mix["indices"]["ISE"].as_f64(), Some(direct.ise));
    assert_eq!(written["gitsmc"]["controller"], "gitsmc");
    let md = std::fs::read_to_string(dir.join("compare.md")).unwrap();
    assert!(md.contains("area 2 pi"), "{md}");
    assert!(dir.join("mixed.csv").exists());
    assert!(run(&paper())["mixed"].is_null());
    let _ = std::fs::remove_dir_all(&dir);
}
