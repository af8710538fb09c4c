#!/usr/bin/env bash
# The test command of README.md: builds the release binaries (the multi-process tests start
# them) and runs every test of the workspace in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
# The benches are not run by cargo test; built here so they cannot rot (`cargo bench` runs them).
# Only the bench target (there is one): a bare `cargo bench --no-run`, or `--benches`, also
# builds every lib and bin of the workspace as a bench harness, which cost CI 3.7 minutes.
cargo bench -p coordinator --bench inprocess --no-run
cargo test --release --workspace
