#!/usr/bin/env bash
# The test command of README.md: builds the binaries (the multi-process tests start them) and
# runs every test of the workspace, optimised, in the `release-nolto` profile (release without
# the release profile's fat LTO, which would link each of the ~40 test executables for a minute
# or more; Cargo.toml says why release has it). Everything lands in target/release-nolto/.
set -euo pipefail
cd "$(dirname "$0")/.."
# One build of every target (the binaries, the tests, the bench) in one invocation. Built
# separately, `cargo build --bins` resolves features without the dev-dependencies and
# `cargo test` with them (proptest, tempfile), so zenoh and about 30 crates under it were
# compiled twice: 4 min 46 s of a 26 min CI run (2026-12-20). The bench is built so that it
# cannot rot (`cargo bench` runs it).
cargo build --profile release-nolto --workspace --all-targets
# --no-fail-fast: every failing test binary is reported, not only the first.
cargo test --profile release-nolto --workspace --no-fail-fast "$@"
