#!/usr/bin/env bash
# Makes pgo/lfc.profdata, the profile scripts/build.sh optimises with (pgo/README.md):
# 1. builds every binary instrumented (-Cprofile-generate) into target/pgo-gen (about 27 min
#    on 2 cores: fat LTO of instrumented code);
# 2. runs the training workload on the paper scenario: a lockstep run (the main job), a
#    realtime run at speed 20 and the in-process simulation of GITSMC and PI;
# 3. merges the counts (llvm-profdata, from rustup's llvm-tools component) into
#    pgo/lfc.profdata and records the LLVM major version in pgo/llvm-major.
# Run it after a toolchain upgrade or a change to the per-step paths, then commit both files.
# PGO_TARGET_DIR and PGO_RAW_DIR move the instrumented build and its raw counts.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
triple=$(rustc -vV | sed -n 's/^host: //p')
llvm_major=$(rustc -vV | sed -n 's/^LLVM version: \([0-9]*\).*/\1/p')
profdata_tool=$(ls "$(rustc --print sysroot)"/lib/rustlib/*/bin/llvm-profdata 2>/dev/null | head -1 || true)
if [ -z "$profdata_tool" ]; then
  rustup component add llvm-tools
  profdata_tool=$(ls "$(rustc --print sysroot)"/lib/rustlib/*/bin/llvm-profdata | head -1)
fi
raw="${PGO_RAW_DIR:-$root/target/pgo-raw}"
gen="${PGO_TARGET_DIR:-target/pgo-gen}"
rm -rf "$raw" && mkdir -p "$raw"

# --target: build scripts and proc-macros are built without instrumentation (RUSTFLAGS apply to
# the target's crates only when a target is named).
RUSTFLAGS="-Cprofile-generate=$raw" cargo build --release --workspace --bins \
  --target "$triple" --target-dir "$gen"
bin="$gen/$triple/release"

out="$root/target/pgo-train"
rm -rf "$out"
"$bin/coordinator" run deploy/scenarios/paper.toml --mode lockstep --no-plots --out "$out/lockstep"
"$bin/coordinator" run deploy/scenarios/paper.toml --mode realtime --speed 20 --no-plots --out "$out/realtime"
"$bin/coordinator" simulate deploy/scenarios/paper.toml --controller gitsmc,pi --out "$out/simulate"

# --sparse: functions that never ran are left out (2 MB instead of 12); they are compiled as
# without a profile.
"$profdata_tool" merge --sparse -o pgo/lfc.profdata "$raw"
echo "$llvm_major" > pgo/llvm-major
echo "pgo-train.sh: wrote pgo/lfc.profdata ($(du -h pgo/lfc.profdata | cut -f1)) for LLVM $llvm_major from $(git rev-parse --short HEAD 2>/dev/null || echo 'this checkout')"
