//! The systemd units of `deploy/systemd/` (docs/deploy.md), tested for what they would do:
//!
//! - `systemd-analyze verify` accepts every unit (templates as instances) with no warning once
//!   `/usr/local/bin` is the build's binaries: keys, values, specifiers, executables. Skipped,
//!   with a message, where `systemd-analyze` is missing (`.ci/run` installs it).
//! - A deployment run from the units' own `Environment=` and `ExecStart=` lines (specifiers
//!   and `${VAR}` expanded as systemd does, the listen addresses set to loopback the way the
//!   units' comments say a drop-in does, `/etc/lfc` and `/var/lib/lfc` moved under a temporary
//!   root) gives `coordinator simulate`'s indices, and every node exits by itself when the run
//!   ends, as `Restart=no` assumes. A flag renamed in a binary, or a path or variable the units
//!   get wrong, fails here instead of on the testbed.
//!
//! What systemd itself adds (`User=lfc`, `ProtectSystem`, `LimitRTPRIO`) is not exercised:
//! that needs a running systemd as PID 1, which test machines do not have.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use lfc_tests::*;
use serde_json::Value;

fn units_dir() -> PathBuf {
    workspace().join("deploy/systemd")
}

/// The `[Service]` lines of a unit this test runs: its environment and its command line.
struct Unit {
    name: String,
    environment: BTreeMap<String, String>,
    exec_start: String,
}

/// Reads a unit file the way systemd does for the keys used here: comments, continuation lines
/// ending in `\`, `Environment="K=V"` or `Environment=K=V`.
fn parse_unit(path: &Path) -> Unit {
    let text = std::fs::read_to_string(path).unwrap();
    let mut logical: Vec<String> = Vec::new();
    let mut pending = String::new();
    for raw in text.lines() {
        let line = raw.trim();
        if pending.is_empty() && (line.starts_with('#') || line.starts_with(';')) {
            continue;
        }
        if let Some(head) = line.strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
            continue;
        }
        pending.push_str(line);
        logical.push(std::mem::take(&mut pending));
    }
    let mut section = String::new();
    let mut environment = BTreeMap::new();
    let mut exec_start = None;
    for line in logical {
        if line.starts_with('[') {
            section = line;
            continue;
        }
        if section != "[Service]" {
            continue;
        }
        if let Some(value) = line.strip_prefix("Environment=") {
            let value = value.trim();
            let value = value
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .unwrap_or(value);
            let (k, v) = value
                .split_once('=')
                .unwrap_or_else(|| panic!("{}: Environment={value} has no '='", path.display()));
            environment.insert(k.to_string(), v.to_string());
        } else if let Some(value) = line.strip_prefix("ExecStart=") {
            exec_start = Some(value.trim().to_string());
        }
    }
    Unit {
        name: path.file_name().unwrap().to_string_lossy().into_owned(),
        exec_start: exec_start.unwrap_or_else(|| panic!("{}: no ExecStart=", path.display())),
        environment,
    }
}

/// Where a path of the units lives in this test: the build's binaries, or under `root`.
fn relocate(word: &str, root: &Path) -> String {
    if let Some(bin) = word.strip_prefix("/usr/local/bin/") {
        return binary(bin).to_string_lossy().into_owned();
    }
    for prefix in ["/etc/lfc", "/var/lib/lfc"] {
        if word == prefix || word.starts_with(&format!("{prefix}/")) {
            return root.join(&word[1..]).to_string_lossy().into_owned();
        }
    }
    assert!(
        !word.starts_with('/'),
        "a unit names {word}, a path this test does not know where to put"
    );
    word.to_string()
}

/// The command a unit starts: `%i` replaced by `instance`, `${VAR}` by the unit's environment
/// after `drop_in` (each `${VAR}` one word, as systemd does), paths relocated under `root`.
fn command_of(
    unit: &Unit,
    instance: Option<&str>,
    drop_in: &[(&str, &str)],
    root: &Path,
) -> Command {
    let mut environment = unit.environment.clone();
    for (k, v) in drop_in {
        environment.insert(k.to_string(), v.to_string());
    }
    let line = match instance {
        Some(i) => unit.exec_start.replace("%i", i),
        None => unit.exec_start.clone(),
    };
    assert!(
        !line.contains('%'),
        "{}: a specifier this test does not expand: {line}",
        unit.name
    );
    let words: Vec<String> = line
        .split_whitespace()
        .map(|w| {
            let w = match w.strip_prefix("${").and_then(|w| w.strip_suffix('}')) {
                Some(var) => environment
                    .get(var)
                    .unwrap_or_else(|| panic!("{}: ${{{var}}} is not set by the unit", unit.name))
                    .clone(),
                None => w.to_string(),
            };
            assert!(
                !w.contains('$'),
                "{}: unexpanded variable in {w}",
                unit.name
            );
            relocate(&w, root)
        })
        .collect();
    let mut cmd = Command::new(&words[0]);
    cmd.args(&words[1..]);
    // A service starts with systemd's environment, not its caller's: only PATH and what the
    // unit sets, so a variable the unit forgets is missing here too.
    cmd.env_clear().env(
        "PATH",
        "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
    );
    for (k, v) in &environment {
        cmd.env(k, relocate(v, root));
    }
    cmd.current_dir(root).stdin(Stdio::null());
    cmd
}

fn logged(mut cmd: Command, log: &Path) -> Guard {
    let f = std::fs::File::create(log).unwrap();
    cmd.stdout(Stdio::from(f.try_clone().unwrap()))
        .stderr(Stdio::from(f));
    Guard::spawn(&mut cmd)
}

/// The exit status of a child that has ended (it stays in the guard to be reaped).
fn exited(child: &mut Guard) -> Option<std::process::ExitStatus> {
    child.0.as_mut().unwrap().try_wait().unwrap()
}

#[test]
fn systemd_analyze_verify_accepts_every_unit() {
    if output_within(
        Command::new("systemd-analyze").arg("--version"),
        Duration::from_secs(30),
    )
    .is_err()
    {
        eprintln!("SKIPPED systemd unit verification: systemd-analyze is not installed");
        return;
    }
    let dir = temp_dir("systemd-verify");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(units_dir()).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !name.ends_with(".service") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        // The executables systemd checks for: the ones this build made.
        let text = text.replace("/usr/local/bin/", &format!("{}/", bin_dir().display()));
        std::fs::write(dir.join(&name), text).unwrap();
        // A template is verified through an instance (area 3), which resolves its specifiers.
        names.push(name.replace("@.service", "@3.service"));
    }
    names.sort();
    assert_eq!(
        names,
        [
            "lfc-controller@3.service",
            "lfc-coordinator.service",
            "lfc-plant@3.service",
            "lfc-router.service"
        ],
        "the units docs/deploy.md describes"
    );
    let out = output_within(
        Command::new("systemd-analyze")
            .arg("verify")
            .args(names.iter().map(|n| dir.join(n))),
        Duration::from_secs(120),
    )
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify (status {}):\n{stderr}",
        out.status
    );
}

#[test]
fn a_deployment_started_from_the_units_runs_the_scenario_and_its_nodes_exit_with_it() {
    let root = temp_dir("systemd-run");
    let etc = root.join("etc/lfc");
    let state = root.join("var/lib/lfc");
    let logs = root.join("logs");
    for d in [&etc, &state, &logs] {
        std::fs::create_dir_all(d).unwrap();
    }
    // The operator's scenario, /etc/lfc/scenario.toml: the paper's, 30 s of it.
    let paper = std::fs::read_to_string(paper_scenario()).unwrap();
    let short = paper.replace("duration_s = 400.0", "duration_s = 30.0");
    assert_ne!(short, paper, "paper.toml's duration line moved");
    let scenario = etc.join("scenario.toml");
    std::fs::write(&scenario, &short).unwrap();

    let port = free_port();
    let router_ep = format!("tls/127.0.0.1:{port}");
    let (ok, _, err) = coordinator(
        &[
            "deploy-config",
            scenario.to_str().unwrap(),
            "--out",
            etc.to_str().unwrap(),
            "--router",
            &router_ep,
            "--router-listen",
            &router_ep,
        ],
        Duration::from_secs(60),
    );
    assert!(ok, "deploy-config: {err}");
    // The node units read /etc/lfc/nodes/, which the coordinator writes into its output
    // directory at start: "point a shared directory at it".
    std::os::unix::fs::symlink(state.join("run/nodes"), etc.join("nodes")).unwrap();

    let unit = |name: &str| parse_unit(&units_dir().join(name));
    // The drop-ins the units' comments ask for on each host: this host's address.
    let loopback = [("LFC_LISTEN", "tls/127.0.0.1:0")];

    let router = unit("lfc-router.service");
    assert!(
        router.environment.contains_key("ZENOH_RUNTIME"),
        "the router unit sets the one-I/O-thread runtime TLS needs"
    );
    let mut router = logged(
        command_of(&router, None, &[], &root),
        &logs.join("router.log"),
    );
    assert!(
        wait_for(Duration::from_secs(30), || {
            std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
        }),
        "the router did not listen on {router_ep}"
    );
    let run_id = format!("units{}", std::process::id());
    let mut coordinator_unit = logged(
        command_of(
            &unit("lfc-coordinator.service"),
            None,
            &[loopback[0], ("LFC_RUN_ID", &run_id)],
            &root,
        ),
        &logs.join("coordinator.log"),
    );
    let nodes = etc.join("nodes");
    assert!(
        wait_for(Duration::from_secs(60), || {
            (1..=4).all(|a| nodes.join(format!("controller-{a}.json")).exists())
        }),
        "the coordinator wrote no node configurations: {}",
        std::fs::read_to_string(logs.join("coordinator.log")).unwrap_or_default()
    );
    let plant = unit("lfc-plant@.service");
    let controller = unit("lfc-controller@.service");
    let mut node_units = Vec::new();
    for area in ["1", "2", "3", "4"] {
        for (role, u) in [("plant", &plant), ("controller", &controller)] {
            // The unit instance (lfc-plant@1) and its log, logs/plant-1.log.
            let name = format!("{role}-{area}");
            let log = logs.join(format!("{name}.log"));
            let node = logged(command_of(u, Some(area), &loopback, &root), &log);
            node_units.push((name, node));
        }
    }

    let log = |name: &str| std::fs::read_to_string(logs.join(name)).unwrap_or_default();
    // A node that fails at start (a flag its unit gets wrong) would leave the coordinator
    // waiting for it for 600 s: fail with that node's log instead.
    let deadline = Instant::now() + Duration::from_secs(240);
    while exited(&mut coordinator_unit).is_none() {
        for (name, node) in &mut node_units {
            if let Some(status) = exited(node) {
                assert!(
                    status.success(),
                    "{name} ended with {status} during the run:\n{}",
                    log(&format!("{name}.log"))
                );
            }
        }
        assert!(
            Instant::now() < deadline,
            "the run did not end in 240 s:\n{}",
            log("coordinator.log")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let run = coordinator_unit.wait_bounded(Duration::from_secs(1));
    assert!(
        run.status.success(),
        "the coordinator unit's run failed ({}):\n{}",
        run.status,
        log("coordinator.log")
    );
    // One run per start: each node ends with the run, by itself and successfully.
    for (name, mut node) in node_units {
        let end = node.wait_bounded(Duration::from_secs(30));
        assert!(
            end.status.success(),
            "{name} ended with {}:\n{}",
            end.status,
            log(&format!("{name}.log"))
        );
    }
    let summary: Value = serde_json::from_slice(
        &std::fs::read(state.join("run/gitsmc.summary.json")).expect("the run's summary"),
    )
    .unwrap();
    assert_eq!(
        summary["transport"]["run_id"].as_str(),
        Some(run_id.as_str()),
        "the run the coordinator unit was told to run"
    );
    // Nodes the coordinator did not start report their class and cost themselves.
    for node in summary["nodes"].as_array().unwrap() {
        assert!(node["pid"].is_null(), "{node}");
        assert_eq!(node["scheduling"]["policy"], "normal", "{node}");
        assert!(
            node["process"]["peak_rss_mb"].as_f64().unwrap() > 1.0,
            "{node}"
        );
    }
    assert_eq!(summary["transport"]["cost"]["nodes_reporting"], 8);
    // Started by the units, not by the coordinator: no figures at exit.
    assert_eq!(summary["transport"]["cost"]["nodes_at_exit"], 0);

    let sim = simulate_json(&scenario, &[], &root.join("simulate"));
    assert_indices_match_simulate(&summary, &sim, "the units' run");

    // SAFETY: signalling a child this test started.
    unsafe {
        libc::kill(router.pid() as i32, libc::SIGTERM);
    }
    let end = router.wait_bounded(Duration::from_secs(30));
    assert!(
        end.status.success(),
        "lfc-router did not stop cleanly on SIGTERM ({}):\n{}",
        end.status,
        log("router.log")
    );
}
