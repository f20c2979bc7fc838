#!/usr/bin/env bash
# Fuzz the parsers of user files for longer than CI does (tests/fuzz.rs): each target for SECONDS seconds (default
# 600), one after the other, with the address space capped so that an input that makes the program reserve huge
# memory fails instead of swapping.
#
#   scripts/fuzz.sh [SECONDS] [--only npy,captions,split,bvh,joint-map,priority-json,config-json] [--seed N]
#
# The harness is built in the test profile that scripts/test.sh builds (so nothing is rebuilt):
# dependencies optimised, m2dm's own code with debug assertions and overflow checks on, so an integer overflow
# on hostile input is a failure rather than a wrapped value.
#
# Prints one JSON line per target (inputs run, failures, slowest input, peak resident memory) and writes
# target/fuzz/report.json; a failing input is saved as target/fuzz/TARGET-failure-N.bin, and the input under
# test is always in target/fuzz/TARGET.current (so an abort leaves it behind).
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
shift || true
cargo test --workspace --test fuzz --no-run
(
    ulimit -v $((8 * 1024 * 1024))   # 8 GiB of address space for the fuzzing itself
    cargo test --workspace --test fuzz -- --seconds "$seconds" "$@"
)
