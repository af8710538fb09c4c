#!/usr/bin/env bash
# The test command of README.md: builds the release binaries (the multi-process tests start
# them) and runs every test of the workspace in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
# The benches are not run by cargo test; built here so they cannot rot (`cargo bench` runs them).
# Only the bench target (there is one). A bare `cargo bench --no-run` also builds every lib and
# bin as a harness; that is no waste in time (`cargo test --release` then reuses most of it), but
# it is not what this line is for.
cargo bench -p coordinator --bench inprocess --no-run
cargo test --release --workspace
