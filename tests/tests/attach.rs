//! `coordinator run --attach`: the coordinator spawns nothing and drives nodes started by hand
//! (here by the test) from the configuration files it writes; and `--external plant-<i>`, one
//! node started outside.

use std::net::TcpListener;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfc_tests::*;
use serde_json::Value;

fn json_file(path: &Path) -> Option<Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

#[test]
fn attached_nodes_started_by_hand_give_the_simulated_result() {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = temp_dir("attach");
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    let run_id = format!("attach{}", std::process::id());
    let mut coord = Guard::spawn(
        Command::new(binary("coordinator"))
            .args([
                "run",
                scenario,
                "--mode",
                "lockstep",
                "--attach",
                "--json",
                "--no-plots",
            ])
            .args(["--listen", &endpoint, "--run-id", &run_id])
            .args([
                "--set",
                "time.duration_s=30",
                "--out",
                dir.to_str().unwrap(),
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    // The configs are written before the coordinator waits for the nodes.
    let deadline = Instant::now() + Duration::from_secs(60);
    let configs: Vec<(String, &str, usize)> = (1..=4)
        .flat_map(|a| {
            [
                (format!("nodes/plant-{a}.json"), "plant-node", a),
                (format!("nodes/controller-{a}.json"), "controller-node", a),
            ]
        })
        .collect();
    while !configs
        .iter()
        .all(|(f, _, _)| json_file(&dir.join(f)).is_some())
    {
        assert!(Instant::now() < deadline, "node configs never appeared");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut nodes: Vec<Guard> = configs
        .iter()
        .map(|(file, bin, area)| {
            Guard::spawn(
                Command::new(binary(bin))
                    .args(["--area", &area.to_string()])
                    .args(["--config", dir.join(file).to_str().unwrap()])
                    .args(["--connect", &endpoint])
                    .stdin(Stdio::null())
                    .stdout(Stdio::null())
                    .stderr(Stdio::null()),
            )
        })
        .collect();
    let out = coord.wait_bounded(Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "attached run failed: {stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    // The default recording of a lockstep run: the plants' blocks, which hand-started plants
    // send because the configurations the coordinator wrote say so.
    let t = &summary["transport"];
    assert_eq!(
        (&t["record_setting"], &t["record"]),
        (&"auto".into(), &"blocks".into())
    );
    assert!(
        t["messages_per_channel"]["area/1/record"].as_u64().unwrap() > 0,
        "{t}"
    );
    for n in summary["nodes"].as_array().unwrap() {
        assert!(n["pid"].is_null(), "an attached run spawns nothing: {n}");
        assert_eq!(n["state"], "Finished", "{n}");
    }
    for node in &mut nodes {
        let status = node.wait_bounded(Duration::from_secs(30)).status;
        assert!(status.success(), "a hand-started node failed: {status}");
    }
    let sim_dir = temp_dir("attach-sim");
    let (ok, sim_out, err) = coordinator(
        &[
            "simulate",
            scenario,
            "--json",
            "--no-plots",
            "--set",
            "time.duration_s=30",
        ]
        .into_iter()
        .chain(["--out", sim_dir.to_str().unwrap()])
        .collect::<Vec<_>>(),
        Duration::from_secs(60),
    );
    assert!(ok, "{err}");
    assert!(
        std::fs::read(dir.join("gitsmc.csv")).unwrap()
            == std::fs::read(sim_dir.join("gitsmc.csv")).unwrap(),
        "attached lockstep differs from simulate"
    );
    let sim: Value = serde_json::from_str(&sim_out).unwrap();
    assert_eq!(summary["indices"], sim["indices"]);
}

/// A realtime run with plant 2 an outside process (here the project's own plant-node, started
/// by the test from the configuration the coordinator wrote): its controller answers on its
/// node thread, since nothing is known of how an outside plant drains its link, and every other
/// controller answers in its callback. The run completes either way.
#[test]
fn a_realtime_controller_of_an_outside_plant_answers_on_its_node_thread() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let dir = temp_dir("outside-plant");
    let scenario = paper_scenario();
    let run_id = format!("outside{}", std::process::id());
    let mut coord = Guard::spawn(
        Command::new(binary("coordinator"))
            .args(["run", scenario.to_str().unwrap()])
            .args([
                "--mode",
                "realtime",
                "--speed",
                "10",
                "--json",
                "--no-plots",
            ])
            .args(["--external", "plant-2", "--listen", &endpoint])
            .args(["--run-id", &run_id, "--set", "time.duration_s=20"])
            .args(["--out", dir.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let nodes = dir.join("nodes");
    let deadline = Instant::now() + Duration::from_secs(60);
    // Every config this test reads, whole (the coordinator writes them one after another).
    let read_by_this_test = [
        "plant-2.json",
        "controller-1.json",
        "controller-2.json",
        "controller-3.json",
        "controller-4.json",
    ];
    while !read_by_this_test
        .iter()
        .all(|f| json_file(&nodes.join(f)).is_some())
    {
        assert!(Instant::now() < deadline, "the node configs never appeared");
        std::thread::sleep(Duration::from_millis(20));
    }
    let controller = |a: usize| json_file(&nodes.join(format!("controller-{a}.json"))).unwrap();
    assert_eq!(controller(2)["realtime_in_callbacks"], false);
    for a in [1, 3, 4] {
        assert_eq!(
            controller(a)["realtime_in_callbacks"],
            true,
            "controller-{a}"
        );
    }
    let mut plant = Guard::spawn(
        Command::new(binary("plant-node"))
            .args(["--area", "2"])
            .args(["--config", nodes.join("plant-2.json").to_str().unwrap()])
            .args(["--connect", &endpoint])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let out = coord.wait_bounded(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "run with an outside plant failed: {stderr}"
    );
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = &summary["transport"]["dispatch"];
    assert_eq!(
        d["controllers_on_node_threads"],
        serde_json::json!(["controller-2"]),
        "{d}"
    );
    // The outside plant's commands reached it: it measured their latency.
    let plant_2 = summary["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["name"] == "plant-2")
        .expect("plant-2 in the summary");
    assert!(
        plant_2["counters"]["latency_p50_s"].as_f64().unwrap() > 0.0,
        "{plant_2}"
    );
    let status = plant.wait_bounded(Duration::from_secs(30)).status;
    assert!(status.success(), "the outside plant failed: {status}");
}

/// An outside node built from another wire format version: its statuses cannot be read, so it
/// would never count as ready. The coordinator says so, naming the node and both versions, a
/// few seconds after it first hears it, instead of at the ready timeout (600 s with an
/// outside node).
#[test]
fn an_outside_node_of_another_wire_version_is_refused_by_name() {
    use proto::{Header, MessageKind, NodeState, NodeStatus, Role};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use zenoh::Wait;

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let dir = temp_dir("foreign-version");
    let run_id = format!("foreign{}", std::process::id());
    let mut coord = Guard::spawn(
        Command::new(binary("coordinator"))
            .args(["run", paper_scenario().to_str().unwrap()])
            .args(["--mode", "lockstep", "--json", "--no-plots"])
            .args(["--external", "plant-2", "--listen", &endpoint])
            .args(["--run-id", &run_id, "--set", "time.duration_s=10"])
            .args(["--out", dir.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    // Plant 2 as an older build would announce itself: a `Ready` status whose leading version
    // (one varint byte) is the previous one.
    let older = proto::FORMAT_VERSION - 1;
    let session = transport::open_session(&transport::ZenohArgs {
        zenoh_config: None,
        connect: vec![endpoint.clone()],
        listen: vec![],
    })
    .expect("the test's session");
    let run = proto::keys::RunId::new(run_id.clone()).unwrap();
    let key = proto::keys::status(&run, Role::Plant, 2);
    let stop = Arc::new(AtomicBool::new(false));
    let announcer = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut seq = 0;
            while !stop.load(Ordering::Relaxed) {
                let status = NodeStatus {
                    header: Header::new(MessageKind::NodeStatus, Role::Plant, 2, seq, 0, 0.0),
                    state: NodeState::Ready,
                    counters: Default::default(),
                    process: Default::default(),
                };
                let mut payload = proto::encode(&status);
                assert_eq!(payload[0] as u16, proto::FORMAT_VERSION);
                payload[0] = older as u8;
                let _ = session.put(key.clone(), payload).wait();
                seq += 1;
                std::thread::sleep(Duration::from_millis(100));
            }
            transport::close_session(session);
        })
    };
    // Well before the 600 s an outside node is given to be ready (wait_bounded panics after).
    let out = coord.wait_bounded(Duration::from_secs(90));
    stop.store(true, Ordering::Relaxed);
    announcer.join().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a run with a foreign node went on");
    let expected = format!(
        "plant-2 speaks wire format version {older}, this coordinator version {}",
        proto::FORMAT_VERSION
    );
    assert!(stderr.contains(&expected), "{stderr}");
}
