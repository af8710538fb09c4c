//! Helpers for the end-to-end tests: locating the release binaries, running commands with a
//! time bound, and guaranteeing that no child outlives a test.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `target/release-nolto` when run by scripts/test.sh (whichever profile directory holds this
/// test executable).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> -> target/<profile>
    exe.parent()
        .and_then(Path::parent)
        .expect("target profile directory")
        .to_path_buf()
}

pub fn binary(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: build this profile's binaries first (scripts/test.sh does)",
        p.display()
    );
    p
}

pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn paper_scenario() -> PathBuf {
    workspace().join("deploy/scenarios/paper.toml")
}

/// A fresh, empty temporary directory unique to this test, removed when dropped. A test that
/// fails keeps it (the panic is unwinding through the drop) and says where, for inspection.
pub fn temp_dir(tag: &str) -> TestDir {
    // Unique within the test binary too: two tests (or two calls of one) with the same tag.
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let d = std::env::temp_dir().join(format!(
        "lfc-test-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    TestDir(d)
}

/// See [`temp_dir`].
pub struct TestDir(PathBuf);

impl std::ops::Deref for TestDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TestDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for TestDir {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("test failed: keeping {} for inspection", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

pub use lfc_test_support::{output_within, Guard};

/// Runs `coordinator ARGS`, bounded in time; returns (status success, stdout, stderr).
pub fn coordinator(args: &[&str], limit: Duration) -> (bool, String, String) {
    let mut cmd = Command::new(binary("coordinator"));
    cmd.args(args)
        .current_dir(workspace())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut g = Guard::spawn(&mut cmd);
    let out = g.wait_bounded(limit);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Processes whose command line mentions `needle` (scanned from /proc).
pub fn processes_mentioning(needle: &str) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        if let Ok(raw) = std::fs::read(e.path().join("cmdline")) {
            let cmdline = String::from_utf8_lossy(&raw).replace('\0', " ");
            if cmdline.contains(needle) {
                out.push((pid, cmdline));
            }
        }
    }
    out
}

/// `coordinator simulate SCENARIO --json --no-plots ARGS --out OUT` (bounded to 60 s): the
/// in-process reference a distributed run is compared with. Panics with stderr on failure.
pub fn simulate_json(scenario: &Path, args: &[&str], out: &Path) -> serde_json::Value {
    let scenario = scenario.to_str().expect("a UTF-8 scenario path");
    let out = out.to_str().expect("a UTF-8 output path");
    let mut all = vec!["simulate", scenario, "--json", "--no-plots"];
    all.extend_from_slice(args);
    all.extend(["--out", out]);
    let (ok, stdout, stderr) = coordinator(&all, Duration::from_secs(60));
    assert!(ok, "simulate failed: {stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("simulate --json: {e}: {stdout}"))
}

/// The four performance indices of two summaries agree to 1e-9 relative (a lockstep run gives
/// `simulate`'s bits; the bound only allows for the JSON round trip).
pub fn assert_indices_match_simulate(run: &serde_json::Value, sim: &serde_json::Value, what: &str) {
    for index in ["ITAE", "IAE", "ITSE", "ISE"] {
        let a = run["indices"][index]
            .as_f64()
            .expect("an index in the run's summary");
        let b = sim["indices"][index]
            .as_f64()
            .expect("an index in simulate's summary");
        assert!(
            rel_diff(a, b) <= 1e-9,
            "{index}: {what} {a} vs simulate {b} (rel diff {:e})",
            rel_diff(a, b)
        );
    }
}

pub fn rel_diff(a: f64, b: f64) -> f64 {
    if a == b {
        0.0
    } else {
        (a - b).abs() / a.abs().max(b.abs())
    }
}

/// Polls `condition` every 20 ms until it holds (true) or `limit` passes (false): waits on an
/// observable event, never a fixed sleep.
pub fn wait_for(limit: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if condition() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    condition()
}

/// Whether the text file at `path` contains `needle` (false when it cannot be read).
pub fn file_contains(path: &std::path::Path, needle: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle))
}

/// A TCP port on 127.0.0.1 that was free a moment ago, below the kernel's ephemeral range
/// ([`transport::free_loopback_port`]), so no dial's local port takes it before it is bound.
pub fn free_port() -> u16 {
    transport::free_loopback_port().expect("a free loopback port")
}

/// A Python interpreter that imports every module in `modules`: `$LFC_PYTHON` if set, else
/// `python3`, else the venv `scripts/peers/scipy_baseline.py` makes (`target/peers-venv`).
/// `Err` says why none does, for the test's skip message (`.ci/run` installs what the tests
/// import, so on CI they run).
pub fn python_with(modules: &[&str]) -> Result<PathBuf, String> {
    let mut candidates = Vec::new();
    if let Some(p) = std::env::var_os("LFC_PYTHON") {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(PathBuf::from("python3"));
    candidates.push(workspace().join("target/peers-venv/bin/python"));
    let probe = format!("import {}", modules.join(", "));
    let mut why = Vec::new();
    for python in candidates {
        let probe_run = Command::new(&python)
            .args(["-c", &probe])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .map(|child| Guard(Some(child)).wait_bounded(Duration::from_secs(120)));
        match probe_run {
            Ok(out) if out.status.success() => return Ok(python),
            Ok(out) => why.push(format!(
                "{}: {}",
                python.display(),
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .unwrap_or("no message")
                    .trim()
            )),
            Err(e) => why.push(format!("{}: {e}", python.display())),
        }
    }
    Err(format!(
        "no Python imports {}: {}",
        modules.join(", "),
        why.join("; ")
    ))
}
