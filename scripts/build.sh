#!/usr/bin/env bash
# Release build of the binaries, with profile-guided optimisation (PGO) from pgo/lfc.profdata
# when this rustc can read it (pgo/README.md). Lockstep runs 1.1-1.5x faster with it
# (docs/benchmarks.md). Arguments go to `cargo build --release` (default: --workspace --bins).
#   LFC_PGO=0 scripts/build.sh       # the same build without the profile
#   LFC_BUILD_DRY_RUN=1 scripts/build.sh   # print the flags and stop (tests/tests/pgo_profile.rs)
# With the profile, cargo builds for the host triple named explicitly (--target, into
# target/<triple>/release), as pgo-train.sh did: symbol names carry a hash of the compile kind,
# and a host-kind build matches none of the profile's functions. The binaries are then copied
# to target/release, where every command in the docs finds them. A plain `cargo build --release`
# builds without the profile (and replaces those copies when it rebuilds).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
profile="$root/pgo/lfc.profdata"
profile_llvm=$(cat "$root/pgo/llvm-major")
rustc_llvm=$(rustc -vV | sed -n 's/^LLVM version: \([0-9]*\).*/\1/p')
host=$(rustc -vV | sed -n 's/^host: //p')
target_args=()
if [ "$#" -eq 0 ]; then set -- --workspace --bins; fi

unset LFC_PGO_PROFILE
if [ "${LFC_PGO:-1}" = 0 ]; then
  echo "build.sh: LFC_PGO=0: building without the PGO profile" >&2
elif [ ! -f "$profile" ]; then
  echo "build.sh: $profile is missing: building without PGO (scripts/pgo-train.sh makes it)" >&2
elif [[ "$profile" == *" "* ]]; then
  echo "build.sh: the checkout's path has a space, which RUSTFLAGS cannot carry: building without PGO" >&2
elif [ "$rustc_llvm" != "$profile_llvm" ]; then
  echo "build.sh: this rustc uses LLVM $rustc_llvm; pgo/lfc.profdata was written by LLVM $profile_llvm (pgo/llvm-major): building without PGO (scripts/pgo-train.sh makes a profile for this toolchain)" >&2
else
  # -no-pgo-warn-mismatch: functions changed since the profile was taken are compiled without
  # it, silently, instead of one warning each.
  export RUSTFLAGS="${RUSTFLAGS:+$RUSTFLAGS }-Cprofile-use=$profile -Cllvm-args=-no-pgo-warn-mismatch"
  # Read by the coordinator (option_env!) into bench.json's build.pgo_profile.
  LFC_PGO_PROFILE="pgo/lfc.profdata $(sha256sum "$profile" | cut -c1-8)"
  export LFC_PGO_PROFILE
  target_args=(--target "$host")
  echo "build.sh: PGO from $LFC_PGO_PROFILE (building for $host, binaries copied to target/release)" >&2
fi

if [ "${LFC_BUILD_DRY_RUN:-0}" = 1 ]; then
  echo "RUSTFLAGS=${RUSTFLAGS:-}"
  echo "LFC_PGO_PROFILE=${LFC_PGO_PROFILE:-}"
  echo "CARGO_TARGET_ARGS=${target_args[*]:-}"
  exit 0
fi
cargo build --release ${target_args[@]+"${target_args[@]}"} "$@"
if [ ${#target_args[@]} -gt 0 ]; then
  built="target/$host/release"
  mkdir -p target/release
  for f in "$built"/*; do
    # The executables only (not .d files, not directories). --remove-destination: the old file
    # is a hard link into target/release/deps, which cp would otherwise overwrite in place.
    if [ -f "$f" ] && [ -x "$f" ]; then cp --remove-destination "$f" target/release/; fi
  done
  # Did the profile reach the binaries' functions? Nothing in the compiler says so when it
  # does not (pgo/README.md, "Checking a build"). Needs rustup's llvm-tools; a warning, not a
  # failure: the binaries are correct either way, only slower.
  executables=()
  for f in "$built"/*; do
    if [ -f "$f" ] && [ -x "$f" ]; then executables+=("$f"); fi
  done
  if [ ${#executables[@]} -gt 0 ]; then
    check=0
    scripts/pgo-check.sh "$profile" "${executables[@]}" || check=$?
    if [ "$check" = 1 ]; then
      echo "build.sh: the binaries are built and correct, but without the profile's gain (the pgo-check line above)" >&2
    fi
  fi
fi
