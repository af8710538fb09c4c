//! Fault tests: a controller killed and restarted mid-run, malformed payloads on every key,
//! a stand-in controller that only ever sends NaN, infinite and out-of-range commands, and a
//! coordinator that falls far behind its data while its nodes finish and leave, a run ended by
//! SIGHUP (terminal closed), a sweep ended by Ctrl-C, and stdout closed under `simulate`.
//! Each asserts the counters, the fallback or what was written, and a readable recording
//! afterwards.

use std::process::{Command, Stdio};
use std::time::Duration;

use lfc_tests::{
    binary, file_contains, free_port, paper_scenario, processes_mentioning, temp_dir, wait_for,
    workspace, Guard, TestDir,
};
use serde_json::Value;

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

/// Starts `coordinator run` in real time with a known run id and listen port.
fn start_run(tag: &str, extra: &[&str]) -> (Guard, TestDir, String, u16) {
    start_run_in("realtime", tag, extra)
}

fn start_run_in(mode: &str, tag: &str, extra: &[&str]) -> (Guard, TestDir, String, u16) {
    let dir = temp_dir(tag);
    let run_id = format!("{tag}-{}", std::process::id());
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let mut cmd = Command::new(binary("coordinator"));
    cmd.current_dir(workspace())
        .args(["run", paper_scenario().to_str().unwrap(), "--mode", mode])
        .args([
            "--json",
            "--no-plots",
            "--run-id",
            &run_id,
            "--listen",
            &listen,
        ])
        .args(["--out", dir.to_str().unwrap()])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    (Guard::spawn(&mut cmd), dir, run_id, port)
}

fn summary(out: &std::process::Output) -> Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON summary ({e}); stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn node<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["name"] == name)
        .unwrap_or_else(|| panic!("no node {name} in {}", s["nodes"]))
}

fn csv_column(path: &std::path::Path, column: &str) -> Vec<f64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let c = header.iter().position(|h| *h == column).unwrap();
    lines
        .map(|l| l.split(',').nth(c).unwrap().parse().unwrap())
        .collect()
}

/// Once the run has started, SIGKILLs this run's controller-2 (other tests may run nodes of the
/// same name), waits for plant 2 to fall back, and starts the controller again with the same
/// command line (its log: `logs/controller-2.restarted.log`). Returns the plant's log and the
/// restarted controller.
fn kill_and_restart_controller_2(dir: &std::path::Path) -> (std::path::PathBuf, Guard) {
    let plant_log = dir.join("logs").join("plant-2.log");
    assert!(
        wait_for(Duration::from_secs(90), || file_contains(
            &plant_log,
            "Start steps"
        )),
        "the run did not start"
    );
    let config = dir.join("nodes").join("controller-2.json");
    let (pid, cmdline) = processes_mentioning(config.to_str().unwrap())
        .into_iter()
        .find(|(_, c)| c.contains("controller-node"))
        .expect("controller-2 is running");
    let args: Vec<String> = std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|raw| {
            raw.split(|b| *b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect()
        })
        .unwrap_or_else(|_| cmdline.split(' ').map(String::from).collect());
    // SAFETY: killing the controller process we just found.
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    assert!(
        wait_for(Duration::from_secs(60), || file_contains(
            &plant_log,
            "mu = 0 fallback"
        )),
        "plant-2 never fell back after its controller was killed"
    );
    let restarted_log =
        std::fs::File::create(dir.join("logs").join("controller-2.restarted.log")).unwrap();
    let restarted = Guard::spawn(
        Command::new(&args[0])
            .args(&args[1..])
            .stdin(Stdio::null())
            .stdout(Stdio::from(restarted_log.try_clone().unwrap()))
            .stderr(Stdio::from(restarted_log)),
    );
    (plant_log, restarted)
}

/// What the summary says of controller-2 (`lost`, `exited`, `joined` ...), and area 2's
/// fallback entry after checking that area 2 alone fell back, in one episode.
fn controller_2_events_and_its_one_fallback(s: &Value) -> (Vec<String>, Value) {
    let events = s["transport"]["node_events"].as_array().unwrap();
    let of_c2: Vec<String> = events
        .iter()
        .filter(|e| e["node"] == "controller-2")
        .map(|e| e["event"].as_str().unwrap().to_string())
        .collect();
    assert!(of_c2.iter().any(|e| e == "lost"), "{events:?}");
    let fallbacks = s["impairments"]["fallbacks"].as_array().unwrap();
    for (i, f) in fallbacks.iter().enumerate() {
        let steps = f["fallback_steps"].as_u64().unwrap();
        if i == 1 {
            assert!(steps > 0, "{f}");
            assert_eq!(f["episodes"].as_array().unwrap().len(), 1, "{f}");
        } else {
            assert_eq!(steps, 0, "area {} fell back: {f}", i + 1);
        }
    }
    // The summary names area 2 as out of the loop at the end exactly when its episode is open.
    let open = fallbacks[1]["episodes"][0]["end_s"].is_null();
    let expected: &[u64] = if open { &[2] } else { &[] };
    assert_eq!(
        s["areas_on_command_fallback_at_end"],
        serde_json::json!(expected),
        "{}",
        fallbacks[1]
    );
    (of_c2, fallbacks[1].clone())
}

/// Lockstep with `record = "blocks"`: plants step and controllers answer inside their Zenoh
/// callbacks. A controller killed mid-run leaves its plant stepping on the mu = 0 fallback (the
/// node thread sees the liveliness loss), and a restarted one rejoins through the Start
/// queryable and is answered in its callback again; the grid never stops.
#[test]
fn lockstep_in_callbacks_survives_a_killed_and_restarted_controller() {
    let _serial = serial();
    let (mut coordinator, dir, _run, _port) = start_run_in(
        "lockstep",
        "lockstep-restart",
        &[
            "--controller",
            "pi",
            "--set",
            "time.duration_s=1000",
            "--set",
            "runtime.record=\"blocks\"",
        ],
    );
    let (plant_log, mut restarted) = kill_and_restart_controller_2(&dir);
    let out = coordinator.wait_bounded(Duration::from_secs(300));
    let restarted = restarted.wait_bounded(Duration::from_secs(30));
    assert!(
        restarted.status.success(),
        "the restarted controller exited with {}",
        restarted.status
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out);
    let d = &s["transport"]["dispatch"];
    assert_eq!(d["plants_in_callbacks"], true, "{d}");
    assert_eq!(d["controllers_in_callbacks"], true, "{d}");
    let (of_c2, fallback) = controller_2_events_and_its_one_fallback(&s);
    eprintln!("controller-2 events: {of_c2:?}");
    // Whether the restarted controller was in time to end the episode depends on how fast the
    // grid ran meanwhile; if it joined, the episode ended.
    // No link stalled and was closed (a plant stepping in callbacks while its controller was
    // gone once blocked its I/O thread on the link to the restarted controller).
    assert!(!file_contains(&plant_log, "Closing transport"));
    if of_c2.iter().any(|e| e == "joined") {
        assert!(file_contains(&plant_log, "fallback ended"), "{fallback}");
        assert!(!fallback["episodes"][0]["end_s"].is_null(), "{fallback}");
    }
    // Every step was taken and recorded (in blocks), and the run is regulated at the end.
    let c = &node(&s, "plant-2")["counters"];
    assert_eq!(c["last_step"].as_u64(), Some(100_000), "{c}");
    assert_eq!(c["decode_errors"].as_u64(), Some(0), "{c}");
    let rec = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
    assert!(rec.finished);
    let meas = rec
        .topics
        .iter()
        .find(|(t, _)| t.ends_with("/area/2/meas"))
        .map(|(_, n)| *n);
    assert_eq!(meas, Some(100_001), "{:?}", rec.topics);
    let df = csv_column(&dir.join("pi.csv"), "a2_frequency_pu");
    assert!(
        df.last().unwrap().abs() < 5e-3,
        "area 2 df at the end {}",
        df.last().unwrap()
    );
}

#[test]
fn a_killed_controller_is_replaced_by_the_fallback_and_a_restarted_one_rejoins_bumplessly() {
    let _serial = serial();
    let (mut coordinator, dir, _run, _port) = start_run(
        "restart",
        &[
            "--controller",
            "pi",
            "--speed",
            "4",
            "--set",
            "time.duration_s=100",
        ],
    );
    let (plant_log, mut restarted) = kill_and_restart_controller_2(&dir);
    assert!(
        wait_for(Duration::from_secs(60), || file_contains(
            &plant_log,
            "fallback ended"
        )),
        "plant-2 never left the fallback after the controller restarted"
    );
    let out = coordinator.wait_bounded(Duration::from_secs(180));
    let restarted = restarted.wait_bounded(Duration::from_secs(30));
    assert!(
        restarted.status.success(),
        "the restarted controller exited with {}",
        restarted.status
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out);

    // The coordinator saw the controller go and come back; the run went on. Exactly area 2
    // fell back, in one episode that ended.
    let (of_c2, fallback) = controller_2_events_and_its_one_fallback(&s);
    assert!(of_c2.iter().any(|e| e == "joined"), "{of_c2:?}");
    let episode = &fallback["episodes"][0];
    assert!(episode["end_s"].as_f64().unwrap() > episode["start_s"].as_f64().unwrap());
    assert_eq!(
        node(&s, "plant-2")["counters"]["fallbacks"]
            .as_u64()
            .unwrap(),
        fallback["fallback_steps"].as_u64().unwrap()
    );

    // Bumpless: the first command after the fallback continues from mu = 0.
    let mu = csv_column(&dir.join("pi.csv"), "a2_command_pu");
    let end = (episode["end_s"].as_f64().unwrap() / 0.01).round() as usize;
    assert!(mu[end - 1] == 0.0, "mu before the rejoin {}", mu[end - 1]);
    // The law was aligned (first command = the applied 0) at the step it joined; the plant
    // applies its answers a few steps later in real time. So the first applied command may
    // differ from 0 by the law's own change over those steps, never by a jump.
    let log = std::fs::read_to_string(dir.join("logs").join("controller-2.restarted.log")).unwrap();
    let joined: usize = log
        .split("joined the run at step ")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|n| n.trim().parse().ok())
        .expect("the restarted controller logs the step it joined at");
    assert!(joined <= end, "joined at {joined}, applied from {end}");
    let rate = (1..=5)
        .map(|j| (mu[end + j] - mu[end + j - 1]).abs())
        .fold(0.0, f64::max);
    let allowed = 2.0 * rate * (end - joined + 1) as f64 + 1e-4;
    assert!(
        mu[end].abs() <= allowed,
        "bump at the rejoin: {} (joined at {joined}, applied from {end}, law rate {rate:.2e}/step)",
        mu[end]
    );
    // The area is regulated again at the end.
    let df = csv_column(&dir.join("pi.csv"), "a2_frequency_pu");
    assert!(df.iter().all(|v| v.is_finite()));
    assert!(
        df.last().unwrap().abs() < 5e-3,
        "area 2 df at the end {}",
        df.last().unwrap()
    );

    let rec = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
    assert!(rec.finished && rec.messages > 10_000);
}

#[test]
fn malformed_payloads_on_every_key_and_invalid_commands_are_counted_never_applied() {
    let _serial = serial();
    // Controller 1 is the injector posing as it (only NaN / inf / out-of-range commands); every
    // key of the run also receives garbage, other versions, truncations and NaN values.
    let (mut coordinator, dir, run_id, port) = start_run(
        "inject",
        &[
            "--speed",
            "5",
            "--set",
            "time.duration_s=40",
            "--external",
            "controller-1",
            // A deployment's bound: the stand-in's -50 pu must be refused by it.
            "--set",
            "resilience.command_bound_pu=2",
        ],
    );
    let connect = format!("tcp/127.0.0.1:{port}");
    let mut injector = Guard::spawn(
        Command::new(binary("lfc-inject"))
            .args([
                "--run-id",
                &run_id,
                "--connect",
                &connect,
                "--rate-hz",
                "400",
            ])
            .args(["--duration-s", "120", "--pose-as-controller", "1"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null()),
    );
    let out = coordinator.wait_bounded(Duration::from_secs(180));
    // SAFETY: stopping the injector we started; it prints its counts on SIGTERM.
    unsafe {
        libc::kill(injector.pid() as i32, libc::SIGTERM);
    }
    let inj = injector.wait_bounded(Duration::from_secs(20));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out);
    let inj: Value = serde_json::from_str(String::from_utf8_lossy(&inj.stdout).trim()).unwrap();
    assert!(inj["puts"].as_u64().unwrap() > 1000, "{inj}");
    assert!(inj["invalid_answers"].as_u64().unwrap() > 100, "{inj}");

    // Every receiving node counted malformed input and none of it stopped it.
    for area in 1..=4 {
        let p = &node(&s, &format!("plant-{area}"))["counters"];
        assert!(
            p["decode_errors"].as_u64().unwrap() > 0,
            "plant-{area}: {p}"
        );
        assert!(p["rejected"].as_u64().unwrap() > 0, "plant-{area}: {p}");
        if area > 1 {
            let c = &node(&s, &format!("controller-{area}"))["counters"];
            assert!(
                c["decode_errors"].as_u64().unwrap() > 0,
                "controller-{area}: {c}"
            );
        }
    }
    // Area 1 never applied one of the invalid commands: it fell back after the timeout and
    // stayed there; the other areas kept regulating.
    let fallbacks = s["impairments"]["fallbacks"].as_array().unwrap();
    let f1 = &fallbacks[0];
    let episodes = f1["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 1, "{f1}");
    assert!(episodes[0]["start_s"].as_f64().unwrap() <= 0.6, "{f1}");
    assert!(episodes[0]["end_s"].is_null(), "{f1}");
    for f in &fallbacks[1..] {
        assert_eq!(f["fallback_steps"].as_u64().unwrap(), 0, "{f}");
    }
    let name = s["controller"].as_str().unwrap();
    let csv = dir.join(format!("{name}.csv"));
    let mu1 = csv_column(&csv, "a1_command_pu");
    assert!(mu1.iter().all(|v| *v == 0.0), "area 1 applied a command");
    for area in 1..=4 {
        let df = csv_column(&csv, &format!("a{area}_frequency_pu"));
        assert!(
            df.iter().all(|v| v.is_finite() && v.abs() < 0.1),
            "area {area}"
        );
    }
    let rec = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
    assert!(rec.finished, "recording not finished");
    assert!(rec.topics.keys().any(|t| t.ends_with("area/1/cmd")));
    // Forged recording blocks are kept as undecodable, never taken into the trace.
    assert!(
        rec.topics
            .keys()
            .any(|t| t.ends_with("area/2/record/_undecodable")),
        "{:?}",
        rec.topics.keys().collect::<Vec<_>>()
    );
}

/// A coordinator far behind its data: stopped (SIGSTOP) longer than the nodes wait for `Stop`
/// after they finish, it finds on waking that every node has exited, with their `Finished`
/// statuses still queued behind their last record blocks. It judges a departure only once it
/// has read what the node sent before leaving (coordinator/src/departures.rs), so the run
/// completes with every step recorded. Before, it ended such a run with "plant-1 disappeared
/// (liveliness lost)": seen on CI on 2026-12-24, a realtime run at speed 20 recording every
/// message on a slow host, its coordinator 5 s behind.
#[test]
fn a_coordinator_far_behind_its_data_completes_a_run_whose_nodes_finished_and_left() {
    let _serial = serial();
    let (mut coordinator, dir, _run, _port) = start_run(
        "behind",
        &[
            "--speed",
            "20",
            "--set",
            "time.duration_s=5",
            "--set",
            "runtime.record=\"blocks\"",
        ],
    );
    let plant_log = dir.join("logs").join("plant-1.log");
    // Every node, not only plant-1: stopped while its Start is still going out, the
    // coordinator leaves the nodes it has not reached to fetch the Start by a query it cannot
    // answer (CI, 2026-12-24 14:19: controllers 1 and 2 got it 300 ms late, after the run).
    let log_dir = dir.join("logs");
    let mut logs = Vec::new();
    for role in ["plant", "controller"] {
        for i in 1..=4 {
            logs.push(log_dir.join(format!("{role}-{i}.log")));
        }
    }
    assert!(
        wait_for(Duration::from_secs(90), || logs
            .iter()
            .all(|log| file_contains(log, "Start steps"))),
        "the run did not start on every node"
    );
    let pid = coordinator.pid();
    // SAFETY: stopping and continuing the coordinator this test started.
    unsafe {
        libc::kill(pid as i32, libc::SIGSTOP);
    }
    // The 500 steps take a quarter of a second of wall time; then each node waits its grace
    // period (FINISH_GRACE, 5 s) for a Stop that cannot come and exits. The run is short enough
    // for what the plants send the stopped coordinator (four record blocks each) to wait in
    // the sockets without blocking them, and the nodes leave before Zenoh's lease (10 s) would
    // close their links to it and drop what is queued. A node's config path is on its command
    // line; an exited node, a zombie until the coordinator reaps it, has none.
    let nodes = dir.join("nodes");
    let left = wait_for(Duration::from_secs(60), || {
        processes_mentioning(nodes.to_str().unwrap()).is_empty()
    });
    // SAFETY: as above.
    unsafe {
        libc::kill(pid as i32, libc::SIGCONT);
    }
    assert!(
        left,
        "the nodes did not exit while the coordinator was stopped"
    );
    // They left because no Stop came (the coordinator was stopped in time), not on a Stop.
    assert!(
        file_contains(&plant_log, "no Stop within"),
        "plant-1 did not wait out its grace period: the coordinator was stopped too late"
    );
    let out = coordinator.wait_bounded(Duration::from_secs(120));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary(&out);
    assert_eq!(s["steps"], 500, "{}", s["steps"]);
    assert_eq!(s["stable"], true, "{}", s["areas"]);
    for name in [
        "plant-1",
        "plant-2",
        "plant-3",
        "plant-4",
        "controller-1",
        "controller-2",
        "controller-3",
        "controller-4",
    ] {
        assert_eq!(node(&s, name)["state"], "Finished", "{name}");
    }
    // Nobody was lost: every departure came after its node's Finished.
    assert_eq!(
        s["transport"]["node_events"],
        serde_json::json!([]),
        "{}",
        s["transport"]["node_events"]
    );
    let rec = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
    assert!(rec.finished);
    let c = &node(&s, "plant-4")["counters"];
    assert_eq!(c["last_step"].as_u64(), Some(500), "{c}");
}

/// A terminal that closes sends SIGHUP: the run ends as on SIGTERM, with the summary written
/// and the recording finished (footer and summary section), not killed with nothing flushed.
#[test]
fn sighup_ends_a_run_with_its_summary_written_and_its_recording_finished() {
    let _serial = serial();
    // Long enough (400,000 lockstep steps) that the signal lands mid-run.
    let (mut coordinator, dir, _run, _port) =
        start_run_in("lockstep", "sighup", &["--set", "time.duration_s=4000"]);
    let plant_log = dir.join("logs").join("plant-1.log");
    assert!(
        wait_for(Duration::from_secs(90), || file_contains(
            &plant_log,
            "Start steps"
        )),
        "the run did not start"
    );
    // SAFETY: signalling the coordinator this test started.
    unsafe {
        libc::kill(coordinator.pid() as i32, libc::SIGHUP);
    }
    let out = coordinator.wait_bounded(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a hung-up run must not report success"
    );
    assert!(
        stderr.contains("interrupted; partial results written to"),
        "{stderr}"
    );
    let s = summary(&out);
    // `steps` is the plan; `duration_s` what was run.
    let ran = s["duration_s"].as_f64().unwrap();
    assert!(ran < 4000.0, "the run was not cut short: {ran} s");
    assert!(dir.join("gitsmc.summary.json").exists(), "no summary file");
    let rec = coordinator::record::read_recording(dir.join("run.mcap")).unwrap();
    assert!(rec.finished, "run.mcap has no footer: {:?}", rec.read_error);
    assert!(rec.messages > 0);
}

/// CPU seconds (user + system) the process `pid` has used so far.
fn cpu_seconds(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the command name (which may hold spaces), from field 3 on: utime and stime
    // are fields 14 and 15.
    let rest = &stat[stat.rfind(')').map_or(0, |i| i + 1)..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap_or(0.0) + f[12].parse::<f64>().unwrap_or(0.0);
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// Ctrl-C on a sweep keeps the cells that finished: sweep.json/csv/md are written, marked
/// partial with the count done and planned, and the command fails saying so.
#[test]
fn sigint_on_a_sweep_writes_the_cells_that_finished_marked_partial() {
    let dir = temp_dir("sweep-sigint");
    // 2 x 501 cells of 0.3 s on one job: minutes, far more than the test waits.
    let mut cmd = Command::new(binary("coordinator"));
    cmd.current_dir(workspace())
        .args(["sweep", paper_scenario().to_str().unwrap()])
        .args(["--delay", "0:5:0.01", "--jobs", "1", "--out"])
        .arg(dir.as_os_str())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut sweep = Guard::spawn(&mut cmd);
    // A cell once started always finishes, and the process spends CPU time on cells only
    // (loading the scenario takes milliseconds): a second of it means at least one cell will
    // be in the result.
    let pid = sweep.pid();
    assert!(
        wait_for(Duration::from_secs(120), || cpu_seconds(pid) > 1.0),
        "the sweep never got going"
    );
    // SAFETY: signalling the coordinator this test started.
    unsafe {
        libc::kill(pid as i32, libc::SIGINT);
    }
    let out = sweep.wait_bounded(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "an interrupted sweep must not report success"
    );
    assert!(
        stderr.contains(&format!(
            "interrupted; partial results written to {}",
            dir.display()
        )),
        "{stderr}"
    );
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(json["complete"], false);
    let done = json["cells_done"].as_u64().unwrap();
    let planned = json["cells_planned"].as_u64().unwrap();
    assert_eq!(planned, 2 * 501);
    assert!(0 < done && done < planned, "{done} of {planned}");
    assert_eq!(json["cells"].as_array().unwrap().len() as u64, done);
    assert!(
        stderr.contains(&format!("{done} of {planned} cells ran")),
        "{stderr}"
    );
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64, 1 + done);
    assert!(file_contains(&dir.join("sweep.md"), "not run"));
    // The table of what finished is printed too.
    assert!(String::from_utf8_lossy(&out.stdout).contains("not run"));
}

/// `coordinator simulate ... | head -1`: a reader that leaves early is no panic (exit 101);
/// the results are written and the command ends as it would have.
#[test]
fn simulate_with_its_stdout_closed_early_neither_panics_nor_fails() {
    let dir = temp_dir("closed-stdout");
    let mut cmd = Command::new(binary("coordinator"));
    cmd.current_dir(workspace())
        .args(["simulate", paper_scenario().to_str().unwrap(), "--no-plots"])
        .args(["--set", "time.duration_s=40", "--out"])
        .arg(dir.as_os_str())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut g = Guard::spawn(&mut cmd);
    // Closing the read end before the simulation ends: every print finds the pipe closed.
    drop(g.0.as_mut().unwrap().stdout.take());
    let out = g.wait_bounded(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(dir.join("gitsmc.summary.json").exists());
}
