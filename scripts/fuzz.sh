#!/usr/bin/env bash
# Fuzz the parsers of user files for longer than CI does (tests/fuzz.rs): a release build of the fuzz harness,
# each target for SECONDS seconds (default 600), one after the other, with the address space capped so that an
# input that makes the program reserve huge memory fails instead of swapping.
#
#   scripts/fuzz.sh [SECONDS] [--only npy,captions,split,bvh,joint-map,priority-json,config-json] [--seed N]
#
# Prints one JSON line per target (inputs run, failures, slowest input, peak resident memory) and writes
# target/fuzz/report.json; a failing input is saved as target/fuzz/TARGET-failure-N.bin, and the input under
# test is always in target/fuzz/TARGET.current (so an abort leaves it behind).
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
shift || true
cargo test --release --test fuzz --no-run
(
    ulimit -v $((8 * 1024 * 1024))   # 8 GiB of address space for the fuzzing itself
    cargo test --release --test fuzz -- --seconds "$seconds" "$@"
)
