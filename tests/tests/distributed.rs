//! The distributed runtime end to end: nine processes over Zenoh on loopback.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfc_tests::*;
use serde_json::Value;

/// The runs of this file share two cores: run them one at a time so that a lockstep run's load
/// does not become a realtime run's latency.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// The socket directories (`lfc-<pid>-...` in the temporary directory) of coordinator `pid`.
fn run_socket_dirs(pid: u32) -> Vec<std::path::PathBuf> {
    let prefix = format!("lfc-{pid}-");
    std::fs::read_dir(std::env::temp_dir())
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// The inodes of the sockets listed in a /proc/net table (`tcp`: column 10; `unix`: column 7).
fn socket_inodes(table: &str) -> std::collections::HashSet<u64> {
    let column = if table.ends_with("unix") { 6 } else { 9 };
    std::fs::read_to_string(table)
        .unwrap_or_default()
        .lines()
        .skip(1)
        .filter_map(|l| l.split_whitespace().nth(column)?.parse().ok())
        .collect()
}

/// The inodes of the sockets process `pid` has open.
fn process_socket_inodes(pid: u32) -> Vec<u64> {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|fds| {
            fds.flatten()
                .filter_map(|fd| {
                    let target = std::fs::read_link(fd.path()).ok()?;
                    let target = target.to_str()?;
                    target
                        .strip_prefix("socket:[")?
                        .strip_suffix(']')?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The stepping (x(0) to x(steps), or to the newest x(k) of a partial run, by the plants' clocks) lies within the coordinator's wall,
/// which also holds the end of the run, and the rates follow from both.
fn assert_stepping_within_the_coordinators_wall(t: &Value) {
    let stepping = t["stepping_wall_s"].as_f64().expect("stepping_wall_s");
    let wall = t["wall_s"].as_f64().unwrap();
    assert!(
        stepping > 0.0 && stepping < wall,
        "stepping {stepping} s, wall {wall} s"
    );
    let per_s = t["control_steps_per_s"].as_f64().unwrap();
    let over_wall = t["control_steps_per_s_over_coordinator_wall"]
        .as_f64()
        .unwrap();
    assert!(
        (per_s * stepping - over_wall * wall).abs() < 1e-6 * per_s * stepping,
        "{t}"
    );
}

fn indices(v: &Value) -> [f64; 4] {
    let ix = &v["indices"];
    ["ITAE", "IAE", "ITSE", "ISE"].map(|k| ix[k].as_f64().expect(k))
}

#[test]
fn lockstep_spawns_eight_nodes_matches_simulate_and_repeats_byte_for_byte() {
    let _serial = serial();
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    // The default configuration (what scripts/paper.sh runs) goes the whole 400 s of the paper
    // scenario; the other four stop at 120 s, after the steps at 50 and 100 s (12,001 steps,
    // 94 record blocks or more), against `simulate` of the same 120 s. At the full length the
    // five runs took 125 s of the CI's 30 minutes (2026-12-24); what they check (the same bits
    // under every recording, placement, dispatch, class and link) does not need 40,000 steps
    // each.
    const FULL_S: u64 = 400;
    const SHORT_S: u64 = 120;
    let mut sims = std::collections::BTreeMap::new();
    for duration in [FULL_S, SHORT_S] {
        let sim_dir = temp_dir(&format!("sim{duration}"));
        let set = format!("time.duration_s={duration}");
        let sim = simulate_json(Path::new(scenario), &["--set", &set], &sim_dir);
        let csv = std::fs::read(sim_dir.join("gitsmc.csv")).unwrap();
        sims.insert(duration, (sim, csv));
    }

    // The first run has the defaults: the measurements in blocks, every node stepping inside its
    // callbacks, Unix sockets. The second records every message over TCP, the third
    // measurements and status only and leaves the processes unpinned (both with every node in
    // its callbacks, paced by the recorder), the fourth is the first on the node threads over
    // TCP, the fifth the first with every node in SCHED_FIFO (the fastest lockstep, where
    // permitted): the same numbers, fewer topics.
    for (run, (record, affinity, dispatch, scheduling, link, duration)) in [
        ("blocks", "areas", "auto", "inherit", "auto", FULL_S),
        ("all", "areas", "auto", "inherit", "tcp", SHORT_S),
        ("measurements", "none", "auto", "inherit", "unix", SHORT_S),
        ("blocks", "areas", "thread", "inherit", "tcp", SHORT_S),
        ("blocks", "areas", "auto", "fifo", "auto", SHORT_S),
    ]
    .into_iter()
    .enumerate()
    {
        let (sim, sim_csv) = &sims[&duration];
        let dir = temp_dir(&format!("lockstep{run}"));
        let record_set = format!("runtime.record=\"{record}\"");
        let affinity_set = format!("runtime.cpu_affinity=\"{affinity}\"");
        let dispatch_set = format!("runtime.dispatch=\"{dispatch}\"");
        let scheduling_set = format!("runtime.scheduling=\"{scheduling}\"");
        let link_set = format!("runtime.link=\"{link}\"");
        let duration_set = format!("time.duration_s={duration}");
        let (ok, out, err) = coordinator(
            &[
                "run",
                scenario,
                "--mode",
                "lockstep",
                "--json",
                "--no-plots",
                "--out",
                dir.to_str().unwrap(),
                "--set",
                &record_set,
                "--set",
                &affinity_set,
                "--set",
                &dispatch_set,
                "--set",
                &scheduling_set,
                "--set",
                &link_set,
                "--set",
                &duration_set,
            ],
            Duration::from_secs(400),
        );
        if !ok && scheduling == "fifo" && err.contains("not permitted") {
            eprintln!(
                "skipped run {run}: SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE): {err}"
            );
            continue;
        }
        assert!(ok, "lockstep run failed: {err}");
        let summary: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(summary["schema"], "lfc-summary/1");
        assert_eq!(summary["mode"], "lockstep");
        let nodes = summary["nodes"].as_array().unwrap();
        assert_eq!(nodes.len(), 8, "{nodes:?}");
        for n in nodes {
            assert!(n["pid"].as_u64().is_some(), "node without pid: {n}");
            assert_eq!(n["exit_status"], 0, "node did not exit cleanly: {n}");
            // A clean run refuses nothing and falls back nowhere.
            let c = &n["counters"];
            for field in ["decode_errors", "rejected", "fallbacks"] {
                assert_eq!(c[field].as_u64(), Some(0), "{}: {field} in {c}", n["name"]);
            }
        }
        assert_eq!(
            summary["steps"].as_u64(),
            Some(duration * 100),
            "10 ms steps"
        );
        for (a, b) in indices(&summary).iter().zip(indices(sim)) {
            assert!(rel_diff(*a, b) <= 1e-9, "lockstep {a} vs simulate {b}");
        }
        assert_eq!(summary["transport"]["decode_errors"], 0);
        // No deadlines, no pace, no drift between areas in lockstep: nothing reported as if.
        for key in [
            "deadline_overruns",
            "jitter_p99_max_over_areas_s",
            "speed_factor",
        ] {
            assert!(summary["transport"][key].is_null(), "{key}");
        }
        assert!(summary["transport"].get("area_clock_skew").is_none());
        assert_stepping_within_the_coordinators_wall(&summary["transport"]);
        // Nobody left or joined: the starting line-up is not reported as joins.
        assert_eq!(
            summary["transport"]["node_events"].as_array().map(Vec::len),
            Some(0),
            "{}",
            summary["transport"]["node_events"]
        );
        let recording = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
        assert!(recording.finished);
        assert!(recording.metadata.contains_key("lfc.scenario"));
        assert_eq!(summary["transport"]["record"], record);
        assert_eq!(summary["transport"]["cpu_affinity"], affinity);
        let expected_link = if link == "tcp" { "tcp" } else { "unix" };
        assert_eq!(summary["transport"]["link"], expected_link);
        assert_eq!(summary["transport"]["link_setting"], link);
        let sched = &summary["transport"]["scheduling"];
        assert_eq!(sched["setting"], scheduling, "{sched}");
        if scheduling == "fifo" {
            assert_eq!(sched["nodes_fifo"], 8, "{sched}");
        }
        // The host is named, as in bench.json.
        let machine = &summary["transport"]["coordinator_machine"];
        assert_eq!(
            machine["allowed_cpus"].as_array().map(Vec::len),
            Some(coordinator::launch::allowed_cpus().len()),
            "{machine}"
        );
        let d = &summary["transport"]["dispatch"];
        assert_eq!(d["setting"], dispatch);
        assert_eq!(d["plants_in_callbacks"], dispatch == "auto", "{d}");
        assert_eq!(d["controllers_in_callbacks"], dispatch == "auto", "{d}");
        assert_eq!(d["plants_step_in_callbacks"], dispatch == "auto", "{d}");
        // Where the recorder subscribes to per-step messages, the plants stepping in callbacks
        // are paced by it, and it told them how far it had recorded throughout the run.
        let paced = dispatch == "auto" && record != "blocks";
        let window = d["recorder_window_steps"].as_u64().unwrap();
        assert_eq!(window > 0, paced, "{d}");
        if paced {
            let steps = summary["steps"].as_u64().unwrap();
            assert!(
                d["recorded_acknowledgements"].as_u64().unwrap() >= steps / window,
                "{d}"
            );
        } else {
            assert_eq!(d["recorded_acknowledgements"], 0, "{d}");
        }
        let cpus = summary["transport"]["area_cpus"].as_array().unwrap();
        assert_eq!(cpus.len(), 4);
        let two_cpus = coordinator::launch::allowed_cpus().len() >= 2;
        for c in cpus {
            assert_eq!(c.is_u64(), affinity == "areas" && two_cpus, "{cpus:?}");
        }
        // Each spawned node reports the CPU of its area.
        for n in nodes {
            let area = n["area"].as_u64().unwrap() as usize;
            assert_eq!(n["cpu"], cpus[area - 1], "{n}");
        }
        let has = |suffix: &str| recording.topics.keys().any(|t| t.ends_with(suffix));
        assert!(
            has("/area/1/meas") && has("/status/plant/1"),
            "{:?}",
            recording.topics
        );
        let meas_topic = recording
            .topics
            .keys()
            .find(|t| t.ends_with("/area/1/meas"))
            .unwrap();
        assert_eq!(
            recording.topics[meas_topic],
            duration * 100 + 1,
            "every x(k) recorded"
        );
        // Blocks are recorded as the measurements they carry.
        assert!(!has("/area/1/record"), "{:?}", recording.topics);
        assert_eq!(
            has("/area/1/cmd"),
            record == "all",
            "{:?}",
            recording.topics
        );
        assert_eq!(
            has("/area/1/freq"),
            record == "all",
            "{:?}",
            recording.topics
        );
        assert!(
            std::fs::read(dir.join("gitsmc.csv")).unwrap() == *sim_csv,
            "lockstep run {run} ({duration} s; its recording, placement, dispatch, scheduling \
             class or link) gave other CSV bytes than simulate"
        );
    }
}

/// `coordinator run` of the paper scenario in real time at `speed`, with `extra` options, into
/// `dir`: (succeeded, stdout, stderr).
fn run_realtime(
    dir: &std::path::Path,
    speed: &str,
    extra: &[&str],
    limit: Duration,
) -> (bool, String, String) {
    let scenario = paper_scenario();
    let mut args = vec![
        "run",
        scenario.to_str().unwrap(),
        "--mode",
        "realtime",
        "--speed",
        speed,
        "--json",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    coordinator(&args, limit)
}

fn realtime_run(controller: &str, tag: &str) -> Value {
    let _serial = serial();
    let dir = temp_dir(tag);
    let (ok, out, err) = run_realtime(
        &dir,
        "20",
        &["--controller", controller],
        Duration::from_secs(240),
    );
    assert!(ok, "realtime run failed: {err}");
    let s: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(s["mode"], "realtime");
    assert_stepping_within_the_coordinators_wall(&s["transport"]);
    // The plants' speed, by their clocks, over the paper scenario's 400 s simulated.
    let stepping = s["transport"]["stepping_wall_s"].as_f64().unwrap();
    let effective = s["transport"]["effective_speed_factor"].as_f64().unwrap();
    assert!(
        (effective * stepping - 400.0).abs() < 1e-6,
        "{effective} x {stepping} s"
    );
    // `cpu_affinity = "auto"` leaves realtime nodes to the scheduler, and `scheduling =
    // "inherit"` leaves every process in the class it was started with (seen for all eight).
    assert_eq!(s["transport"]["cpu_affinity"], "none");
    let sched = &s["transport"]["scheduling"];
    assert_eq!(sched["setting"], "inherit");
    assert_eq!(
        sched["nodes_fifo"].as_u64().unwrap() + sched["nodes_normal"].as_u64().unwrap(),
        8,
        "{sched}"
    );
    assert_eq!(s["nodes"].as_array().unwrap().len(), 8);
    for node in s["nodes"].as_array().unwrap() {
        // Each node's own report of its class (wire version 3) is what the coordinator read
        // from its /proc, and its cost is there.
        assert_eq!(
            node["process"]["scheduling"], node["scheduling"]["policy"],
            "{node}"
        );
        assert!(
            node["process"]["peak_rss_mb"].as_f64().unwrap() > 1.0,
            "{node}"
        );
        assert!(
            node["process"]["cpu_user_s"].as_f64().unwrap() > 0.0,
            "{node}"
        );
        // The kernel's figures when the coordinator reaped it include the node's last status
        // and what came after it (closing the session).
        let at_exit = &node["process_at_exit"];
        for field in ["peak_rss_mb", "cpu_user_s", "cpu_system_s"] {
            let (exit, reported) = (at_exit[field].as_f64(), node["process"][field].as_f64());
            assert!(
                exit.unwrap_or(f64::NAN) >= reported.unwrap(),
                "{field}: at exit {exit:?} < reported {reported:?}: {node}"
            );
        }
    }
    let cost = &s["transport"]["cost"];
    assert_eq!(cost["nodes_reporting"], 8, "{cost}");
    assert_eq!(cost["nodes_at_exit"], 8, "{cost}");
    assert_eq!(cost["reported_by_nodes"]["nodes"], 8, "{cost}");
    assert!(
        cost["cpu_s_per_area_per_sim_s"].as_f64().unwrap() > 0.0,
        "{cost}"
    );
    let t = &s["transport"];
    // By default realtime plants take their commands and shares in the callbacks, and step on
    // their node threads at the deadlines; controllers answer in the callbacks.
    let d = &t["dispatch"];
    assert_eq!(d["setting"], "auto", "{d}");
    assert_eq!(d["plants_in_callbacks"], true, "{d}");
    assert_eq!(d["controllers_in_callbacks"], true, "{d}");
    assert_eq!(d["plants_step_in_callbacks"], false, "{d}");
    // (Only the controllers of outside plants would answer on their threads.)
    assert_eq!(
        d["controllers_on_node_threads"],
        serde_json::json!([]),
        "{d}"
    );
    assert!(t["deadline_overruns"].as_u64().is_some());
    assert!(t["jitter_p99_max_over_areas_s"].as_f64().is_some());
    let lat = &t["latency_measurement_to_command_s"];
    let p50 = lat["p50_max_over_areas"].as_f64().unwrap();
    let p99 = lat["p99_max_over_areas"].as_f64().unwrap();
    assert!(p50 > 0.0 && p99 >= p50, "latency percentiles {lat}");
    // The latency in steps of command delay, beside the controller's in-process delay margin
    // on the same scenario: GITSMC's is below the 64 steps tried, PI is stable at all of them.
    let ld = &t["loop_delay"];
    let period = ld["control_period_wall_s"].as_f64().unwrap();
    // The period the plants stepped at: the requested 0.5 ms, or the achieved one when they
    // could not keep the pace.
    let stepped_speed = if effective < 20.0 { effective } else { 20.0 };
    assert!(
        (period - 0.01 / stepped_speed).abs() < 1e-12,
        "{ld} (effective speed {effective})"
    );
    // The areas' clocks stay within the plants' neighbour lead of each other, per tie line:
    // the paper's grid is at most two lines across, plus the skew's own resolution of a step.
    let skew = &t["area_clock_skew"];
    let lead = skew["neighbour_lead_bound_steps"].as_u64().unwrap();
    assert_eq!(lead, 10, "max(2 steps, 5 ms) at 0.5 ms per step: {skew}");
    let (skew_p99, skew_max) = (
        skew["p99_steps"].as_u64().unwrap(),
        skew["max_steps"].as_u64().unwrap(),
    );
    assert!(
        skew_p99 <= skew_max && skew_max <= 2 * (lead + 1) + 1,
        "{skew}"
    );
    let steps = |k: &str| ld[k].as_u64().unwrap_or_else(|| panic!("{k}: {ld}"));
    let (d50, d99) = (
        steps("command_delay_steps_p50"),
        steps("command_delay_steps_p99"),
    );
    assert!(d50 >= 1 && d99 >= d50, "{ld}");
    assert_eq!(d99, 1 + (p99 / period).floor() as u64, "{ld}");
    let margin = steps("delay_margin_steps");
    let beyond = controller == "pi";
    assert_eq!(ld["delay_margin_beyond_limit"], beyond, "{ld}");
    assert!(margin >= 1 && (margin < 64 || beyond), "{ld}");
    assert_eq!(
        ld["p99_within_delay_margin"],
        beyond || d99 <= margin,
        "{ld}"
    );
    s
}

#[test]
fn scheduling_fifo_makes_the_coordinator_and_every_node_real_time() {
    let _serial = serial();
    let dir = temp_dir("rt-fifo");
    let (ok, out, err) = run_realtime(
        &dir,
        "10",
        &[
            "--set",
            "time.duration_s=20",
            "--set",
            "runtime.scheduling=\"fifo\"",
            "--set",
            "runtime.fifo_priority=7",
        ],
        Duration::from_secs(120),
    );
    if !ok && err.contains("not permitted") {
        eprintln!("skipped: SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE): {err}");
        return;
    }
    assert!(ok, "realtime run with scheduling = fifo failed: {err}");
    let s: Value = serde_json::from_str(&out).unwrap();
    let sched = &s["transport"]["scheduling"];
    assert_eq!(sched["setting"], "fifo");
    assert_eq!(sched["fifo_priority"], 7);
    assert_eq!(sched["coordinator"], "fifo");
    // One below the nodes: recording never runs ahead of a tick or a hop.
    assert_eq!(sched["coordinator_priority"], 6);
    assert_eq!(sched["nodes_fifo"], 8, "{sched}");
    for node in s["nodes"].as_array().unwrap() {
        assert_eq!(
            node["scheduling"],
            serde_json::json!({"policy": "fifo", "priority": 7}),
            "{}",
            node["name"]
        );
        // What the node says of itself (wire version 3) agrees with the coordinator's reading
        // of its /proc.
        let process = &node["process"];
        assert_eq!(process["scheduling"], "fifo", "{node}");
        assert_eq!(process["priority"], 7, "{node}");
    }
    assert_eq!(s["stable"], true, "{}", s["areas"]);
}

#[test]
fn realtime_at_speed_twenty_pi_stays_stable_and_timing_is_reported() {
    // PI tolerates delays of a second (in-process: stable at 100 steps of command delay), so
    // the VM's stalls (5..150 ms wall = 0.1..3 s simulated at speed 20) do not destabilise it.
    let s = realtime_run("pi", "rt-pi");
    assert_eq!(s["stable"], true, "{}", s["areas"]);
}

#[test]
fn realtime_at_speed_twenty_gitsmc_stays_stable_and_timing_is_reported() {
    // GITSMC keeps a delay margin of 0.14 s simulated (14 periods); plants slip their schedule
    // after a VM stall instead of catching up, so the loop delay stays a few periods.
    let s = realtime_run("gitsmc", "rt-gitsmc");
    assert_eq!(s["stable"], true, "{} {}", s["areas"], s["transport"]);
    let eff = s["transport"]["effective_speed_factor"].as_f64().unwrap();
    assert!(eff > 0.0 && eff <= 20.5, "effective speed factor {eff}");
}

#[test]
fn sigint_leaves_no_process_behind_and_a_readable_recording() {
    let _serial = serial();
    let dir = temp_dir("sigint");
    let mut cmd = Command::new(binary("coordinator"));
    cmd.args([
        "run",
        paper_scenario().to_str().unwrap(),
        "--mode",
        "lockstep",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
    ])
    .stdin(Stdio::null())
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    let mut run = Guard::spawn(&mut cmd);
    // Wait (bounded) until the run is under way: the recording holds measurements.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mcap = dir.join("run.mcap");
    loop {
        let size = std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0);
        if size > 200_000 {
            break;
        }
        assert!(Instant::now() < deadline, "the run never got going");
        std::thread::sleep(Duration::from_millis(50));
    }
    let needle = dir.to_str().unwrap().to_string();
    // The coordinator's own command line names the directory too: only the nodes count.
    let nodes: Vec<(u32, String)> = processes_mentioning(&needle)
        .into_iter()
        .filter(|(_, c)| c.contains("-node "))
        .collect();
    assert_eq!(nodes.len(), 8, "node processes: {nodes:?}");
    // The coordinator started every node, so they talk over Unix sockets in its run's own
    // directory (`runtime.link = "auto"`), and none of them has a TCP connection open.
    let coordinator_pid = run.pid();
    let socket_dirs = run_socket_dirs(coordinator_pid);
    assert_eq!(socket_dirs.len(), 1, "{socket_dirs:?}");
    let tcp = socket_inodes("/proc/net/tcp");
    let unix = socket_inodes("/proc/net/unix");
    for (pid, cmdline) in &nodes {
        let fds = process_socket_inodes(*pid);
        assert!(
            fds.iter().any(|inode| unix.contains(inode)),
            "{cmdline}: no Unix socket among its sockets {fds:?}"
        );
        assert!(
            !fds.iter().any(|inode| tcp.contains(inode)),
            "{cmdline}: a TCP socket among its sockets {fds:?}"
        );
        assert!(cmdline.contains("unixsock-stream/"), "{cmdline}");
    }
    // SAFETY: signalling the coordinator process we spawned.
    unsafe {
        libc::kill(run.pid() as i32, libc::SIGINT);
    }
    let out = run.wait_bounded(Duration::from_secs(30));
    assert!(
        !out.status.success(),
        "an interrupted run must not report success"
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("interrupted"), "{stderr}");
    let left = processes_mentioning(&needle);
    assert!(left.is_empty(), "processes left behind: {left:?}");
    let left = run_socket_dirs(coordinator_pid);
    assert!(left.is_empty(), "socket directory left behind: {left:?}");
    let rec = coordinator::record::read_recording(&mcap).unwrap();
    assert!(
        rec.messages > 1000,
        "recording holds {} messages",
        rec.messages
    );
    assert!(rec.topics.keys().any(|t| t.ends_with("/meas")));
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("gitsmc.summary.json")).expect("partial summary written"),
    )
    .expect("the partial summary is JSON");
    // It says it is partial, and its figures are of the steps that ran.
    assert_eq!(summary["complete"], false, "{summary}");
    assert_eq!(summary["stop_reason"], "interrupted", "{summary}");
    let (ran, planned) = (
        summary["steps"].as_u64().unwrap(),
        summary["steps_planned"].as_u64().unwrap(),
    );
    assert!(ran < planned, "{ran} of {planned}");
    // Its rates are over the stepping that happened, by the plants' clocks, not null.
    assert_stepping_within_the_coordinators_wall(&summary["transport"]);
}

#[test]
fn a_coordinator_killed_by_sigkill_takes_its_nodes_and_the_next_run_removes_its_sockets() {
    let _serial = serial();
    let dir = temp_dir("sigkill");
    let lockstep = |out: &Path, seconds: &str| {
        let mut cmd = Command::new(binary("coordinator"));
        cmd.args(["run", paper_scenario().to_str().unwrap()])
            .args(["--mode", "lockstep", "--no-plots", "--set", seconds])
            .arg("--out")
            .arg(out)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        Guard::spawn(&mut cmd)
    };
    let mut run = lockstep(&dir.join("killed"), "time.duration_s=400");
    let deadline = Instant::now() + Duration::from_secs(60);
    let mcap = dir.join("killed/run.mcap");
    while std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0) < 200_000 {
        assert!(Instant::now() < deadline, "the run never got going");
        std::thread::sleep(Duration::from_millis(50));
    }
    let coordinator_pid = run.pid();
    let socket_dirs = run_socket_dirs(coordinator_pid);
    assert_eq!(socket_dirs.len(), 1, "{socket_dirs:?}");
    let needle = dir.join("killed").display().to_string();
    let nodes = processes_mentioning(&needle)
        .into_iter()
        .filter(|(_, c)| c.contains("-node "))
        .count();
    assert_eq!(
        nodes, 8,
        "node processes of the run before the coordinator is killed"
    );
    // SAFETY: killing the coordinator process this test spawned (not its group: the nodes must
    // go by themselves).
    unsafe {
        libc::kill(coordinator_pid as i32, libc::SIGKILL);
    }
    let out = run.wait_bounded(Duration::from_secs(30));
    assert!(!out.status.success());
    // Each node has PR_SET_PDEATHSIG = SIGKILL.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !processes_mentioning(&needle).is_empty() {
        assert!(
            Instant::now() < deadline,
            "nodes outlived their coordinator: {:?}",
            processes_mentioning(&needle)
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        socket_dirs[0].exists(),
        "nothing can remove a directory on SIGKILL"
    );
    let mut next = lockstep(&dir.join("next"), "time.duration_s=2");
    let out = next.wait_bounded(Duration::from_secs(120));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        !socket_dirs[0].exists(),
        "the next run left the killed run's {} behind",
        socket_dirs[0].display()
    );

    // The killed run's results, rebuilt from what its recording holds: every row but the last
    // is the in-process run's (the last one's command is held, its successor not recorded).
    let report = dir.join("report");
    let (ok, out, err) = coordinator(
        &[
            "report",
            mcap.to_str().unwrap(),
            "--json",
            "--no-plots",
            "--out",
            report.to_str().unwrap(),
        ],
        Duration::from_secs(120),
    );
    assert!(ok, "report of the killed run: {err}");
    let summary: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["complete"], false);
    let steps = summary["steps"].as_u64().unwrap();
    assert!(steps > 100 && steps < 40_000, "{steps} steps");
    assert!(
        summary["stop_reason"]
            .as_str()
            .unwrap()
            .contains("unfinished"),
        "{summary}"
    );
    let sim = temp_dir("sigkill-sim");
    let (ok, _, err) = coordinator(
        &[
            "simulate",
            paper_scenario().to_str().unwrap(),
            "--no-plots",
            "--out",
            sim.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(ok, "{err}");
    let rebuilt = std::fs::read_to_string(report.join("gitsmc.csv")).unwrap();
    let simulated = std::fs::read_to_string(sim.join("gitsmc.csv")).unwrap();
    let rows: Vec<&str> = rebuilt.lines().collect();
    assert_eq!(rows.len() as u64, steps + 2, "header and steps + 1 rows");
    for (k, (a, b)) in rows[..rows.len() - 1]
        .iter()
        .zip(simulated.lines())
        .enumerate()
    {
        assert_eq!(a, &b, "row {k}");
    }
}

#[test]
fn a_killed_plant_ends_the_run_naming_it_and_the_recording_stays_readable() {
    let _serial = serial();
    let dir = temp_dir("killplant");
    let mut cmd = Command::new(binary("coordinator"));
    cmd.args([
        "run",
        paper_scenario().to_str().unwrap(),
        "--mode",
        "lockstep",
        "--no-plots",
        "--out",
        dir.to_str().unwrap(),
    ])
    .stdin(Stdio::null())
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    let mut run = Guard::spawn(&mut cmd);
    let deadline = Instant::now() + Duration::from_secs(60);
    let mcap = dir.join("run.mcap");
    while std::fs::metadata(&mcap).map(|m| m.len()).unwrap_or(0) < 200_000 {
        assert!(Instant::now() < deadline, "the run never got going");
        std::thread::sleep(Duration::from_millis(50));
    }
    let needle = dir.join("nodes/plant-2.json").display().to_string();
    let victims: Vec<u32> = processes_mentioning(&needle)
        .into_iter()
        .filter(|(_, cmdline)| cmdline.contains("plant-node"))
        .map(|(pid, _)| pid)
        .collect();
    assert_eq!(
        victims.len(),
        1,
        "plant-2 not found exactly once: {victims:?}"
    );
    // SAFETY: killing the plant process this test's coordinator spawned.
    unsafe {
        libc::kill(victims[0] as i32, libc::SIGKILL);
    }
    let out = run.wait_bounded(Duration::from_secs(90));
    assert!(!out.status.success(), "a run that lost a plant must fail");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("plant-2"),
        "the failure must name the node: {stderr}"
    );
    let left = processes_mentioning(dir.to_str().unwrap());
    assert!(left.is_empty(), "processes left behind: {left:?}");
    let rec = coordinator::record::read_recording(&mcap).unwrap();
    assert!(
        rec.finished,
        "the coordinator finishes the recording on this path"
    );
    assert!(rec.topics.keys().any(|t| t.ends_with("area/2/meas")));
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gitsmc.summary.json")).unwrap())
            .unwrap();
    let plant2 = summary["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["name"] == "plant-2")
        .unwrap()
        .clone();
    assert_ne!(plant2["exit_status"], 0, "{plant2}");
}

#[test]
fn lockstep_with_twenty_percent_measurement_loss_counts_drops_and_reproduces() {
    let _serial = serial();
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    let loss = [
        "--set",
        "impairments.measurement.loss_probability=0.2",
        "--set",
        "impairments.measurement.seed=7",
    ];
    let run_dir = temp_dir("loss-run");
    let mut args = vec![
        "run",
        scenario,
        "--mode",
        "lockstep",
        "--json",
        "--no-plots",
    ];
    args.extend(["--out", run_dir.to_str().unwrap()]);
    args.extend(loss);
    let (ok, out, err) = coordinator(&args, Duration::from_secs(400));
    assert!(ok, "lossy lockstep run failed: {err}");
    let s: Value = serde_json::from_str(&out).unwrap();
    let m = &s["impairments"]["measurement"];
    let fraction = m["drop_fraction"].as_f64().unwrap();
    assert!((fraction - 0.2).abs() <= 0.03, "drop fraction {fraction}");
    // Every step's measurement of every area entered the channel once.
    assert_eq!(m["total"]["offered"].as_u64().unwrap(), 4 * 40_000, "{m}");
    let per_area = m["per_area"].as_array().unwrap();
    assert_eq!(per_area.len(), 4);
    assert!(per_area.iter().all(|d| d["dropped"].as_u64().unwrap() > 0));
    // The controllers reported the stale steps the loss caused.
    let stale: u64 = s["impairments"]["fallbacks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["controller_stale_steps"].as_u64().unwrap())
        .sum();
    assert_eq!(stale, m["total"]["dropped"].as_u64().unwrap());
    // The same seed gives the same result: in-process twice and distributed, byte for byte.
    let csv = std::fs::read(run_dir.join("gitsmc.csv")).unwrap();
    for tag in ["loss-sim-a", "loss-sim-b"] {
        let dir = temp_dir(tag);
        let mut args = vec!["simulate", scenario, "--json", "--no-plots"];
        args.extend(["--out", dir.to_str().unwrap()]);
        args.extend(loss);
        let (ok, out, err) = coordinator(&args, Duration::from_secs(60));
        assert!(ok, "{err}");
        let sim: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(sim["impairments"], s["impairments"]);
        assert!(std::fs::read(dir.join("gitsmc.csv")).unwrap() == csv);
    }
}

#[test]
fn lockstep_with_every_impairment_equals_simulate_counters_included() {
    let _serial = serial();
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    let sets = [
        "time.duration_s=60",
        "impairments.measurement.loss=gilbert-elliott",
        "impairments.measurement.ge_good_to_bad=0.05",
        "impairments.measurement.ge_bad_to_good=0.3",
        "impairments.command.delay_s=0.03",
        "impairments.command.jitter=normal",
        "impairments.command.jitter_s=0.02",
        "impairments.command.duplicate_probability=0.1",
        "impairments.command.reorder_probability=0.1",
        "impairments.frequency.delay_s=0.01",
        "impairments.area.3.command.loss_probability=0.3",
        "resilience.stale_policy=extrapolate",
        "resilience.freeze_integrators_when_stale=true",
        // Every lockstep node then steps inside its Zenoh callbacks, through the same channels.
        "runtime.record=\"blocks\"",
    ];
    let mut overrides = Vec::new();
    for s in sets {
        overrides.extend(["--set", s]);
    }
    let (csvs, summaries, dirs) =
        simulate_then_lockstep(scenario, "impaired", &overrides, "gitsmc.csv");
    let (sim, net) = (&summaries[0], &summaries[1]);
    assert!(
        csvs[0] == csvs[1],
        "the impaired lockstep run differs from simulate"
    );
    for ch in ["measurement", "command", "frequency"] {
        assert_eq!(
            sim["impairments"][ch]["total"], net["impairments"][ch]["total"],
            "{ch}"
        );
    }
    let cmd = &net["impairments"]["command"]["total"];
    for field in [
        "dropped",
        "duplicated",
        "delayed",
        "discarded_duplicate",
        "discarded_out_of_order",
    ] {
        assert!(cmd[field].as_u64().unwrap() > 0, "command {field}: {cmd}");
    }
    // Area 3 alone loses commands.
    let per_area = net["impairments"]["command"]["per_area"]
        .as_array()
        .unwrap();
    assert!(per_area[2]["dropped"].as_u64().unwrap() > 1000);
    assert_eq!(per_area[0]["dropped"].as_u64().unwrap(), 0);
    assert!(
        net["impairments"]["measurement"]["total"]["dropped"]
            .as_u64()
            .unwrap()
            > 0
    );
    assert!(indices(net).iter().all(|v| v.is_finite()));
    // `report` rebuilds every channel counter and fallback from the nodes' recorded status.
    assert_eq!(report_of(&dirs[1])["impairments"], net["impairments"]);
    assert_eq!(net["transport"]["dispatch"]["plants_in_callbacks"], true);
    assert_eq!(
        net["transport"]["dispatch"]["controllers_in_callbacks"],
        true
    );
}

/// `scenario` run by `simulate` and by a lockstep `run`, each with `set` and into its own
/// directory: (CSV `csv` of each, its JSON summary, its directory), simulate's first.
fn simulate_then_lockstep(
    scenario: &str,
    tag: &str,
    set: &[&str],
    csv: &str,
) -> (Vec<Vec<u8>>, Vec<Value>, Vec<TestDir>) {
    let (mut csvs, mut summaries, mut dirs) = (Vec::new(), Vec::new(), Vec::new());
    for mode in ["simulate", "lockstep"] {
        let dir = temp_dir(&format!("{tag}-{mode}"));
        let mut args = if mode == "simulate" {
            vec!["simulate", scenario]
        } else {
            vec!["run", scenario, "--mode", "lockstep"]
        };
        args.extend(["--json", "--no-plots", "--out", dir.to_str().unwrap()]);
        args.extend(set);
        let (ok, out, err) = coordinator(&args, Duration::from_secs(180));
        assert!(ok, "{mode}: {err}");
        let summary: Value = serde_json::from_str(&out).unwrap();
        // simulate prints one summary per controller it ran.
        summaries.push(summary.get(0).cloned().unwrap_or(summary));
        csvs.push(std::fs::read(dir.join(csv)).unwrap());
        dirs.push(dir);
    }
    (csvs, summaries, dirs)
}

/// `coordinator report` of the recording in `dir` (into `dir/report/`): its JSON summary.
fn report_of(dir: &Path) -> Value {
    let (ok, out, err) = coordinator(
        &[
            "report",
            dir.join("run.mcap").to_str().unwrap(),
            "--json",
            "--no-plots",
        ],
        Duration::from_secs(60),
    );
    assert!(ok, "{err}");
    serde_json::from_str(&out).unwrap()
}

/// A grid the scenario defines itself (six areas, seven tie lines, one a chord) runs as
/// thirteen processes, each plant subscribing to its own neighbours' shares, and gives the
/// in-process run's bits.
#[test]
fn a_six_area_grid_of_the_scenarios_own_runs_distributed_as_in_process() {
    let _serial = serial();
    let scenario = workspace().join("deploy/scenarios/six-area-ring.toml");
    let scenario = scenario.to_str().unwrap();
    let (csvs, summaries, dirs) = simulate_then_lockstep(
        scenario,
        "six",
        &["--set", "time.duration_s=40"],
        "gitsmc.csv",
    );
    assert!(
        csvs[0] == csvs[1],
        "the six-area lockstep run differs from simulate"
    );
    // `report` rebuilds the same results from the finished recording alone.
    let report = dirs[1].join("report");
    let rebuilt = report_of(&dirs[1]);
    assert!(std::fs::read(report.join("gitsmc.csv")).unwrap() == csvs[1]);
    assert_eq!(rebuilt["indices"], summaries[1]["indices"]);
    assert_eq!(rebuilt["complete"], true);
    assert_eq!(rebuilt["mode"], "lockstep");
    assert_eq!(rebuilt["tie_lines"], summaries[1]["tie_lines"]);
    let net = &summaries[1];
    assert_eq!(net["areas"].as_array().unwrap().len(), 6);
    let mut names: Vec<&str> = net["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["name"].as_str().unwrap())
        .collect();
    names.sort_unstable();
    let mut expected: Vec<String> = (1..=6)
        .flat_map(|i| [format!("controller-{i}"), format!("plant-{i}")])
        .collect();
    expected.sort_unstable();
    assert_eq!(names, expected);
    // The summary names the grid it ran, as the scenario gave it.
    let lines = net["tie_lines"].as_array().unwrap();
    assert_eq!(lines.len(), 7);
    assert_eq!(lines[6]["between"], serde_json::json!([1, 4]));
    assert_eq!(lines[6]["sync_coefficient_pu_per_rad"], 0.6);
    assert_eq!(summaries[0]["tie_lines"], net["tie_lines"]);
    assert_eq!(net["stable"], true);
}

/// A disturbance profile read from a CSV file reaches the plants in lockstep as it does the
/// in-process loop: the same CSV byte for byte (the clouds over area 2 begin at once).
#[test]
fn a_csv_disturbance_profile_runs_distributed_as_in_process() {
    let _serial = serial();
    let scenario = workspace().join("deploy/scenarios/paper-clouds.toml");
    let scenario = scenario.to_str().unwrap();
    let (csvs, _, _) = simulate_then_lockstep(
        scenario,
        "clouds",
        &["--set", "time.duration_s=30"],
        "gitsmc.csv",
    );
    let csvs: Vec<String> = csvs
        .into_iter()
        .map(|c| String::from_utf8(c).unwrap())
        .collect();
    assert!(
        csvs[0] == csvs[1],
        "the lockstep run with a profile differs from simulate"
    );
    // The profile is in the trace: area 2's PV input moves before any step of the paper's.
    let header: Vec<&str> = csvs[0].lines().next().unwrap().split(',').collect();
    let pv2 = header
        .iter()
        .position(|c| *c == "a2_pv_input_pu")
        .expect("a2_pv_input_pu column");
    let moved = csvs[0]
        .lines()
        .skip(1)
        .filter(|l| l.split(',').nth(pv2).unwrap().parse::<f64>().unwrap() < -0.1)
        .count();
    assert!(
        moved > 100,
        "{moved} steps of area 2's PV input below -0.1 pu"
    );
}

/// Areas on their own laws (`[controller.area.2] kind = "pi"`) run distributed as in-process:
/// each controller node is given its own area's resolved law and nothing of the others', the
/// lockstep CSV is simulate's byte for byte, and `report` rebuilds it from the recording.
#[test]
fn areas_on_different_laws_run_distributed_as_in_process() {
    let _serial = serial();
    let scenario = workspace().join("deploy/scenarios/paper-mixed.toml");
    let scenario = scenario.to_str().unwrap();
    let set = [
        "--set",
        "time.duration_s=30",
        "--set",
        "controller.area.3.gitsmc.eta1=2",
    ];
    let (csvs, summaries, dirs) = simulate_then_lockstep(scenario, "mixed", &set, "mixed.csv");
    assert!(
        csvs[0] == csvs[1],
        "the mixed lockstep run differs from simulate"
    );
    for s in &summaries {
        assert_eq!(s["controller"], "mixed");
        let laws: Vec<&str> = s["areas"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["controller"].as_str().unwrap())
            .collect();
        assert_eq!(laws, ["gitsmc", "pi", "gitsmc", "gitsmc"]);
    }
    for (area, kind, eta1) in [
        (1, "gitsmc", 1.0),
        (2, "pi", 1.0),
        (3, "gitsmc", 2.0),
        (4, "gitsmc", 1.0),
    ] {
        let path = dirs[1].join(format!("nodes/controller-{area}.json"));
        let node: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let law = &node["controller"];
        assert_eq!(law["kind"], kind, "controller-{area}");
        assert_eq!(law["gitsmc"]["eta1"], eta1, "controller-{area}");
        assert!(
            law.get("area").is_none(),
            "controller-{area} got tables: {law}"
        );
    }
    let rebuilt = report_of(&dirs[1]);
    assert!(std::fs::read(dirs[1].join("report/mixed.csv")).unwrap() == csvs[1]);
    assert_eq!(rebuilt["indices"], summaries[1]["indices"]);
    assert_eq!(rebuilt["areas"][1]["controller"], "pi");
}
