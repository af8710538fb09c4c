//! Embeds the git commit the coordinator is built from (`LFC_GIT_COMMIT`, `LFC_GIT_DIRTY`) for
//! the provenance every result file carries (src/provenance.rs).
//!
//! Why at build time: `machine::checkout_commit` (the bench's) asks git at run time, which names
//! whatever checkout the working directory happens to be in, not the code in the binary; a
//! binary copied elsewhere, run from another directory or left over from an older build would
//! report the wrong commit. Outside a git checkout (a source tarball) or without git, both are
//! "unknown".

use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace's crates that go into the coordinator binary, relative to the workspace root:
/// `dirty` means one of them differs from the commit (edits elsewhere, e.g. in tests/, do not
/// change the binary).
const SOURCES: &[&str] = &[
    "Cargo.toml",
    "Cargo.lock",
    "proto",
    "transport",
    "plant-node",
    "controller-node",
    "coordinator",
    "vendor",
];

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let root = manifest.parent().unwrap_or(&manifest).to_path_buf();
    println!("cargo:rerun-if-changed=build.rs");
    let commit = git(&root, &["rev-parse", "HEAD"]);
    // --no-optional-locks: `status` would otherwise refresh .git/index, which is watched below,
    // and so run this script again on the next build.
    let mut status = vec![
        "--no-optional-locks",
        "status",
        "--porcelain",
        "--untracked-files=no",
        "--",
    ];
    status.extend(SOURCES);
    let dirty = commit
        .as_ref()
        .and_then(|_| git(&root, &status))
        .map(|s| !s.is_empty());
    println!(
        "cargo:rustc-env=LFC_GIT_COMMIT={}",
        commit.as_deref().unwrap_or("unknown")
    );
    println!(
        "cargo:rustc-env=LFC_GIT_DIRTY={}",
        dirty.map_or("unknown", |d| if d { "true" } else { "false" })
    );
    if commit.is_none() {
        return;
    }
    // Rerun only when the commit or the sources can have changed, not on every build: HEAD (a
    // checkout), the branch it names and the packed refs (a commit), the reflog and the index
    // (commits, resets, staging), and the sources (the dirty flag). Cargo reruns a script
    // whose watched file is missing on every build, so only existing files are named.
    let git_dir = git(&root, &["rev-parse", "--absolute-git-dir"]).map(PathBuf::from);
    let common_dir = git(
        &root,
        &["rev-parse", "--path-format=absolute", "--git-common-dir"],
    )
    .map(PathBuf::from)
    .or_else(|| git_dir.clone());
    let head_ref = git(&root, &["symbolic-ref", "-q", "HEAD"]);
    let mut watched = Vec::new();
    if let Some(g) = &git_dir {
        watched.extend([g.join("HEAD"), g.join("index"), g.join("logs/HEAD")]);
    }
    if let Some(c) = &common_dir {
        watched.push(c.join("packed-refs"));
        if let Some(r) = &head_ref {
            watched.push(c.join(r));
        }
    }
    watched.extend(SOURCES.iter().map(|s| root.join(s)));
    for path in watched.into_iter().filter(|p| p.exists()) {
        println!("cargo:rerun-if-changed={}", path.display());
    }
}
