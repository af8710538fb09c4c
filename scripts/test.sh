#!/usr/bin/env bash
# The test command of README.md: builds the release binaries (the multi-process tests start
# them) and runs every test of the workspace in release mode.
set -euo pipefail
cd "$(dirname "$0")/.."
# One build of every target (the binaries, the tests, the bench) in one invocation. Built
# separately, `cargo build --bins` resolves features without the dev-dependencies and
# `cargo test` with them (proptest, tempfile), so zenoh and about 30 crates under it were
# compiled twice: 4 min 46 s of a 26 min CI run (2026-12-20). The bench is built so that it
# cannot rot (`cargo bench` runs it).
cargo build --release --workspace --all-targets
cargo test --release --workspace
