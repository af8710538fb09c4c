//! Multi-host run (docs/deploy.md): `deploy/netns/run.sh` puts the router, the coordinator and
//! the plants and controllers (split over two hosts) in four network namespaces with their own
//! addresses on a private bridge; every link is mutual TLS with the deployment's access control,
//! and the router's address is the only shared configuration. The paper scenario (400 s,
//! lockstep) must give the indices of `coordinator simulate` to 1e-9 relative (in fact the same
//! bits). Skipped, with a message, where network namespaces cannot be made (not root, no `ip`).

use std::process::{Command, Stdio};
use std::time::Duration;

use lfc_tests::*;
use serde_json::Value;

/// Removes the namespaces of `prefix` however the test ends.
struct Namespaces(String);

impl Drop for Namespaces {
    fn drop(&mut self) {
        let _ = output_within(
            Command::new(workspace().join("deploy/netns/down.sh")).arg(&self.0),
            Duration::from_secs(60),
        );
    }
}

fn netns_permitted(probe: &str) -> Result<(), String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root".into());
    }
    let add = output_within(
        Command::new("ip").args(["netns", "add", probe]),
        Duration::from_secs(30),
    )
    .map_err(|e| format!("`ip` not runnable: {e}"))?;
    if !add.status.success() {
        return Err(format!(
            "`ip netns add` refused: {}",
            String::from_utf8_lossy(&add.stderr).trim()
        ));
    }
    let deleted = output_within(
        Command::new("ip").args(["netns", "del", probe]),
        Duration::from_secs(30),
    );
    if !deleted.as_ref().is_ok_and(|o| o.status.success()) {
        return Err(format!("`ip netns del {probe}` failed: {deleted:?}"));
    }
    Ok(())
}

#[test]
fn paper_scenario_across_namespaces_through_the_router_matches_simulate() {
    let id = std::process::id() % 100_000;
    let prefix = format!("lfcmh{id}");
    if let Err(why) = netns_permitted(&format!("{prefix}-probe")) {
        eprintln!("SKIPPED multihost test: network namespaces not available here ({why})");
        return;
    }
    let _cleanup = Namespaces(prefix.clone());
    let out = temp_dir("multihost");
    let subnet = format!("10.{}.{}", 200 + id % 50, (id / 50) % 250 + 1);
    let scenario = paper_scenario();
    let mut cmd = Command::new(workspace().join("deploy/netns/run.sh"));
    cmd.arg(&scenario)
        .env("BIN_DIR", bin_dir())
        .env("OUT", &out)
        .env("PREFIX", &prefix)
        .env("SUBNET", &subnet)
        .current_dir(workspace())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut g = Guard::spawn(&mut cmd);
    let run = g.wait_bounded(Duration::from_secs(400));
    let log = |name: &str| std::fs::read_to_string(out.join("logs").join(name)).unwrap_or_default();
    assert!(
        run.status.success(),
        "multi-host run failed: {}\n{}\ncoordinator log:\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr),
        log("coordinator.log")
    );
    let summary: Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let layout = log("layout.log");
    assert!(layout.contains(&format!("{prefix}-h1")) && layout.contains(&format!("{prefix}-h2")));

    let sim_dir = temp_dir("multihost-sim");
    let sim = simulate_json(&scenario, &[], &sim_dir);
    assert_indices_match_simulate(&summary, &sim, "multi-host");
    eprintln!(
        "multi-host paper run: {} control steps/s, {} s wall, indices {}",
        summary["transport"]["control_steps_per_s"],
        summary["transport"]["wall_s"],
        summary["indices"]
    );
    drop(g);
    // Nothing of the run is left: no namespace of ours.
    let left = output_within(
        Command::new("ip").args(["netns", "list"]),
        Duration::from_secs(30),
    )
    .unwrap();
    let left = String::from_utf8_lossy(&left.stdout);
    assert!(!left.contains(&prefix), "namespaces left behind: {left}");
}
