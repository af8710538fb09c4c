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
//!   builds without the profile, which the first test checks).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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
    let out = Command::new("rustc")
        .arg("-vV")
        .output()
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
    let out = cmd.output().expect("bash scripts/build.sh");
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
    Command::new("rustc")
        .args(["--edition", "2021", "--crate-type", "lib", "-Copt-level=3"])
        .arg(format!("-Cprofile-use={}", profile.display()))
        .arg("-Cllvm-args=-no-pgo-warn-mismatch")
        .arg("--out-dir")
        .arg(dir)
        .arg(&src)
        .output()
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
