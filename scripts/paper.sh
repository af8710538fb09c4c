#!/usr/bin/env bash
# The main job: builds, then runs the paper scenario distributed (4 plant + 4 controller
# processes + this coordinator, lockstep over Zenoh), then the in-process comparison with PI.
# Results: results/paper/ (CSV, JSON summary, MCAP recording, plots) and results/compare/.
set -euo pipefail
cd "$(dirname "$0")/.."
# Only the three binaries the main job starts: each is linked with fat LTO (Cargo.toml) and
# optimised with the committed PGO profile where the toolchain can read it (pgo/README.md).
scripts/build.sh -p plant-node -p controller-node -p coordinator --bins
./target/release/coordinator run deploy/scenarios/paper.toml --mode lockstep --out results/paper "$@"
./target/release/coordinator compare deploy/scenarios/paper.toml --out results/compare
