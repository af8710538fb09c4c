//! The bench harness of issue 6 works end to end, and its peer baselines agree with the
//! simulator.
//!
//! `scripts/peers/scipy_baseline.py` re-implements the discrete-time hybrid model (scipy's
//! `expm` for the exact ZOH matrices, `solve_ivp` RK45 and LSODA over each step) and both
//! control laws in Python, from the continuous-time matrices and law parameters that
//! `coordinator export-model` writes. Its indices are compared here with `coordinator
//! simulate`'s own summary, not only with the reference the export carries. The exact loop must
//! agree to rounding, the adaptive solvers to the 1e-4. A model with one area's governor
//! gain off by 1 % must not agree, so the comparison can fail.
//!
//! The peers need Python with numpy and scipy (`.ci/run` installs them): without, the bench
//! runs `--no-python` and the 16-area check skips, each with a message.

use std::path::{Path, PathBuf};
use std::time::Duration;

use lfc_tests::*;
use serde_json::Value;

const INDICES: [&str; 4] = ["ISE", "IAE", "ITSE", "ITAE"];
/// The matched accuracy for the adaptive solvers (relative, every index).
const SOLVER_AGREEMENT: f64 = 1e-4;
/// The numpy loop integrates the same discrete-time system exactly: only rounding differs.
const EXACT_AGREEMENT: f64 = 1e-9;

fn python_or_skip() -> Option<PathBuf> {
    match python_with(&["numpy", "scipy"]) {
        Ok(python) => Some(python),
        Err(why) => {
            eprintln!("skipping: {why} (pip install numpy scipy; .ci/run does)");
            None
        }
    }
}

fn read_json(path: &Path) -> Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Runs the peer script on `model`, bounded in time; returns its JSON.
fn run_peers(python: &Path, model: &Path, out: &Path, extra: &[&str]) -> Value {
    let mut cmd = std::process::Command::new(python);
    cmd.arg(workspace().join("scripts/peers/scipy_baseline.py"))
        .arg("--model")
        .arg(model)
        .arg("--out")
        .arg(out)
        .args(extra)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let output = Guard::spawn(&mut cmd).wait_bounded(Duration::from_secs(300));
    assert!(
        output.status.success(),
        "scipy_baseline.py failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    read_json(out)
}

/// Largest relative difference over the four indices between a peer run and a summary.
fn worst_index_diff(peer: &Value, summary: &Value) -> f64 {
    INDICES
        .iter()
        .map(|k| {
            let a = peer["indices"][k].as_f64().expect("a peer index");
            let b = summary["indices"][k].as_f64().expect("a summary index");
            rel_diff(a, b)
        })
        .fold(0.0, f64::max)
}

/// Every peer run of `peers` (controller -> method -> run) agrees with `simulate`'s summary of
/// that controller, within the bound for its method; returns how many runs were checked.
fn assert_peers_agree(peers: &Value, simulated: &[(&str, &Value)], what: &str) -> usize {
    let mut checked = 0;
    for (controller, summary) in simulated {
        let runs = peers["runs"][controller]
            .as_object()
            .unwrap_or_else(|| panic!("{what}: no peer runs for {controller}: {peers}"));
        for (method, run) in runs {
            let bound = if method == "numpy_expm" {
                EXACT_AGREEMENT
            } else {
                SOLVER_AGREEMENT
            };
            let diff = worst_index_diff(run, summary);
            assert!(
                diff <= bound,
                "{what}: {controller} {method} indices differ from simulate's by {diff:e} \
                 (allowed {bound:e}): {run}"
            );
            // The script's own figure is against the export's reference, which must be
            // simulate's numbers too.
            let own = run["max_rel_diff"].as_f64().expect("max_rel_diff");
            assert!(
                own <= bound,
                "{what}: {controller} {method} reports {own:e}"
            );
            checked += 1;
        }
    }
    checked
}

fn finite(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: not a number: {v}"));
    assert!(x.is_finite() && x >= 0.0, "{what}: {x}");
    x
}

/// p50 <= p99 <= p99.9 of a latency object with the given key names.
fn assert_ordered(v: &Value, keys: [&str; 3], what: &str) {
    let [a, b, c] = keys.map(|k| finite(&v[k], &format!("{what} {k}")));
    assert!(a <= b && b <= c, "{what}: percentiles out of order: {v}");
}

/// The first 160 s of the paper scenario (its disturbances at 50, 100 and 150 s).
const PAPER_PREFIX: &str = "time.duration_s=160";

/// `coordinator bench --quick`, every part: the harness runs end to end and measures every
/// target, and the peers (where Python has numpy and scipy) agree with `simulate`. Whether a
/// speed target passes is the bench's figure, not this test's (no wall-clock assertions).
#[test]
fn bench_quick_measures_every_target_and_its_peers_agree() {
    let python = python_with(&["numpy", "scipy"]);
    if let Err(why) = &python {
        eprintln!("note: the bench runs without its Python peers: {why}");
    }
    let dir = temp_dir("bench");
    let out = dir.join("bench");
    // Two rounds of the judged 1 kHz realtime rows and of the alternating 4-area lockstep rows,
    // so that their pooling is checked. The paper scenario of the in-process part (and of the
    // peers, who get its exported model) stops at 160 s, after the disturbances at 50, 100 and
    // 150 s: scipy's RK45 and LSODA took 47 of the test's 225 s at 400 s (2026-12-24), and
    // their agreement is a property of the model, not of its length.
    let mut args = vec![
        "--set",
        PAPER_PREFIX,
        "bench",
        "--quick",
        "--realtime-rounds",
        "2",
        "--lockstep-rounds",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    match &python {
        Ok(p) => args.extend(["--python", p.to_str().expect("a UTF-8 interpreter path")]),
        Err(_) => args.push("--no-python"),
    }
    let (ok, stdout, stderr) = coordinator(&args, Duration::from_secs(900));
    assert!(ok, "bench failed:\n{stderr}\n{stdout}");
    let bench = read_json(&out.join("bench.json"));
    assert_eq!(bench["schema"], "lfc-bench/1");
    assert_eq!(bench["quick"], true);
    // The user's scenario with the user's override warns once, about its two disturbances at
    // 250 s; the bench's own shortened variants (scaling, lockstep and realtime children) do not.
    if std::env::var_os("RUST_LOG").is_none() {
        let late = stderr.matches("after the run's end").count();
        assert_eq!(late, 2, "{stderr}");
    }
    assert_eq!(
        bench["parts"],
        serde_json::json!([
            "in-process",
            "scaling",
            "recorder",
            "batch",
            "lockstep",
            "realtime"
        ])
    );

    // Which machine and which code: figures from two hosts are not one series.
    let machine = &bench["machine"];
    assert!(
        machine["logical_cpus"].as_u64().is_some_and(|n| n >= 1),
        "{machine}"
    );
    let summary = bench["machine_summary"].as_str().expect("machine_summary");
    assert!(summary.contains(" CPUs"), "{summary}");
    assert!(stdout.contains(&format!("machine: {summary}")), "{stdout}");
    assert!(
        bench["build"]["package_version"].is_string(),
        "{}",
        bench["build"]
    );
    // The machine's CPU time, whole and per part, steal included.
    let cpu = &bench["machine_cpu_time"];
    assert!(
        finite(&cpu["whole_invocation"]["busy_s"], "busy") > 0.0,
        "{cpu}"
    );
    let steal = finite(&cpu["whole_invocation"]["steal_fraction"], "steal");
    assert!((0.0..1.0).contains(&steal), "{cpu}");
    for part in ["in-process", "scaling", "recorder", "batch", "network"] {
        assert!(
            cpu["by_part"][part]["busy_s"].as_f64().is_some(),
            "{part}: {cpu}"
        );
    }
    // The tests run inside the repository's checkout (CI clones it): the commit is known.
    let commit = bench["build"]["git_commit_of_working_directory"].as_str();
    if let Some(commit) = commit {
        assert!(
            commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit()),
            "{commit}"
        );
    } else {
        eprintln!("note: not run from a git checkout; bench.json names no commit");
    }

    // In-process, and the peers.
    let inprocess = &bench["inprocess"];
    if python.is_ok() {
        let peers = &inprocess["peers"];
        // The bench skips the peers with a message when the script fails: not here.
        assert!(
            peers.is_object(),
            "the peers did not run: {inprocess}\n{stderr}"
        );
        assert_eq!(peers["areas"], 4);
        assert_eq!(peers["steps"], inprocess["steps"]);
        assert_eq!(peers["scenario"], "paper");
        let scenario = paper_scenario();
        assert_eq!(inprocess["steps"], 16_000, "{inprocess}");
        let gitsmc = simulate_json(
            &scenario,
            &["--controller", "gitsmc", "--set", PAPER_PREFIX],
            &dir.join("sim-gitsmc"),
        );
        let pi = simulate_json(
            &scenario,
            &["--controller", "pi", "--set", PAPER_PREFIX],
            &dir.join("sim-pi"),
        );
        let checked = assert_peers_agree(peers, &[("gitsmc", &gitsmc), ("pi", &pi)], "bench");
        // --quick: GITSMC with RK45 and PI with LSODA (the targets' pairs), both numpy loops.
        assert_eq!(checked, 4, "peer runs: {peers}");
        for pair in [
            "gitsmc_RK45",
            "pi_LSODA",
            "gitsmc_numpy_expm",
            "pi_numpy_expm",
        ] {
            let ratio = &inprocess["peer_over_ours"][format!("{pair}_over_ours")];
            assert!(finite(ratio, pair) > 0.0, "{pair}: {inprocess}");
        }
    }
    for kind in ["gitsmc_s", "pi_s", "none_s"] {
        assert!(finite(&inprocess["times"][kind], kind) > 0.0);
    }

    // Scaling: every grid size ran and stayed stable, and the compact prototype computed the
    // product path's numbers.
    let scaling = &bench["scaling"];
    let runs = scaling["runs"].as_array().expect("scaling runs");
    let sizes: Vec<u64> = runs.iter().filter_map(|r| r["areas"].as_u64()).collect();
    assert_eq!(sizes, [4, 16, 64, 256, 1024], "{scaling}");
    for run in runs {
        assert_eq!(run["stable"], true, "{run}");
        let ise_diff = finite(&run["compact_ise_rel_diff_to_simulate"], "compact ISE diff");
        assert!(ise_diff <= 1e-12, "{run}");
    }
    finite(&scaling["exponent_64_1024_lsq"], "scaling exponent");

    // Batch throughput: the Monte Carlo gives the same numbers on one thread and on all.
    let batch = &bench["batch"];
    assert_eq!(batch["samples"], 16, "{batch}");
    assert_eq!(batch["identical_results"], true, "{batch}");
    assert!(batch["threads"].as_u64().is_some_and(|t| t >= 1), "{batch}");
    assert!(finite(&batch["speedup"], "batch speedup") > 0.0);
    assert!(finite(&batch["per_run_over_single_simulate"], "batch per run") > 0.0);

    // The bare ping-pong, four ways over Zenoh (on the Unix-socket link the lockstep nodes
    // use) and two each over a raw TCP and a raw Unix socket, with the project's message sizes.
    let pingpong = &bench["pingpong"];
    for (variant, ping, raw, link) in [
        ("placed by the scheduler", pingpong, None, "unixsock-stream"),
        ("same CPU", &pingpong["same_cpu"], None, "unixsock-stream"),
        (
            "in callbacks",
            &pingpong["in_callbacks"],
            None,
            "unixsock-stream",
        ),
        (
            "in callbacks, same CPU",
            &pingpong["in_callbacks_same_cpu"],
            None,
            "unixsock-stream",
        ),
        ("raw TCP", &pingpong["raw_socket"], Some("tcp"), "tcp"),
        (
            "raw TCP, same CPU",
            &pingpong["raw_socket_same_cpu"],
            Some("tcp"),
            "tcp",
        ),
        (
            "raw Unix",
            &pingpong["raw_unix_socket"],
            Some("unix"),
            "unix",
        ),
        (
            "raw Unix, same CPU",
            &pingpong["raw_unix_socket_same_cpu"],
            Some("unix"),
            "unix",
        ),
    ] {
        assert_eq!(ping["round_trips"], 5000, "{variant}: {ping}");
        assert_eq!(ping["raw_tcp"], raw == Some("tcp"), "{variant}: {ping}");
        assert_eq!(ping["raw_unix"], raw == Some("unix"), "{variant}: {ping}");
        assert_eq!(ping["link"], link, "{variant}: {ping}");
        assert_eq!(
            ping["payload_bytes"], pingpong["payload_bytes"],
            "{variant}"
        );
        assert!(
            ping["payload_bytes"].as_u64().is_some_and(|b| b > 0),
            "{variant}"
        );
        assert_ordered(ping, ["rtt_p50_s", "rtt_p99_s", "rtt_p999_s"], variant);
        // The timed round trips' CPU is part of the whole processes' (start-up included).
        let whole = finite(&ping["cpu_us_per_round_trip"], variant);
        let timed = finite(&ping["cpu_us_per_round_trip_timed"], variant);
        assert!(timed > 0.0 && timed <= whole * 1.02, "{variant}: {ping}");
    }
    // Crowded: pairs on every CPU at once, as many per CPU as the busiest CPU of the 4-area
    // run has (and of the 16- and 2-area runs where theirs differ), each pair's own figures kept.
    let cpus = bench["machine"]["allowed_cpus"]
        .as_array()
        .map_or(0, |c| c.len());
    assert!(cpus >= 1, "{}", bench["machine"]);
    // `cpu_affinity = "areas"` puts consecutive areas on each CPU, and pins nothing on one CPU.
    let busiest = |areas: usize| {
        if cpus < 2 {
            areas
        } else {
            areas.div_ceil(cpus)
        }
    };
    let mut crowded_runs = vec![
        ("in callbacks", &pingpong["crowded_in_callbacks"], false, 4),
        ("raw TCP", &pingpong["crowded_raw_socket"], true, 4),
    ];
    // And of the 16-area run (denser) and the 2-area run (sparser), where their busiest CPU
    // differs from the 4-area run's.
    for (key, areas, ways) in [
        (
            "crowded_denser",
            16,
            ["denser, in callbacks", "denser, raw TCP"],
        ),
        (
            "crowded_sparser",
            2,
            ["sparser, in callbacks", "sparser, raw TCP"],
        ),
    ] {
        let others = pingpong[key].as_array().expect(key);
        assert_eq!(
            others.len(),
            usize::from(busiest(areas) != busiest(4)),
            "{key}: {others:?}"
        );
        for d in others {
            assert_eq!(d["for_areas"], areas, "{d}");
            crowded_runs.push((ways[0], &d["in_callbacks"], false, areas));
            crowded_runs.push((ways[1], &d["raw_socket"], true, areas));
        }
    }
    for (way, crowded, raw, areas) in crowded_runs {
        assert_eq!(
            crowded["cpus"].as_array().map_or(0, |c| c.len()),
            cpus,
            "{way}"
        );
        let per_cpu = busiest(areas);
        assert_eq!(crowded["pairs_per_cpu"], per_cpu, "{way}: {crowded}");
        assert_eq!(crowded["pairs"], per_cpu * cpus, "{way}: {crowded}");
        let pairs = crowded["each_pair"].as_array().expect("each pair");
        assert_eq!(pairs.len(), per_cpu * cpus, "{way}");
        // The same round trips per CPU at every density (5,000 per pair at two per CPU).
        let round_trips = (5000 * 2 / per_cpu.max(2)).max(1000);
        for pair in pairs {
            assert_eq!(pair["round_trips"], round_trips, "{way}: {pair}");
            assert_eq!(pair["raw_tcp"], raw, "{way}: {pair}");
            assert!(finite(&pair["cpu_us_per_round_trip_timed"], way) > 0.0);
        }
        assert!(finite(&crowded["cpu_us_per_round_trip_timed"], way) > 0.0);
    }
    // The peer ping-pong (eclipse-zenoh's Python API): where the interpreter the bench used
    // imports zenoh (CI installs it), it ran both ways with the same messages.
    let peer = &pingpong["python_peer"];
    let zenoh_python = python.as_ref().is_ok_and(|p| {
        output_within(
            std::process::Command::new(p).args(["-c", "import zenoh"]),
            Duration::from_secs(120),
        )
        .is_ok_and(|o| o.status.success())
    });
    if zenoh_python {
        for way in ["placed_by_scheduler", "same_cpu"] {
            let run = &peer[way];
            assert_eq!(run["payload_bytes"], pingpong["payload_bytes"], "{peer}");
            assert_eq!(run["reply_bytes"], 33, "{peer}");
            assert_eq!(run["round_trips"], 2000, "{peer}");
            assert_ordered(run, ["rtt_p50_s", "rtt_p99_s", "rtt_p999_s"], way);
        }
        finite(
            &peer["ours_over_peer_rtt_p50_same_cpu"],
            "ours over the peer",
        );
    } else {
        eprintln!("note: the bench's Python has no zenoh module; the peer ping-pong: {peer}");
    }
    let delivery = &pingpong["delivery_cpu_us"];
    for field in [
        "zenoh_in_callbacks_same_cpu",
        "zenoh_in_callbacks_placed_by_scheduler",
        "zenoh_in_callbacks_crowded",
        "raw_tcp_same_cpu",
        "raw_tcp_placed_by_scheduler",
        "raw_tcp_crowded",
        "zenoh_over_raw_same_cpu",
        "zenoh_over_raw_placed_by_scheduler",
        "zenoh_over_raw_crowded",
    ] {
        assert!(finite(&delivery[field], field) > 0.0, "{delivery}");
    }

    // Lockstep: every configuration ran, each node was seen by the poller and reaped by the
    // coordinator.
    let lockstep = bench["lockstep"].as_array().expect("lockstep rows");
    assert_eq!(lockstep.len(), 10, "{lockstep:?}");
    // The kernel boundary's price, timed at both ends of the invocation.
    for end in ["start", "end"] {
        let ns = finite(&bench["machine_kernel_entry_ns"][end], end);
        assert!(ns > 1.0 && ns < 1e6, "kernel entry at the {end}: {ns} ns");
    }
    // The unpinned default runs in the same alternating rounds as the pinned one, which is what
    // `cpu_affinity = "auto"` is chosen against, and the report gives their ratio.
    let runs_of = |affinity: &str| {
        lockstep
            .iter()
            .find(|r| {
                r["areas"] == 4
                    && r["record"] == "auto"
                    && r["dispatch"] == "auto"
                    && r["cpu_affinity"] == affinity
                    && r["scheduling"]["setting"] == "inherit"
                    && r["link"] == "unix"
            })
            .and_then(|r| r["runs_control_steps_per_s"].as_array())
            .map(Vec::len)
    };
    assert_eq!(runs_of("areas"), Some(2), "{lockstep:?}");
    assert_eq!(runs_of("none"), Some(2), "{lockstep:?}");
    let pinned_over_unpinned = finite(
        &bench["lockstep_4_pinned_over_unpinned"],
        "pinned over unpinned",
    );
    assert!(pinned_over_unpinned > 0.0);
    // The default over TCP, in the same rounds: what `runtime.link = "auto"` is chosen on.
    let tcp_rows: Vec<&Value> = lockstep.iter().filter(|r| r["link"] == "tcp").collect();
    assert_eq!(tcp_rows.len(), 1, "{lockstep:?}");
    assert_eq!(
        tcp_rows[0]["runs_control_steps_per_s"]
            .as_array()
            .map(Vec::len),
        Some(2),
        "{}",
        tcp_rows[0]
    );
    assert!(finite(&bench["lockstep_4_unix_over_tcp"], "unix over tcp") > 0.0);
    let mut fifo_rows = 0;
    for row in lockstep {
        let nodes = 2 * row["areas"].as_u64().expect("areas");
        let what = format!(
            "lockstep {} areas {} {} {}",
            row["areas"], row["record"], row["cpu_affinity"], row["scheduling"]["setting"]
        );
        if row["scheduling"]["setting"] == "fifo" {
            fifo_rows += 1;
            if let Some(why) = row["skipped"].as_str() {
                // Only where the class is refused; CI runs as root, where it is not.
                eprintln!("{what}: skipped by the bench ({why})");
                assert!(!why.is_empty());
                continue;
            }
            assert_eq!(row["scheduling"]["nodes_fifo"], nodes, "{what}");
            finite(&bench["lockstep_4_fifo_over_default"], "fifo over default");
        } else {
            // (Their nodes are in the bench's own class, which is not asserted: a bench
            // started under `chrt -f` runs them in SCHED_FIFO too.)
            assert!(row["skipped"].is_null(), "{what}");
            assert_eq!(row["scheduling"]["setting"], "inherit", "{what}");
        }
        assert!(finite(&row["control_steps_per_s"], &what) > 0.0);
        finite(&row["fraction_of_inv_rtt_p50"], &what);
        // The user's `--set` reached the child run, before the row's own settings.
        let overrides: Vec<&str> = row["overrides"]
            .as_array()
            .unwrap_or_else(|| panic!("{what}: overrides"))
            .iter()
            .filter_map(Value::as_str)
            .collect();
        assert_eq!(
            overrides.first(),
            Some(&PAPER_PREFIX),
            "{what}: {overrides:?}"
        );
        let own_record = format!("runtime.record=\"{}\"", row["record"].as_str().unwrap());
        assert!(
            overrides[1..].contains(&own_record.as_str()),
            "{what}: {overrides:?}"
        );
        assert!(finite(&row["cpu_us_per_step_all_processes"], &what) > 0.0);
        // Per area a measurement and a command, a share per tie-line end, and the recorder's:
        // two-area-textbook 2 areas and 1 line, paper 4 areas and 4 lines, sparse-random-16
        // 16 areas and 23 lines.
        let areas = row["areas"].as_f64().expect("areas");
        let shares = match areas as u64 {
            2 => 2.0,
            4 => 8.0,
            16 => 46.0,
            other => panic!("{what}: a lockstep row of {other} areas"),
        };
        let recorder = match row["record_in_run"].as_str() {
            Some("all") => 3.0 * areas,
            Some("measurements") => areas,
            Some("blocks") => areas / 128.0,
            other => panic!("{what}: recording {other:?}"),
        };
        assert_eq!(
            row["deliveries_per_step"].as_f64(),
            Some(2.0 * areas + shares + recorder),
            "{what}"
        );
        for ceiling in [
            "steps_per_s_ceiling_at_zenoh_delivery_cost",
            "steps_per_s_ceiling_at_raw_tcp_delivery_cost",
            "steps_per_s_ceiling_at_raw_unix_delivery_cost",
            "steps_per_s_ceiling_at_crowded_zenoh_delivery_cost",
            "steps_per_s_ceiling_at_crowded_raw_tcp_delivery_cost",
        ] {
            assert!(finite(&row[ceiling], &what) > 0.0, "{what}: {ceiling}");
        }
        // The crowded ceiling is taken at the run's own density.
        let areas_n = areas as usize;
        let density = if cpus < 2 {
            areas_n
        } else {
            areas_n.div_ceil(cpus)
        };
        assert_eq!(row["crowded_pairs_per_cpu"], density, "{what}");
        finite(&row["fraction_of_zenoh_ceiling"], &what);
        finite(&row["fraction_of_crowded_zenoh_ceiling"], &what);
        assert_eq!(row["cost"]["node_processes_seen"], nodes, "{what}");
        let summary_cost = &row["cost_in_summary"];
        assert_eq!(
            summary_cost["nodes_at_exit"], nodes,
            "{what}: {summary_cost}"
        );
        assert_eq!(summary_cost["reported_by_nodes"]["nodes"], nodes, "{what}");
    }
    assert_eq!(fifo_rows, 1, "{lockstep:?}");
    finite(&bench["lockstep_4_default_over_all"], "default over all");
    // The default configuration at 2, 4 and 16 areas, in deliveries per second: its steps/s
    // times its deliveries per step, each from its own row.
    let by_areas = bench["lockstep_deliveries_per_s_by_areas"]
        .as_object()
        .expect("lockstep_deliveries_per_s_by_areas");
    let mut sizes: Vec<&str> = by_areas.keys().map(String::as_str).collect();
    sizes.sort_unstable();
    assert_eq!(sizes, ["16", "2", "4"], "{by_areas:?}");
    for (areas, entry) in by_areas {
        let row = lockstep
            .iter()
            .find(|r| {
                r["areas"].as_u64().map(|n| n.to_string()).as_ref() == Some(areas)
                    && r["record"] == "auto"
                    && r["dispatch"] == "auto"
                    && r["cpu_affinity"] == "areas"
                    && r["scheduling"]["setting"] == "inherit"
                    && r["link"] == "unix"
            })
            .unwrap_or_else(|| panic!("no default row of {areas} areas: {lockstep:?}"));
        let sps = finite(&row["control_steps_per_s"], areas);
        let per_step = finite(&row["deliveries_per_step"], areas);
        let per_s = finite(&entry["deliveries_per_s"], areas);
        assert!(
            (per_s - sps * per_step).abs() <= 1e-9 * per_s,
            "{areas} areas: {entry} against {row}"
        );
        assert!(
            bench["cost"][format!("lockstep_{areas}")].is_object(),
            "{areas} areas"
        );
    }
    assert!(
        stdout.contains("deliveries per second (default configuration): 2 areas "),
        "{stdout}"
    );

    // bench-compare of the report with itself: the same machine, every figure found and
    // unchanged, every target listed once with the same verdict on both sides.
    let report = out.join("bench.json");
    let report = report.to_str().unwrap();
    let (ok, compared, err) =
        coordinator(&["bench-compare", report, report], Duration::from_secs(30));
    assert!(ok, "bench-compare failed: {err}");
    assert!(compared.starts_with("same machine: "), "{compared}");
    let figures: Vec<&str> = compared
        .lines()
        .skip_while(|l| !l.starts_with("figure"))
        .skip(1)
        .take_while(|l| !l.is_empty())
        .collect();
    assert!(figures.len() >= 20, "{compared}");
    for line in &figures {
        // Without Python the peers did not run, and their ratios are absent on both sides.
        if python.is_err() && line.contains("scipy") {
            continue;
        }
        assert!(
            line.ends_with("1.00x  ~"),
            "every figure is in a full report: {line}"
        );
    }
    let targets = bench["targets"].as_array().expect("targets");
    let verdict_lines: Vec<&str> = compared.lines().filter(|l| l.starts_with('[')).collect();
    assert_eq!(verdict_lines.len(), targets.len(), "{compared}");
    for line in verdict_lines {
        assert!(
            line.starts_with("[PASS -> PASS]")
                || line.starts_with("[FAIL -> FAIL]")
                || line.starts_with("[ -   ->  -  ]"),
            "{line}"
        );
    }

    // Realtime: 100 Hz and 1 kHz with their bare baselines at the same time; 1 kHz on the
    // node threads (`dispatch = "thread"`, not judged) and in SCHED_FIFO too where the bench
    // may (root, CAP_SYS_NICE or RLIMIT_RTPRIO).
    let realtime: Vec<&Value> = bench["realtime"]
        .as_array()
        .expect("realtime rows")
        .iter()
        .filter(|r| r["skipped"].is_null())
        .collect();
    assert!((3..=4).contains(&realtime.len()), "{realtime:?}");
    let judged_rows = realtime.iter().filter(|r| r["judged"] == true).count();
    assert_eq!(judged_rows, realtime.len() - 1, "{realtime:?}");
    for row in realtime {
        let what = format!(
            "realtime {} Hz {} dispatch {}",
            row["control_hz"], row["scheduling"]["setting"], row["dispatch"]
        );
        // Where the nodes handled their messages is what the run says it did: in the
        // callbacks by default (plants take their inputs there, the step stays on the node
        // thread), on the node threads in the comparison row.
        let in_callbacks = row["dispatch"] == "auto";
        assert_eq!(row["judged"], in_callbacks, "{what}");
        // The user's `--set` reached the child run, before the row's own settings.
        assert_eq!(
            row["overrides"][0], PAPER_PREFIX,
            "{what}: {}",
            row["overrides"]
        );
        assert!(
            row["overrides"].as_array().is_some_and(|o| o.len() > 1
                && o[1..].iter().any(|s| s
                    .as_str()
                    .is_some_and(|s| s.starts_with("time.duration_s=")))),
            "{what}: {}",
            row["overrides"]
        );
        // The judged 1 kHz rows ran in two rounds: their overruns are the rounds' summed, the
        // rest of the row is the round with the median latency ratio.
        let rounds = if in_callbacks && row["control_hz"].as_f64() == Some(1000.0) {
            2
        } else {
            1
        };
        assert_eq!(row["rounds"], rounds, "{what}");
        let sum = |field: &str| -> f64 {
            let per_round = row[field].as_array().expect(field);
            assert_eq!(per_round.len(), rounds, "{what}: {field}");
            per_round.iter().map(|v| v.as_f64().expect(field)).sum()
        };
        assert_eq!(
            row["overruns"].as_f64(),
            Some(sum("rounds_overruns")),
            "{what}"
        );
        assert_eq!(
            row["bare_sleep_loop"]["overruns"].as_f64(),
            Some(sum("rounds_bare_overruns")),
            "{what}"
        );
        let representative = row["representative_round"].as_u64().expect("round") as usize;
        assert!((1..=rounds).contains(&representative), "{what}");
        assert_eq!(
            row["rounds_latency_p99_ratio_to_paced_pingpong_p99"][representative - 1],
            row["latency_p99_ratio_to_paced_pingpong_p99"],
            "{what}"
        );
        let d = &row["dispatch_in_run"];
        assert_eq!(d["plants_in_callbacks"], in_callbacks, "{what}: {d}");
        assert_eq!(d["controllers_in_callbacks"], in_callbacks, "{what}: {d}");
        assert_eq!(d["plants_step_in_callbacks"], false, "{what}: {d}");
        // The loop delay in steps of command delay, beside GITSMC's margin on the scenario.
        let ld = &row["loop_delay"];
        let p99_steps = ld["command_delay_steps_p99"].as_u64().expect("p99 steps");
        assert!(p99_steps >= 1, "{what}: {ld}");
        assert!(ld["delay_margin_steps"].as_u64().is_some(), "{what}: {ld}");
        assert!(
            row["bare_sleep_loop"]["periods_per_thread"]
                .as_u64()
                .is_some_and(|p| p > 0),
            "{what}"
        );
        finite(&row["overruns_per_10k_periods"], &what);
        finite(&row["bare_sleep_loop"]["overruns_per_10k_periods"], &what);
        let p = finite(&row["overruns_p_value_ratio_at_most_2"], &what);
        assert!((0.0..=1.0).contains(&p), "{what}: {p}");
        // The counts judge only where the bare loop had too few overruns for a ratio.
        let few = row["bare_sleep_loop"]["overruns"]
            .as_f64()
            .expect("bare overruns")
            < 10.0;
        assert_eq!(row["overruns_judged_by_counts"], few, "{what}");
        assert_ordered(
            &row["latency_measurement_to_command_s"],
            [
                "p50_max_over_areas",
                "p99_max_over_areas",
                "p999_max_over_areas",
            ],
            &what,
        );
        assert_ordered(
            &row["paced_pingpong"],
            ["rtt_p50_s", "rtt_p99_s", "rtt_p999_s"],
            &what,
        );
        finite(&row["latency_p99_ratio_to_paced_pingpong_p99"], &what);
        if row["scheduling"]["setting"] == "fifo" {
            assert_eq!(row["scheduling"]["nodes_fifo"], 8, "{what}");
        }
    }

    // Every target was measured (pass is true or false), but the two against scipy without
    // the peers: 2 peers, 1 scaling, 7 lockstep (3 default, 2 "all", 2 "measurements") and 2
    // more where the SCHED_FIFO row ran, 2 per judged realtime row.
    let targets = bench["targets"].as_array().expect("targets");
    let fifo_ran = lockstep
        .iter()
        .any(|r| r["scheduling"]["setting"] == "fifo" && r["skipped"].is_null());
    assert_eq!(
        targets.len(),
        10 + 2 * usize::from(fifo_ran) + 2 * judged_rows,
        "{targets:?}"
    );
    for target in targets {
        let against_scipy = target["target"]
            .as_str()
            .is_some_and(|t| t.contains("scipy"));
        if against_scipy && python.is_err() {
            assert!(target["pass"].is_null(), "{target}");
        } else {
            assert!(target["pass"].is_boolean(), "not measured: {target}");
        }
    }
}

#[test]
fn bench_only_runs_the_parts_asked_for() {
    let dir = temp_dir("bench-only");
    let out = dir.join("bench");
    let out_arg = out.to_str().unwrap();
    let (ok, stdout, stderr) = coordinator(
        &[
            "bench",
            "--quick",
            "--only",
            "batch,recorder",
            "--out",
            out_arg,
        ],
        Duration::from_secs(300),
    );
    assert!(ok, "bench --only failed:\n{stderr}\n{stdout}");
    let bench = read_json(&out.join("bench.json"));
    // In the order the bench runs them, whatever the order asked.
    assert_eq!(bench["parts"], serde_json::json!(["recorder", "batch"]));
    assert_eq!(
        bench["batch"]["identical_results"], true,
        "{}",
        bench["batch"]
    );
    assert!(bench["recorder"]["messages"]
        .as_u64()
        .is_some_and(|m| m > 0));
    for skipped in ["inprocess", "scaling", "pingpong", "lockstep", "realtime"] {
        assert!(
            bench.get(skipped).is_none(),
            "{skipped} ran: {}",
            bench[skipped]
        );
    }
    assert_eq!(bench["targets"], serde_json::json!([]));

    // A part that does not exist is refused with the ones that do.
    let (ok, _, stderr) = coordinator(
        &["bench", "--only", "lockstp", "--out", out_arg],
        Duration::from_secs(30),
    );
    assert!(!ok);
    assert!(
        stderr.contains("lockstp") && stderr.contains("lockstep") && stderr.contains("in-process"),
        "{stderr}"
    );

    // The networked parts without their binaries (a directory with none of them, as a bench
    // after scripts/paper.sh lacks lfc-pingpong): refused before anything runs, naming what is
    // missing and where.
    let empty = dir.join("no-binaries");
    std::fs::create_dir_all(&empty).unwrap();
    let (ok, _, stderr) = coordinator(
        &[
            "bench",
            "--quick",
            "--only",
            "batch,lockstep",
            "--bin-dir",
            empty.to_str().unwrap(),
            "--out",
            out_arg,
        ],
        Duration::from_secs(30),
    );
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains("coordinator, plant-node, controller-node, lfc-pingpong")
            && stderr.contains(empty.to_str().unwrap())
            && stderr.contains("they are not there")
            && !stderr.contains("[bench] batch:"),
        "{stderr}"
    );
}

#[test]
fn peers_reproduce_a_sixteen_area_grid_and_notice_a_wrong_model() {
    let Some(python) = python_or_skip() else {
        return;
    };
    let dir = temp_dir("peers-16");
    // Heterogeneous areas (parameters within +-10 % of the paper's), a random sparse tie-line
    // graph, the paper's disturbances: more coupling paths than the 4-area ring.
    let sets = [
        "--set",
        "system.preset=\"sparse-random-16\"",
        "--set",
        "time.duration_s=60",
    ];
    let scenario = paper_scenario();
    let model = dir.join("model.json");
    let mut export = sets.to_vec();
    export.extend(["export-model", scenario.to_str().unwrap(), "--out"]);
    export.push(model.to_str().unwrap());
    let (ok, _, stderr) = coordinator(&export, Duration::from_secs(120));
    assert!(ok, "export-model failed: {stderr}");

    let peers = run_peers(&python, &model, &dir.join("peers.json"), &[]);
    assert_eq!(peers["areas"], 16);
    let mut simulated = Vec::new();
    for controller in ["gitsmc", "pi"] {
        let mut args = vec!["--controller", controller];
        args.extend_from_slice(&sets);
        simulated.push(simulate_json(
            &scenario,
            &args,
            &dir.join(format!("sim-{controller}")),
        ));
    }
    let pairs = [("gitsmc", &simulated[0]), ("pi", &simulated[1])];
    let checked = assert_peers_agree(&peers, &pairs, "16 areas");
    assert_eq!(checked, 6, "two controllers x RK45, LSODA, numpy: {peers}");

    // The same comparison must fail for a model that is slightly wrong: area 3's governor
    // input gain (the b column of mu) 1 % high.
    let mut wrong = read_json(&model);
    let b = wrong["areas"][2]["b"]
        .as_array_mut()
        .expect("area 3's b vector");
    let mut scaled = 0;
    for v in b.iter_mut() {
        let x = v.as_f64().expect("a number in b");
        if x != 0.0 {
            *v = Value::from(x * 1.01);
            scaled += 1;
        }
    }
    assert!(scaled > 0, "area 3 has no governor input");
    let wrong_path = dir.join("wrong-model.json");
    std::fs::write(&wrong_path, serde_json::to_string(&wrong).unwrap()).unwrap();
    let off = run_peers(
        &python,
        &wrong_path,
        &dir.join("peers-wrong.json"),
        &["--methods", "numpy_expm"],
    );
    for (controller, summary) in pairs {
        let diff = worst_index_diff(&off["runs"][controller]["numpy_expm"], summary);
        assert!(
            diff > 1e3 * EXACT_AGREEMENT,
            "{controller}: a 1 % wrong governor gain in area 3 still agrees to {diff:e}"
        );
    }
}
