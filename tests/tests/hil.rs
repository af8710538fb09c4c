//! Hardware-in-the-loop stand-in: a Python PI controller (tests/python/hil_pi_controller.py,
//! eclipse-zenoh from PyPI) replaces controller-node for area 1 of a lockstep run. The
//! coordinator spawns the other seven nodes and waits for the external one. The Python law does
//! the Rust law's floating-point operations in the same order, so the run must give the
//! in-process simulator's indices.

use std::fs::File;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfc_tests::*;
use serde_json::Value;

fn indices(v: &Value) -> [f64; 4] {
    let ix = &v["indices"];
    ["ITAE", "IAE", "ITSE", "ISE"].map(|k| ix[k].as_f64().expect(k))
}

fn read_lossy(path: &Path) -> String {
    std::fs::read(path)
        .map(|b| String::from_utf8_lossy(&b).into_owned())
        .unwrap_or_else(|e| format!("<{}: {e}>", path.display()))
}

/// The file exists and is complete JSON (the coordinator writes it non-atomically).
fn json_file(path: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

#[test]
fn python_pi_controller_replaces_controller_one_and_matches_simulate() {
    let python = match python_with(&["zenoh"]) {
        Ok(python) => python,
        Err(why) => {
            eprintln!("skipping: {why} (pip install eclipse-zenoh; .ci/run does)");
            return;
        }
    };
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    let duration = "time.duration_s=60";

    let sim_dir = temp_dir("hil-sim");
    let sim = simulate_json(
        Path::new(scenario),
        &["--controller", "pi", "--set", duration],
        &sim_dir,
    );

    let dir = temp_dir("hil");
    let out = dir.join("run");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let run_id = format!("hiltest{}", std::process::id());
    let coord_stdout = dir.join("coordinator.stdout");
    let coord_stderr = dir.join("coordinator.stderr");
    let py_log = dir.join("hil_pi_controller.log");

    let mut cmd = Command::new(binary("coordinator"));
    cmd.args([
        "run",
        scenario,
        "--mode",
        "lockstep",
        "--controller",
        "pi",
        "--external",
        "controller-1",
        "--listen",
        &endpoint,
        "--run-id",
        &run_id,
        "--json",
        "--no-plots",
        "--out",
        out.to_str().unwrap(),
        "--set",
        duration,
    ])
    .current_dir(workspace())
    .stdin(Stdio::null())
    .stdout(File::create(&coord_stdout).unwrap())
    .stderr(File::create(&coord_stderr).unwrap());
    let mut coord = Guard::spawn(&mut cmd);

    // The coordinator writes every node's config before it waits for the nodes.
    let config = out.join("nodes").join("controller-1.json");
    let deadline = Instant::now() + Duration::from_secs(60);
    while json_file(&config).is_none() {
        if let Some(status) = coord.0.as_mut().unwrap().try_wait().unwrap() {
            panic!(
                "coordinator exited ({status}) before writing {}:\n{}",
                config.display(),
                read_lossy(&coord_stderr)
            );
        }
        assert!(
            Instant::now() < deadline,
            "no {} after 60 s:\n{}",
            config.display(),
            read_lossy(&coord_stderr)
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    let log = File::create(&py_log).unwrap();
    let mut py = Command::new(&python);
    py.arg(workspace().join("tests/python/hil_pi_controller.py"))
        .args(["--area", "1", "--config"])
        .arg(&config)
        .args(["--connect", &endpoint])
        .current_dir(workspace())
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log);
    let mut python = Guard::spawn(&mut py);

    // Wait for the coordinator (bounded); fail fast if the Python node dies first.
    let limit = Duration::from_secs(180);
    let deadline = Instant::now() + limit;
    let coord_status = loop {
        if let Some(status) = coord.0.as_mut().unwrap().try_wait().unwrap() {
            break status;
        }
        if let Some(status) = python.0.as_mut().unwrap().try_wait().unwrap() {
            if !status.success() {
                panic!(
                    "the Python controller exited ({status}) during the run:\n{}\ncoordinator:\n{}",
                    read_lossy(&py_log),
                    read_lossy(&coord_stderr)
                );
            }
        }
        if Instant::now() > deadline {
            coord.kill();
            python.kill();
            panic!(
                "the HIL run did not finish within {limit:?}\nPython:\n{}\ncoordinator:\n{}",
                read_lossy(&py_log),
                read_lossy(&coord_stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    coord.kill(); // reaps (already exited)
    assert!(
        coord_status.success(),
        "coordinator run failed ({coord_status}):\n{}\nPython:\n{}",
        read_lossy(&coord_stderr),
        read_lossy(&py_log)
    );

    // After Stop the Python node exits by itself (5 s grace at most).
    let py_deadline = Instant::now() + Duration::from_secs(15);
    let py_status = loop {
        if let Some(status) = python.0.as_mut().unwrap().try_wait().unwrap() {
            break Some(status);
        }
        if Instant::now() > py_deadline {
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    python.kill();
    let py_text = read_lossy(&py_log);
    assert!(
        py_status.is_some_and(|s| s.success()),
        "Python controller did not exit cleanly after Stop ({py_status:?}):\n{py_text}"
    );

    let summary: Value = serde_json::from_str(&read_lossy(&coord_stdout))
        .unwrap_or_else(|e| panic!("coordinator --json output: {e}"));
    assert_eq!(summary["schema"], "lfc-summary/1");
    assert_eq!(summary["mode"], "lockstep");
    let nodes = summary["nodes"].as_array().expect("nodes");
    assert_eq!(nodes.len(), 8, "{nodes:?}");
    let external = nodes
        .iter()
        .find(|n| n["name"] == "controller-1")
        .expect("controller-1 in the node list");
    assert!(
        external["pid"].is_null() && external["cpu"].is_null(),
        "external node has a pid or a CPU: {external}"
    );
    assert_eq!(external["state"], "Finished", "{external}");
    // The Python client reports its own process (lfc_wire.ProcessReport, wire version 3): the
    // summary has its class and cost although the coordinator has no pid of it.
    assert_eq!(external["scheduling"]["policy"], "normal", "{external}");
    assert_eq!(external["process"]["scheduling"], "normal", "{external}");
    assert!(
        external["process"]["peak_rss_mb"].as_f64().unwrap() > 1.0
            && external["process"]["cpu_user_s"].as_f64().unwrap() > 0.0,
        "{external}"
    );
    assert!(external["process_at_exit"].is_null(), "{external}");
    for n in nodes.iter().filter(|n| n["name"] != "controller-1") {
        assert!(n["pid"].as_u64().is_some(), "spawned node without pid: {n}");
        assert_eq!(n["exit_status"], 0, "node did not exit cleanly: {n}");
        assert!(
            n["process_at_exit"]["peak_rss_mb"].as_f64().unwrap() > 1.0,
            "{n}"
        );
    }
    // Seven figures from the kernel at exit, the Python controller's from its own report.
    let cost = &summary["transport"]["cost"];
    assert_eq!(cost["nodes_reporting"], 8, "{cost}");
    assert_eq!(cost["nodes_at_exit"], 7, "{cost}");
    assert_eq!(summary["transport"]["decode_errors"], 0);

    let run = indices(&summary);
    let simulated = indices(&sim);
    println!("HIL lockstep indices {run:?}, simulate {simulated:?}");
    for (name, (a, b)) in ["ITAE", "IAE", "ITSE", "ISE"]
        .iter()
        .zip(run.iter().zip(simulated))
    {
        assert!(
            rel_diff(*a, b) <= 1e-9,
            "{name}: HIL run {a} vs simulate {b} (rel diff {:e})",
            rel_diff(*a, b)
        );
    }
    // Bit-identical commands give the simulator's time series, byte for byte.
    let sim_csv = std::fs::read(sim_dir.join("pi.csv")).expect("simulate's pi.csv");
    let run_csv = std::fs::read(out.join("pi.csv")).expect("the HIL run's pi.csv");
    assert!(
        sim_csv == run_csv,
        "pi.csv of the HIL run differs from simulate's (see {})",
        out.display()
    );
    println!("pi.csv identical to simulate's ({} bytes)", run_csv.len());
}
