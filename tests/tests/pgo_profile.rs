//! The profile-guided build (scripts/build.sh, pgo/README.md), tested for what a newcomer's
//! first build relies on:
//!
//! - `scripts/build.sh` hands `cargo build --release` the committed profile by absolute path,
//!   and the host triple as an explicit `--target`, when this rustc's LLVM is the one that
//!   wrote it (`pgo/llvm-major`); no profile, with a message that says why, when it is not or
//!   when `LFC_PGO=0` asks for none (the other LLVM played by a stand-in `rustc` on PATH);
//! - this rustc reads `pgo/lfc.profdata`: a crate compiled with `-Cprofile-use` on it builds
//!   without a word about the profile, where with a damaged copy rustc warns that it cannot
//!   read it (rustc only warns, and builds without the profile: so the warning is the check).
//!   Skipped, with a message, where the toolchain's LLVM is another one (the build script then
//!   builds without the profile, which the first test checks);
//! - `scripts/pgo-check.sh` tells a build that matches its profile from one that does not: a
//!   small crate is trained and then built with its profile twice, once for `--target <host>`
//!   as trained and once for the implicit host, the mistake that gained nothing on 2026-12-21.
//!   Skipped, with a message, without rustup's `llvm-tools` (`.ci/run` installs it).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use lfc_tests::*;

fn profile() -> PathBuf {
    workspace()
        .join("pgo/lfc.profdata")
        .canonicalize()
        .expect("pgo/lfc.profdata")
}

fn profile_llvm_major() -> String {
    std::fs::read_to_string(workspace().join("pgo/llvm-major"))
        .expect("pgo/llvm-major")
        .trim()
        .to_string()
}

/// The value of the line starting with `key` in `rustc -vV`.
fn rustc_vv(key: &str) -> String {
    let out = output_within(Command::new("rustc").arg("-vV"), Duration::from_secs(60))
        .expect("rustc -vV");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix(key))
        .unwrap_or_else(|| panic!("no {key} line in rustc -vV: {text}"))
        .to_string()
}

fn rustc_llvm_major() -> String {
    let version = rustc_vv("LLVM version: ");
    version.split('.').next().unwrap_or_default().to_string()
}

fn rustc_host() -> String {
    rustc_vv("host: ")
}

fn dry_run(pgo: Option<&str>) -> Output {
    dry_run_with_path(pgo, None)
}

/// The dry run, with `path_first` put ahead of PATH (where a stand-in `rustc` can answer).
fn dry_run_with_path(pgo: Option<&str>, path_first: Option<&Path>) -> Output {
    let mut cmd = Command::new("bash");
    if let Some(dir) = path_first {
        let path = std::env::var("PATH").unwrap_or_default();
        cmd.env("PATH", format!("{}:{path}", dir.display()));
    }
    cmd.arg(workspace().join("scripts/build.sh"))
        .env("LFC_BUILD_DRY_RUN", "1")
        .env_remove("RUSTFLAGS")
        .env_remove("LFC_PGO_PROFILE");
    match pgo {
        Some(v) => cmd.env("LFC_PGO", v),
        None => cmd.env_remove("LFC_PGO"),
    };
    let out = output_within(&mut cmd, Duration::from_secs(120)).expect("bash scripts/build.sh");
    assert!(out.status.success(), "build.sh dry run failed: {out:?}");
    out
}

fn line<'a>(stdout: &'a str, key: &str) -> &'a str {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .unwrap_or_else(|| panic!("no {key} line in {stdout}"))
}

#[test]
fn build_script_uses_the_profile_exactly_when_this_rustc_can_read_it() {
    let out = dry_run(None);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let flags = line(&stdout, "RUSTFLAGS=");
    if rustc_llvm_major() == profile_llvm_major() {
        let wanted = format!("-Cprofile-use={}", profile().display());
        assert!(
            flags.split(' ').any(|f| f == wanted),
            "{wanted} not in {flags}"
        );
        assert!(Path::new(&profile()).is_file());
        // The profile's functions are named by symbols that hash the compile kind: a build
        // for the implicit host matches none of them, so the script names the triple.
        assert_eq!(
            line(&stdout, "CARGO_TARGET_ARGS="),
            format!("--target {}", rustc_host())
        );
        let named = line(&stdout, "LFC_PGO_PROFILE=");
        assert!(named.starts_with("pgo/lfc.profdata "), "{named}");
        assert_eq!(named.len(), "pgo/lfc.profdata ".len() + 8, "{named}");
    } else {
        assert!(!flags.contains("profile-use"), "{flags}");
        assert!(stderr.contains("building without PGO"), "{stderr}");
    }

    let out = dry_run(Some("0"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(line(&stdout, "CARGO_TARGET_ARGS="), "", "{stdout}");
    assert!(
        !line(&stdout, "RUSTFLAGS=").contains("profile-use"),
        "{stdout}"
    );
    assert_eq!(line(&stdout, "LFC_PGO_PROFILE="), "", "{stdout}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("LFC_PGO=0"));
}

#[test]
fn build_script_builds_without_the_profile_for_another_llvm_and_says_so() {
    // A stand-in rustc that reports an LLVM no profile here was written by: the branch every
    // toolchain upgrade takes, exercised on every machine.
    let dir = std::env::temp_dir().join(format!("lfc-pgo-rustc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let fake = dir.join("rustc");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'rustc 0.0.0'\necho 'host: x86_64-unknown-linux-gnu'\necho 'LLVM version: 3.0.1'\n",
    )
    .unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let out = dry_run_with_path(None, Some(&dir));
    let _ = std::fs::remove_dir_all(&dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !line(&stdout, "RUSTFLAGS=").contains("profile-use"),
        "{stdout}"
    );
    assert_eq!(line(&stdout, "CARGO_TARGET_ARGS="), "", "{stdout}");
    assert!(
        stderr.contains("this rustc uses LLVM 3;") && stderr.contains("building without PGO"),
        "{stderr}"
    );
}

/// Compiles a small library with `-Cprofile-use=profile` at opt-level 3; the compiler's output.
fn compile_with_profile(profile: &Path, dir: &Path) -> Output {
    let src = dir.join("lib.rs");
    std::fs::write(
        &src,
        "pub fn area_step(x: &mut [f64], k: f64) { for v in x { *v = v.mul_add(k, 1.0); } }\n",
    )
    .unwrap();
    output_within(
        Command::new("rustc")
            .args(["--edition", "2021", "--crate-type", "lib", "-Copt-level=3"])
            .arg(format!("-Cprofile-use={}", profile.display()))
            .arg("-Cllvm-args=-no-pgo-warn-mismatch")
            .arg("--out-dir")
            .arg(dir)
            .arg(&src),
        Duration::from_secs(120),
    )
    .expect("rustc")
}

#[test]
fn this_rustc_reads_the_committed_profile_and_warns_of_a_damaged_one() {
    if rustc_llvm_major() != profile_llvm_major() {
        eprintln!(
            "skipped: this rustc uses LLVM {}, pgo/lfc.profdata is for LLVM {} (scripts/build.sh builds without it)",
            rustc_llvm_major(),
            profile_llvm_major()
        );
        return;
    }
    let dir = std::env::temp_dir().join(format!("lfc-pgo-profile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // rustc only warns about a profile it cannot read ("unsupported instrumentation profile
    // format version", "invalid instrumentation profile data") and builds without it, so the
    // warning is what tells.
    let good = compile_with_profile(&profile(), &dir);
    let good_stderr = String::from_utf8_lossy(&good.stderr).into_owned();
    assert!(good.status.success(), "rustc failed: {good_stderr}");
    assert!(
        !good_stderr.contains("instrumentation profile"),
        "rustc could not use pgo/lfc.profdata: {good_stderr}"
    );

    let mut damaged = std::fs::read(profile()).unwrap();
    damaged.truncate(64);
    for b in &mut damaged[8..] {
        *b = !*b;
    }
    let damaged_path = dir.join("damaged.profdata");
    std::fs::write(&damaged_path, &damaged).unwrap();
    let bad = compile_with_profile(&damaged_path, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let bad_stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(
        bad_stderr.contains("instrumentation profile"),
        "rustc said nothing of a damaged profile, so the check above proves nothing: {bad_stderr}"
    );
}

/// rustup's llvm-tools for this toolchain, or why not.
fn llvm_tool(name: &str) -> Result<PathBuf, String> {
    let out = output_within(
        Command::new("rustc").args(["--print", "sysroot"]),
        Duration::from_secs(60),
    )
    .map_err(|e| format!("rustc --print sysroot: {e}"))?;
    let sysroot = String::from_utf8_lossy(&out.stdout).trim().to_string();
    let tool = Path::new(&sysroot)
        .join("lib/rustlib")
        .join(rustc_host())
        .join("bin")
        .join(name);
    if tool.is_file() {
        Ok(tool)
    } else {
        Err(format!(
            "no {} (rustup component add llvm-tools)",
            tool.display()
        ))
    }
}

/// Runs `cmd` to completion within a bound; the output, or a panic naming `what`.
fn run_bounded(cmd: &mut Command, what: &str) -> Output {
    cmd.stdout(Stdio::piped()).stderr(Stdio::piped());
    let out = Guard::spawn(cmd).wait_bounded(Duration::from_secs(300));
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `cargo build --release` of the crate in `dir` into `target_dir`, with `rustflags`, for
/// `target` (None: the implicit host); the executable.
fn cargo_build(dir: &Path, target_dir: &Path, rustflags: &str, target: Option<&str>) -> PathBuf {
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.current_dir(dir)
        .args(["build", "--release", "--quiet", "--target-dir"])
        .arg(target_dir)
        .env("RUSTFLAGS", rustflags)
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET");
    if let Some(t) = target {
        cmd.args(["--target", t]);
    }
    run_bounded(&mut cmd, &format!("cargo build in {}", dir.display()));
    let mut exe = target_dir.to_path_buf();
    if let Some(t) = target {
        exe.push(t);
    }
    exe.join("release/pgo_probe")
}

fn pgo_check(profile: &Path, binary: &Path) -> Output {
    output_within(
        Command::new("bash")
            .arg(workspace().join("scripts/pgo-check.sh"))
            .arg(profile)
            .arg(binary),
        Duration::from_secs(120),
    )
    .expect("bash scripts/pgo-check.sh")
}

#[test]
fn pgo_check_tells_a_build_like_the_training_build_from_a_host_kind_one() {
    let profdata = match llvm_tool("llvm-profdata") {
        Ok(p) => p,
        Err(why) => {
            eprintln!("skipped: {why}: scripts/pgo-check.sh cannot run here");
            return;
        }
    };
    let dir = temp_dir("pgo-check");
    std::fs::create_dir_all(dir.join("src")).unwrap();
    std::fs::write(
        dir.join("Cargo.toml"),
        "[package]\nname = \"pgo_probe\"\nversion = \"0.1.0\"\nedition = \"2021\"\n[workspace]\n",
    )
    .unwrap();
    // Several functions that stay functions (inline(never)) and whose work depends on the
    // command line, so that the optimiser cannot fold them away.
    std::fs::write(
        dir.join("src/main.rs"),
        r#"
#[inline(never)]
fn tie_line_flow(a: f64, b: f64) -> f64 { if a > b { (a - b) * 1.5 } else { (b - a) * 0.5 } }
#[inline(never)]
fn governor(x: f64, k: u64) -> f64 { if k % 3 == 0 { x.sin() } else { x.cos() } }
#[inline(never)]
fn turbine(v: &mut Vec<f64>, x: f64) { if v.len() < 64 { v.push(x) } else { v[0] += x } }
#[inline(never)]
fn area_step(v: &mut Vec<f64>, k: u64) -> f64 {
    let x = governor(k as f64 * 1e-3, k);
    turbine(v, x);
    tie_line_flow(x, v[0])
}
fn main() {
    let n: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(10);
    let mut v = Vec::new();
    let mut sum = 0.0;
    for k in 0..n { sum += area_step(&mut v, k); }
    println!("{sum}");
}
"#,
    )
    .unwrap();
    let host = rustc_host();
    let raw = dir.join("raw");
    let trained = cargo_build(
        &dir,
        &dir.join("gen"),
        &format!("-Cprofile-generate={}", raw.display()),
        Some(&host),
    );
    run_bounded(
        Command::new(&trained).arg("20000"),
        "the instrumented probe",
    );
    let profile = dir.join("probe.profdata");
    run_bounded(
        Command::new(&profdata)
            .args(["merge", "--sparse", "-o"])
            .arg(&profile)
            .arg(&raw),
        "llvm-profdata merge",
    );
    let use_flags = format!(
        "-Cprofile-use={} -Cllvm-args=-no-pgo-warn-mismatch",
        profile.display()
    );
    let as_trained = cargo_build(&dir, &dir.join("use-target"), &use_flags, Some(&host));
    let host_kind = cargo_build(&dir, &dir.join("use-host"), &use_flags, None);

    let good = pgo_check(&profile, &as_trained);
    let good_stderr = String::from_utf8_lossy(&good.stderr).into_owned();
    let bad = pgo_check(&profile, &host_kind);
    let bad_stderr = String::from_utf8_lossy(&bad.stderr).into_owned();
    let missing = pgo_check(&dir.join("no-such.profdata"), &as_trained);
    assert_eq!(good.status.code(), Some(0), "{good_stderr}");
    assert!(good_stderr.contains("profile matches"), "{good_stderr}");
    assert_eq!(bad.status.code(), Some(1), "{bad_stderr}");
    assert!(
        bad_stderr.contains("PROFILE DOES NOT MATCH") && bad_stderr.contains("--target"),
        "{bad_stderr}"
    );
    assert_eq!(missing.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("not checked"));
}
