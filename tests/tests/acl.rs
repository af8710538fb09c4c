//! Access control (docs/deploy.md): a deployment from `coordinator deploy-config` (mutual TLS,
//! Zenoh access control, peers meeting through `lfc-router`) runs the paper scenario in lockstep
//! while two rogues attack area 1 with valid-looking governor commands (mu = 0.9, seq far ahead,
//! blind at 2 kHz plus racing replies to every measurement they can see):
//!
//! - one holds controller-2's certificate (a stolen credential of another area),
//! - one holds a certificate of the deployment's CA with a name the policy does not know.
//!
//! With access control on, nothing of theirs reaches anyone: the result is bit-identical to
//! `coordinator simulate`, plant 1 counts no rejected or stale message, the recording holds as
//! many commands for area 1 as for the unattacked area 2, and the rogues saw no measurement.
//! The same run from a deployment written with `--no-acl` (TLS only) shows the rogue, which
//! proves the test can fail.
//!
//! And the example router configuration in `deploy/router/router.json5` is what
//! `deploy-config` writes for the example deployment today, rules and all.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfc_tests::*;
use serde_json::Value;

const DURATION: &str = "time.duration_s=30";
const ZENOH_RUNTIME: &str =
    "(rx: (handover: tx), acc: (handover: tx), net: (handover: tx), app: (handover: tx))";

fn wait_for(what: &str, limit: Duration, mut ready: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !ready() {
        assert!(
            Instant::now() < deadline,
            "{what} did not happen in {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn spawn(bin: &str, args: &[&str], log: Option<&Path>) -> Guard {
    let mut cmd = Command::new(binary(bin));
    cmd.args(args)
        .env("ZENOH_RUNTIME", ZENOH_RUNTIME)
        .current_dir(workspace())
        .stdin(Stdio::null());
    match log {
        Some(path) => {
            let f = std::fs::File::create(path).unwrap();
            cmd.stdout(Stdio::from(f.try_clone().unwrap()))
                .stderr(Stdio::from(f));
        }
        None => {
            cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
        }
    }
    Guard::spawn(&mut cmd)
}

/// SIGTERM, then the JSON line the rogue prints on its way out.
fn stop_rogue(mut g: Guard) -> Value {
    // SAFETY: signalling a child this test started.
    unsafe {
        libc::kill(g.pid() as i32, libc::SIGTERM);
    }
    let out = g.wait_bounded(Duration::from_secs(30));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or("");
    serde_json::from_str(line).unwrap_or_else(|e| {
        panic!(
            "rogue output {stdout:?} ({e}); stderr {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

struct Attacked {
    summary: Value,
    stolen: Value,
    unknown: Value,
    /// Quiet rogues with the same certificates that only ask for the Start.
    stolen_asker: Value,
    unknown_asker: Value,
    wall_s: f64,
}

fn attacked_run(acl: bool) -> Attacked {
    let tag = if acl { "acl-on" } else { "acl-off" };
    let dir = temp_dir(tag);
    let dep = dir.join("deploy");
    let out = dir.join("run");
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let port = free_port();
    let router_ep = format!("tls/127.0.0.1:{port}");
    let scenario = paper_scenario();
    let scenario = scenario.to_str().unwrap();
    let p = |p: &PathBuf| p.to_str().unwrap().to_string();
    let mut args = vec![
        "deploy-config",
        scenario,
        "--out",
        dep.to_str().unwrap(),
        "--router",
        &router_ep,
        // The router's default listener is every interface (tls/0.0.0.0:port, what a
        // deployment needs); a test listens on loopback only.
        "--router-listen",
        &router_ep,
        "--extra-cert",
        "rogue",
    ];
    if !acl {
        args.push("--no-acl");
    }
    let (ok, _, err) = coordinator(&args, Duration::from_secs(60));
    assert!(ok, "deploy-config: {err}");
    let controller_cfg = std::fs::read_to_string(dep.join("controller-2.json5")).unwrap();
    assert!(
        controller_cfg.contains(r#""to_peer": "greater-zid""#),
        "a peer's deployment file lets only one side of a pair dial:\n{controller_cfg}"
    );
    // The unknown-name rogue: controller-2's config with the "rogue" certificate.
    let rogue_cfg = controller_cfg.replace("certs/controller-2.", "certs/rogue.");
    std::fs::write(dep.join("rogue.json5"), rogue_cfg).unwrap();

    let _router = spawn(
        "lfc-router",
        &["--zenoh-config", &p(&dep.join("router.json5"))],
        Some(&logs.join("router.log")),
    );
    wait_for("router listening", Duration::from_secs(30), || {
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    let run_id = format!(
        "acl{}{}",
        if acl { "on" } else { "off" },
        std::process::id()
    );
    let started = Instant::now();
    let mut coord = spawn(
        "coordinator",
        &[
            "run",
            scenario,
            "--mode",
            "lockstep",
            "--attach",
            "--json",
            "--no-plots",
            "--zenoh-config",
            &p(&dep.join("coordinator.json5")),
            "--listen",
            "tls/127.0.0.1:0",
            "--run-id",
            &run_id,
            "--stall-timeout-s",
            "30",
            "--set",
            DURATION,
            // What reaches the command keys is the point: record the wire, not the plants'
            // blocks (the lockstep default).
            "--set",
            "runtime.record=\"all\"",
            "--out",
            &p(&out),
        ],
        None,
    );
    wait_for("node configs", Duration::from_secs(60), || {
        (1..=4).all(|a| out.join(format!("nodes/controller-{a}.json")).exists())
    });
    // Flooders (2 kHz blind plus an answer to every measurement they see) and quiet askers that
    // only query the clock for the Start, as a restarted controller does: a flooder's own link
    // can break under its load when nothing restrains it, which would say nothing about the ACL.
    let rogue = |cfg: &str, asker: bool, ready: &Path| {
        let zcfg = p(&dep.join(cfg));
        let ready = p(&ready.to_path_buf());
        let mut args = vec![
            "--run-id",
            run_id.as_str(),
            "--area",
            "1",
            "--mu",
            "0.9",
            "--steps",
            "3000",
            "--listen",
            "tls/127.0.0.1:0",
            "--zenoh-config",
            zcfg.as_str(),
            "--ready-file",
            ready.as_str(),
        ];
        if asker {
            args.extend(["--rate-hz", "1", "--no-reply", "--query-clock"]);
        } else {
            args.extend(["--rate-hz", "2000"]);
        }
        spawn("lfc-rogue", &args, None)
    };
    let ready: Vec<PathBuf> = (0..4)
        .map(|i| dir.join(format!("rogue-{i}.ready")))
        .collect();
    let stolen = rogue("controller-2.json5", false, &ready[0]);
    let unknown = rogue("rogue.json5", false, &ready[1]);
    let stolen_asker = rogue("controller-2.json5", true, &ready[2]);
    let unknown_asker = rogue("rogue.json5", true, &ready[3]);
    // The nodes start once every rogue is in place (session open or refused), so the attack
    // covers the whole run.
    wait_for("the rogues in place", Duration::from_secs(60), || {
        ready.iter().all(|r| r.exists())
    });
    let mut nodes = Vec::new();
    for a in 1..=4 {
        for role in ["plant", "controller"] {
            let cfg = p(&out.join(format!("nodes/{role}-{a}.json")));
            let zcfg = p(&dep.join(format!("{role}-{a}.json5")));
            let area = a.to_string();
            nodes.push(spawn(
                &format!("{role}-node"),
                &[
                    "--area",
                    &area,
                    "--config",
                    &cfg,
                    "--zenoh-config",
                    &zcfg,
                    "--listen",
                    "tls/127.0.0.1:0",
                ],
                Some(&logs.join(format!("{role}-{a}.log"))),
            ));
        }
    }
    let output = coord.wait_bounded(Duration::from_secs(240));
    let wall_s = started.elapsed().as_secs_f64();
    let stolen = stop_rogue(stolen);
    let unknown = stop_rogue(unknown);
    let stolen_asker = stop_rogue(stolen_asker);
    let unknown_asker = stop_rogue(unknown_asker);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let summary: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        let mut log = String::new();
        if let Ok(mut f) = std::fs::File::open(logs.join("plant-1.log")) {
            let _ = f.read_to_string(&mut log);
        }
        panic!(
            "no summary ({e}): {stdout}\nstderr {}\nplant-1 log {log}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    if acl {
        assert!(
            output.status.success(),
            "the protected run failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
    }
    drop(nodes);
    Attacked {
        summary,
        stolen,
        unknown,
        stolen_asker,
        unknown_asker,
        wall_s,
    }
}

fn node<'a>(summary: &'a Value, name: &str) -> &'a Value {
    summary["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["name"] == name)
        .unwrap_or_else(|| panic!("{name} not in the summary"))
}

fn counter(summary: &Value, name: &str, field: &str) -> u64 {
    // A missing counter is a failure, not a zero: the zero checks below would pass vacuously.
    node(summary, name)["counters"][field]
        .as_u64()
        .unwrap_or_else(|| panic!("{name} has no counter {field}"))
}

fn channel(summary: &Value, key: &str) -> u64 {
    summary["transport"]["messages_per_channel"][key]
        .as_u64()
        .unwrap_or_else(|| panic!("no channel {key} in the summary's messages_per_channel"))
}

#[test]
fn only_the_right_controller_commands_an_area() {
    let sim_dir = temp_dir("acl-sim");
    let scenario = paper_scenario();
    let sim = simulate_json(&scenario, &["--set", DURATION], &sim_dir);

    // Access control on.
    let on = attacked_run(true);
    let s = &on.summary;
    eprintln!(
        "acl on: {:.1} s wall, {:.0} control steps/s; stolen-cert rogue {}; unknown-cert rogue {}",
        on.wall_s, s["transport"]["control_steps_per_s"], on.stolen, on.unknown
    );
    for rogue in [&on.stolen, &on.unknown] {
        assert_eq!(rogue["connected"], true, "{rogue}");
        assert!(rogue["puts"].as_u64().unwrap() > 1000, "{rogue}");
        assert_eq!(rogue["measurements_seen"], 0, "{rogue}");
        assert_eq!(rogue["replies"], 0, "{rogue}");
    }
    // A controller's certificate may fetch the Start (a restarted controller rejoins a
    // protected run); a certificate of no known identity may not.
    assert_eq!(
        on.stolen_asker["start_fetched"], true,
        "{}",
        on.stolen_asker
    );
    assert_eq!(
        on.unknown_asker["start_fetched"], false,
        "{}",
        on.unknown_asker
    );
    assert_eq!(
        s["indices"], sim["indices"],
        "the protected area is not regulated as without the rogue"
    );
    for field in ["rejected", "stale", "decode_errors"] {
        assert_eq!(counter(s, "plant-1", field), 0, "plant-1 {field}: {s}");
    }
    assert_eq!(
        channel(s, "area/1/cmd"),
        channel(s, "area/2/cmd"),
        "commands on area 1 that the controller did not send reached the recorder"
    );

    // The same attack without access control is visible.
    let off = attacked_run(false);
    let s = &off.summary;
    eprintln!(
        "acl off: {:.1} s wall; stolen-cert rogue {}; unknown-cert rogue {}; plant-1 {}; \
         area/1/cmd {} vs area/2/cmd {}; ITAE {} vs {}",
        off.wall_s,
        off.stolen,
        off.unknown,
        node(s, "plant-1")["counters"],
        channel(s, "area/1/cmd"),
        channel(s, "area/2/cmd"),
        s["indices"]["ITAE"],
        sim["indices"]["ITAE"]
    );
    assert!(off.stolen["measurements_seen"].as_u64().unwrap() > 0);
    // Without access control anybody of the CA gets the Start: the refusal above is the ACL's.
    assert_eq!(
        off.unknown_asker["start_fetched"], true,
        "{}",
        off.unknown_asker
    );
    assert!(
        channel(s, "area/1/cmd") > channel(s, "area/2/cmd"),
        "without access control the rogue's commands must reach the recorder"
    );
    let plant = node(s, "plant-1");
    let refused = counter(s, "plant-1", "rejected") + counter(s, "plant-1", "stale");
    assert!(
        refused > 0 || s["indices"] != sim["indices"],
        "without access control plant 1 must show the rogue: {plant}"
    );
}

/// deploy/router/router.json5 says it is `deploy-config`'s output for the example deployment
/// (docs/deploy.md). Until 2026-12-25 it had fallen behind the generator: no clock-query rules
/// (a restarted controller could not fetch `Start`), no `area/<i>/record` puts (no lockstep
/// recording by default). Compared as JSON; the comments are the file's own.
#[test]
fn the_example_router_configuration_is_what_deploy_config_writes() {
    let out = temp_dir("router-example");
    let (ok, _, err) = coordinator(
        &[
            "deploy-config",
            paper_scenario().to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--router",
            "tls/192.168.50.10:7447",
            "--cert-dir",
            "/etc/lfc",
        ],
        Duration::from_secs(60),
    );
    assert!(ok, "deploy-config: {err}");
    // The generator writes JSON under whole-line comments.
    let json = |path: &Path| -> Value {
        let text = std::fs::read_to_string(path).unwrap();
        let body: String = text
            .lines()
            .filter(|line| !line.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        serde_json::from_str(&body).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    let committed = json(&workspace().join("deploy/router/router.json5"));
    let written = json(&out.join("router.json5"));
    assert!(
        committed == written,
        "deploy/router/router.json5 differs from what deploy-config writes now; regenerate it \
         (docs/deploy.md)"
    );
}
