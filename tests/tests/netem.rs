//! Real network impairment (deploy/netem/): a realtime paper run across three network
//! namespaces (coordinator, plants, controllers; plant <-> controller traffic on its own veth
//! pair) with a real packet loss on the controller -> plant direction, made by nftables
//! (`numgen random mod 100 < P drop`). Over Zenoh's UDP transport the loss shows up as commands
//! the plants never received, at about the configured rate; over TCP nothing is lost on the wire
//! but the retransmissions show up in the measurement-to-command latency, against an unimpaired
//! run of the same transport in the same test.
//!
//! Needs root (network namespaces) and nft; skips with a message otherwise. Every run's
//! namespaces (and with them their nft tables) are removed by a drop guard, also on failure.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use lfc_tests::{binary, output_within, paper_scenario, temp_dir, workspace, Guard, TestDir};
use serde_json::Value;

/// The configured loss, controller -> plant, in percent.
const LOSS_PERCENT: u64 = 10;
/// A short realtime run: 30 simulated seconds at 4x, 3000 steps, about 8 s of wall time.
const RUN_ARGS: [&str; 4] = ["--speed", "4", "--set", "time.duration_s=30"];

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
static RUNS: AtomicUsize = AtomicUsize::new(0);

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

fn netem_dir() -> PathBuf {
    workspace().join("deploy/netem")
}

/// Why this machine cannot run the test, if it cannot.
fn unsupported() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("not root: network namespaces need root".into());
    }
    let ok = |cmd: &mut Command| {
        output_within(cmd, Duration::from_secs(30)).is_ok_and(|o| o.status.success())
    };
    if !ok(Command::new("ip").arg("-V")) {
        return Some("`ip` (iproute2) is missing".into());
    }
    if !ok(Command::new("nft").arg("--version")) {
        return Some("nft is missing (apt-get install -y nftables)".into());
    }
    let probe = format!(
        "lfcnetemprobe{}x{}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed)
    );
    if !ok(Command::new("ip").args(["netns", "add", &probe])) {
        return Some("`ip netns add` is not permitted here".into());
    }
    if !ok(Command::new("ip").args(["netns", "del", &probe])) {
        return Some(format!(
            "`ip netns del {probe}` failed (the probe may be left behind)"
        ));
    }
    None
}

macro_rules! skip_unless_supported {
    () => {
        if let Some(why) = unsupported() {
            println!("SKIPPED (real network impairment needs namespaces and nft): {why}");
            eprintln!("SKIPPED (real network impairment needs namespaces and nft): {why}");
            return;
        }
    };
}

/// The namespaces of one run, removed (with everything in them) when dropped.
struct Testbed {
    prefix: String,
}

impl Testbed {
    fn new(transport: &str) -> Testbed {
        let n = RUNS.fetch_add(1, Ordering::Relaxed);
        Testbed {
            prefix: format!("lfcnt{}{transport}{n}", std::process::id()),
        }
    }

    fn namespaces_left(&self) -> Vec<String> {
        ["co", "pl", "ct"]
            .iter()
            .map(|h| format!("{}-{h}", self.prefix))
            .filter(|ns| Path::new("/run/netns").join(ns).exists())
            .collect()
    }
}

impl Drop for Testbed {
    fn drop(&mut self) {
        let _ = output_within(
            Command::new(netem_dir().join("down.sh")).arg(&self.prefix),
            Duration::from_secs(60),
        );
    }
}

struct RunResult {
    summary: Value,
    dir: TestDir,
    /// nft counters where the controller -> plant loss is applied: (seen, dropped) packets.
    nft: Option<(u64, u64)>,
}

/// deploy/netem/run.sh over `transport` with `loss` % controller -> plant (None: unimpaired).
fn run(transport: &str, loss: Option<u64>) -> RunResult {
    // The binaries the script runs must exist (and be this build's).
    let bin = binary("coordinator");
    binary("plant-node");
    binary("controller-node");
    let bed = Testbed::new(transport);
    let dir = temp_dir(&format!("netem-{transport}"));
    let mut cmd = Command::new(netem_dir().join("run.sh"));
    cmd.current_dir(workspace())
        .arg(paper_scenario())
        .arg("--")
        .args(RUN_ARGS)
        .env("BIN_DIR", bin.parent().unwrap())
        .env("OUT", &dir)
        .env("PREFIX", &bed.prefix)
        .env("TRANSPORT", transport)
        .env_remove("LOSS_BACK")
        .env_remove("DELAY_MS")
        .env_remove("JITTER_MS")
        .env_remove("IMPAIR_AT")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    match loss {
        Some(p) => cmd.env("LOSS", p.to_string()),
        None => cmd.env_remove("LOSS"),
    };
    let mut script = Guard::spawn(&mut cmd);
    // Startup (at most a minute in the nodes' own timeout) + 8 s of run + teardown.
    let out = script.wait_bounded(Duration::from_secs(240));
    let logs = std::fs::read_to_string(dir.join("logs/coordinator.log")).unwrap_or_default();
    assert!(
        out.status.success(),
        "netem run ({transport}, loss {loss:?}) failed: {}\n{}\ncoordinator log:\n{logs}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // run.sh removes its namespaces itself; the guard would otherwise.
    let left = bed.namespaces_left();
    drop(bed);
    assert!(left.is_empty(), "run.sh left namespaces behind: {left:?}");
    let summary: Value = serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap())
        .unwrap_or_else(|e| panic!("no JSON summary in {}: {e}", dir.display()));
    let nft = nft_counters(&dir.join("logs/nft-pl.json"));
    RunResult { summary, dir, nft }
}

/// (seen, dropped) of the rules commented "seen" and "dropped" in `nft -j list ruleset` output.
fn nft_counters(path: &Path) -> Option<(u64, u64)> {
    let v: Value = serde_json::from_slice(&std::fs::read(path).ok()?).ok()?;
    let mut seen = None;
    let mut dropped = None;
    for item in v["nftables"].as_array()? {
        let rule = &item["rule"];
        let packets = rule["expr"]
            .as_array()
            .into_iter()
            .flatten()
            .find_map(|e| e["counter"]["packets"].as_u64());
        match rule["comment"].as_str() {
            Some("seen") => seen = packets,
            Some("dropped") => dropped = packets,
            _ => {}
        }
    }
    Some((seen?, dropped?))
}

fn node<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["name"] == name)
        .unwrap_or_else(|| panic!("no node {name} in {}", s["nodes"]))
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// Commands plant `area` received: its command channel's `offered` (NodeCounters v2
/// `channels[1]`), from the summary when it carries the channels, else from the plant's final
/// log line (`command channel offered=N delivered=N ...`), which prints the same counter.
fn commands_received(r: &RunResult, area: usize) -> u64 {
    let counters = &node(&r.summary, &format!("plant-{area}"))["counters"];
    if let Some(offered) = counters["channels"][1]["offered"].as_u64() {
        return offered;
    }
    let log = std::fs::read_to_string(r.dir.join(format!("logs/plant-{area}.log"))).unwrap();
    let tail = log
        .split("command channel offered=")
        .nth(1)
        .unwrap_or_else(|| panic!("plant-{area} logged no command channel counters:\n{log}"));
    tail.split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// Commands controller `area` sent: its final messages_sent counts its commands and every status
/// it published before the final one (which carries the counters), so it is messages_sent minus
/// (the statuses of it the coordinator recorded - 1). Exact when the coordinator's own, clean
/// link lost no status.
fn commands_sent(r: &RunResult, area: usize) -> u64 {
    let c = node(&r.summary, &format!("controller-{area}"));
    let key = format!("status/controller/{area}");
    let statuses = r.summary["transport"]["messages_per_channel"][key.as_str()]
        .as_u64()
        .unwrap_or(0);
    u(&c["counters"]["messages_sent"]).saturating_sub(statuses.saturating_sub(1))
}

fn areas(s: &Value) -> usize {
    s["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["role"] == "plant")
        .count()
}

/// Every node finished all steps.
fn assert_completed(r: &RunResult, what: &str) {
    let steps = u(&r.summary["steps"]);
    for n in r.summary["nodes"].as_array().unwrap() {
        assert_eq!(n["state"], "Finished", "{what}: {n}");
        let last = u(&n["counters"]["last_step"]);
        assert!(last + 1 >= steps, "{what}: {} stopped at {last}", n["name"]);
    }
}

/// (sent, received) commands summed over the areas.
fn command_totals(r: &RunResult) -> (u64, u64) {
    (1..=areas(&r.summary)).fold((0, 0), |(s, rcv), a| {
        (s + commands_sent(r, a), rcv + commands_received(r, a))
    })
}

fn p99(r: &RunResult) -> f64 {
    r.summary["transport"]["latency_measurement_to_command_s"]["p99_max_over_areas"]
        .as_f64()
        .unwrap()
}

#[test]
fn udp_loss_on_the_real_link_shows_up_as_lost_commands_at_the_configured_rate() {
    skip_unless_supported!();
    let _serial = serial();
    let clean = run("udp", None);
    assert_completed(&clean, "udp unimpaired");
    let lossy = run("udp", Some(LOSS_PERCENT));
    assert_completed(&lossy, "udp with loss");

    let (sent0, recv0) = command_totals(&clean);
    let (sent, recv) = command_totals(&lossy);
    let steps = u(&lossy.summary["steps"]);
    let n = areas(&lossy.summary) as u64;
    assert!(
        sent >= n * steps * 9 / 10 && sent <= n * (steps + 1),
        "controllers sent {sent} commands for {n} x {steps} steps"
    );
    let baseline = 1.0 - recv0 as f64 / sent0 as f64;
    let measured = 1.0 - recv as f64 / sent as f64;
    let (seen, dropped) = lossy.nft.expect("nft counters of the lossy link");
    let applied = dropped as f64 / seen.max(1) as f64;
    let configured = LOSS_PERCENT as f64 / 100.0;
    println!(
        "udp: unimpaired {recv0}/{sent0} commands arrived (lost {:.2} %); with {LOSS_PERCENT} % \
         nft loss {recv}/{sent} arrived (lost {:.2} %); nft dropped {dropped} of {seen} packets \
         ({:.2} %); latency p99 {:.2} ms unimpaired, {:.2} ms lossy",
        baseline * 100.0,
        measured * 100.0,
        applied * 100.0,
        p99(&clean) * 1e3,
        p99(&lossy) * 1e3
    );
    // The unimpaired UDP run loses little (datagrams dropped during VM stalls, not the link).
    assert!(
        baseline < 0.04,
        "unimpaired UDP lost {:.2} %",
        baseline * 100.0
    );
    // The loss is applied once every plant has started (after Zenoh's UDP handshakes, which
    // are not retransmitted), so the first few steps are unimpaired: within 4 points.
    assert!(
        (measured - configured).abs() < 0.04,
        "measured command loss {:.2} % vs configured {LOSS_PERCENT} %",
        measured * 100.0
    );
    assert!(
        (applied - configured).abs() < 0.03,
        "nft dropped {:.2} %",
        applied * 100.0
    );
    // Each plant saw it, not just the total.
    for a in 1..=n as usize {
        let lost = 1.0 - commands_received(&lossy, a) as f64 / commands_sent(&lossy, a) as f64;
        assert!(
            lost > configured / 2.0 && lost < configured * 2.0,
            "plant-{a} lost {:.2} % of its commands",
            lost * 100.0
        );
    }
}

#[test]
fn tcp_loss_on_the_real_link_loses_nothing_but_shows_up_as_retransmission_latency() {
    skip_unless_supported!();
    let _serial = serial();
    let clean = run("tcp", None);
    assert_completed(&clean, "tcp unimpaired");
    let lossy = run("tcp", Some(LOSS_PERCENT));
    assert_completed(&lossy, "tcp with loss");

    let (seen, dropped) = lossy.nft.expect("nft counters of the lossy link");
    let applied = dropped as f64 / seen.max(1) as f64;
    let (p0, p1) = (p99(&clean), p99(&lossy));
    let fallbacks = |r: &RunResult| -> u64 {
        (1..=areas(&r.summary))
            .map(|a| u(&node(&r.summary, &format!("plant-{a}"))["counters"]["fallbacks"]))
            .sum()
    };
    let (sent, recv) = command_totals(&lossy);
    println!(
        "tcp: nft dropped {dropped} of {seen} packets ({:.2} %); {recv}/{sent} commands arrived; \
         measurement-to-command latency p99 (max over areas) {:.2} ms unimpaired, {:.2} ms with \
         {LOSS_PERCENT} % loss; plants' command fallbacks (0.5 s without a command) {} unimpaired, {} lossy",
        applied * 100.0,
        p0 * 1e3,
        p1 * 1e3,
        fallbacks(&clean),
        fallbacks(&lossy),
    );
    assert!(dropped > 0, "nft dropped nothing");
    assert!(
        (applied - LOSS_PERCENT as f64 / 100.0).abs() < 0.03,
        "nft dropped {:.2} %",
        applied * 100.0
    );
    // TCP loses nothing on the wire (the publishers block rather than drop): what the plants
    // miss is the backlog still queued behind a retransmission (exponential RTO backoff) when
    // they finish their last step and report their final counters. It is reported, not
    // asserted: how long the last stall lasts is luck (measured 0 to 14 %). Unimpaired, all arrive.
    let (sent0, recv0) = command_totals(&clean);
    assert!(
        sent0 - recv0.min(sent0) <= areas(&clean.summary) as u64,
        "unimpaired TCP: {recv0}/{sent0} commands arrived"
    );
    // The retransmission stalls outlast the plants' command timeout (0.5 s simulated).
    assert!(
        fallbacks(&lossy) > fallbacks(&clean),
        "the retransmission stalls made no plant fall back"
    );
    // And they stretch the latency tail (Linux's minimum RTO is 200 ms) far beyond the
    // unimpaired run's (about 1 ms here; VM stalls make a tight bound meaningless).
    assert!(
        p1 > 0.1 && p1 > 3.0 * p0,
        "latency p99 {:.2} ms with loss vs {:.2} ms without",
        p1 * 1e3,
        p0 * 1e3
    );
}

#[test]
fn testbed_scripts_create_impair_and_remove_the_namespaces() {
    skip_unless_supported!();
    let _serial = serial();
    let bed = Testbed::new("s");
    let sh = |script: &str, args: &[&str]| {
        let mut g = Guard::spawn(
            Command::new(netem_dir().join(script))
                .args(args)
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped()),
        );
        let out = g.wait_bounded(Duration::from_secs(60));
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let p = bed.prefix.as_str();
    let (code, text) = sh("up.sh", &[p]);
    assert_eq!(code, Some(0), "{text}");
    assert_eq!(bed.namespaces_left().len(), 3, "{text}");
    // A second up.sh with the same prefix refuses and leaves the first alone.
    let (code, _) = sh("up.sh", &[p]);
    assert_ne!(code, Some(0));
    assert_eq!(bed.namespaces_left().len(), 3);
    let (code, text) = sh("impair.sh", &[p, "pl", "pc0", "--loss", "10", "--ingress"]);
    assert_eq!(code, Some(0), "{text}");
    let rules = output_within(
        Command::new("ip")
            .args(["netns", "exec", &format!("{p}-pl")])
            .args(["nft", "list", "table", "inet", "lfc_netem"]),
        Duration::from_secs(30),
    )
    .unwrap();
    let rules = String::from_utf8_lossy(&rules.stdout);
    assert!(
        rules.contains("numgen random mod 100 < 10") && rules.contains("iifname \"pc0\""),
        "{rules}"
    );
    // Delay: netem where the kernel has it, a clear message where it does not.
    let (netem, _) = sh("impair.sh", &["--probe-netem"]);
    let (code, text) = sh(
        "impair.sh",
        &[p, "ct", "pc0", "--delay", "20", "--jitter", "5"],
    );
    assert_eq!(code, Some(0), "{text}");
    let (strict, strict_text) = sh(
        "impair.sh",
        &[p, "ct", "pc0", "--delay", "20", "--require-delay"],
    );
    if netem == Some(0) {
        assert!(text.contains("netem delay 20ms"), "{text}");
        assert_eq!(strict, Some(0), "{strict_text}");
    } else {
        println!("netem not available in this kernel: delay/jitter part checked as skipped");
        assert!(
            text.contains("netem not available in this kernel: delay/jitter skipped"),
            "{text}"
        );
        assert_eq!(strict, Some(3), "{strict_text}");
    }
    let (code, text) = sh("down.sh", &[p]);
    assert_eq!(code, Some(0), "{text}");
    assert!(bed.namespaces_left().is_empty());
    let (code, _) = sh("down.sh", &[p]);
    assert_eq!(code, Some(0), "down.sh twice");
}
