#!/usr/bin/env bash
# The test command of README.md: builds the release binaries (the multi-process tests start
# them) and runs every test of the workspace in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
# The benches are not run by cargo test; built here so they cannot rot (`cargo bench` runs them).
cargo bench --workspace --no-run
cargo test --release --workspace
