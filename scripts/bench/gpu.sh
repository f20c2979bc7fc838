#!/usr/bin/env bash
# Issue 9's GPU check as one command, for a machine with a GPU (the device tool's H100): m2dm on wgpu against
# PyTorch on CUDA. Everything goes under $OUT (default target/bench/gpu):
#   device.txt          what the machine has (nvidia-smi, vulkaninfo --summary)
#   equivalence.txt     the ndarray-vs-wgpu equivalence tests, run on the real GPU
#   compare-cuda.*      scripts/bench/compare.py --device cuda: the issue's workloads, both sides, and the ratios
#   largest-batch.txt   the largest training batch that runs (32, 64, ... until a run fails), denoiser and VQ-VAE
#   data-parallel.txt   steps/s of `train vq` and `train diffusion` with --devices 1 and --devices 2 (two workers on
#                       the one GPU), DP_STEPS steps each (default 200) on 2000 synthetic clips, tiny presets
#
# The device machine reaches no network, so build here and carry the binaries (about 2 × 30 MB stripped):
#   cargo build --release --features wgpu,collective && cp target/release/m2dm target/gpu-m2dm && strip target/gpu-m2dm
#   cargo test --release --features wgpu --test equivalence --no-run   # prints the test binary's path
#   cp THAT_PATH target/gpu-equivalence && strip target/gpu-equivalence
# then, there: M2DM=target/gpu-m2dm EQUIVALENCE=target/gpu-equivalence PYTHON=python3 scripts/bench/gpu.sh
# Without M2DM the script builds (needs crates.io). PYTHON needs torch with CUDA; without it the PyTorch side is
# skipped. PRESET=tiny makes a quick rehearsal on any machine (EQUIVALENCE=skip leaves the tests out). ONLY=data-parallel
# runs the data-parallel step alone. Plan about 10 minutes on an H100 with the paper presets.
set -uo pipefail
cd "$(dirname "$0")/../.."
OUT="${OUT:-target/bench/gpu}"
PRESET="${PRESET:-paper}"
PYTHON="${PYTHON:-python3}"
mkdir -p "$OUT"

{ nvidia-smi 2>&1 || echo "no nvidia-smi"; vulkaninfo --summary 2>&1 || echo "no vulkaninfo"; } > "$OUT/device.txt"

if [ -z "${M2DM:-}" ]; then
    cargo build --release --features wgpu,collective || exit 1
    M2DM=target/release/m2dm
fi

# The mean of the `steps_per_second` of a run's `train` lines after the first (which includes the start).
steps_per_second() {
    grep '"kind":"train"' "$1" | tail -n +2 | sed -n 's/.*"steps_per_second":\([0-9.e+-]*\).*/\1/p' \
        | awk '{ s += $1; n += 1 } END { if (n) printf "%.2f", s / n; else printf "none" }'
}

data_parallel() {
    echo "== data-parallel training: --devices 1 and 2 on this machine's default device"
    local steps="${DP_STEPS:-200}" data="$OUT/dp-data"
    : > "$OUT/data-parallel.txt"
    [ -d "$data" ] || "$M2DM" data synth --out "$data" --clips 2000 > /dev/null 2>&1
    for n in 1 2; do
        rm -rf "$OUT/dp-vq-$n" "$OUT/dp-diffusion-$n"
        if "$M2DM" train vq --data "$data" --out "$OUT/dp-vq-$n" --steps "$steps" --devices "$n" \
            > "$OUT/dp-vq-$n.json" 2> "$OUT/dp-vq-$n.err"; then
            echo "train vq, tiny, batch 32, --devices $n: $(steps_per_second "$OUT/dp-vq-$n/log.jsonl") steps/s" \
                | tee -a "$OUT/data-parallel.txt"
        else
            echo "train vq --devices $n failed: $(tail -1 "$OUT/dp-vq-$n.err")" | tee -a "$OUT/data-parallel.txt"
            continue
        fi
        if "$M2DM" train diffusion --vq "$OUT/dp-vq-1" --data "$data" --out "$OUT/dp-diffusion-$n" --steps "$steps" \
            --devices "$n" > "$OUT/dp-diffusion-$n.json" 2> "$OUT/dp-diffusion-$n.err"; then
            echo "train diffusion, tiny, batch 32, --devices $n: $(steps_per_second "$OUT/dp-diffusion-$n/log.jsonl") steps/s" \
                | tee -a "$OUT/data-parallel.txt"
        else
            echo "train diffusion --devices $n failed: $(tail -1 "$OUT/dp-diffusion-$n.err")" | tee -a "$OUT/data-parallel.txt"
        fi
    done
}

if [ "${ONLY:-}" = data-parallel ]; then
    data_parallel
    echo "results in $OUT"
    exit 0
fi

echo "== equivalence tests on this machine's wgpu adapter"
if [ "${EQUIVALENCE:-}" = skip ]; then
    echo "skipped (EQUIVALENCE=skip)" > "$OUT/equivalence.txt"
elif [ -n "${EQUIVALENCE:-}" ]; then
    M2DM_REQUIRE_WGPU=1 "$EQUIVALENCE" --test-threads 1 > "$OUT/equivalence.txt" 2>&1
elif command -v cargo > /dev/null; then
    M2DM_REQUIRE_WGPU=1 cargo test --release --features wgpu --test equivalence -- --test-threads 1 \
        > "$OUT/equivalence.txt" 2>&1
else
    echo "skipped: no EQUIVALENCE binary and no cargo" > "$OUT/equivalence.txt"
fi
tail -3 "$OUT/equivalence.txt"

echo "== m2dm (wgpu) against PyTorch (cuda), preset $PRESET"
if "$PYTHON" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2> /dev/null; then
    "$PYTHON" scripts/bench/compare.py --preset "$PRESET" --device cuda --rounds 1 --iters 3 --warmup 1 \
        --only train,sample --m2dm "$M2DM" --json "$OUT/compare-cuda.json" > "$OUT/compare-cuda.txt" 2>&1
    tail -9 "$OUT/compare-cuda.txt"
else
    echo "no torch with CUDA in $PYTHON: m2dm's side alone" | tee "$OUT/compare-cuda.txt"
    vq_preset=$([ "$PRESET" = tiny ] && echo tiny || echo humanml3d)
    "$M2DM" bench vq --preset "$vq_preset" --batch 32 --frames 64 --no-tokenize --iters 3 --warmup 1 \
        > "$OUT/m2dm-vq.json" 2>> "$OUT/compare-cuda.txt"
    for steps in 10 25 100; do
        "$M2DM" bench diffusion --preset "$PRESET" --batch 1 --steps "$steps" --train-batch 32 --iters 3 --warmup 1 \
            > "$OUT/m2dm-diffusion-s$steps.json" 2>> "$OUT/compare-cuda.txt"
    done
    "$M2DM" bench diffusion --preset "$PRESET" --no-train --batch 32 --steps 25 --iters 2 --warmup 1 \
        > "$OUT/m2dm-diffusion-b32.json" 2>> "$OUT/compare-cuda.txt"
fi

echo "== largest training batch"
: > "$OUT/largest-batch.txt"
for kind in diffusion vq; do
    batch=32
    best=0
    while [ "$batch" -le 4096 ]; do
        if [ "$kind" = diffusion ]; then
            args=(bench diffusion --preset "$PRESET" --no-sample --train-batch "$batch" --iters 1 --warmup 1)
        else
            args=(bench vq --preset "$([ "$PRESET" = tiny ] && echo tiny || echo humanml3d)" --batch "$batch"
                --frames 64 --no-tokenize --iters 1 --warmup 1)
        fi
        if timeout 300 "$M2DM" "${args[@]}" > "$OUT/$kind-b$batch.json" 2> "$OUT/$kind-b$batch.err"; then
            best=$batch
            batch=$((batch * 2))
        else
            echo "$kind batch $batch failed: $(tail -1 "$OUT/$kind-b$batch.err")" >> "$OUT/largest-batch.txt"
            break
        fi
    done
    echo "$kind: the largest training batch that ran: $best" | tee -a "$OUT/largest-batch.txt"
done

data_parallel
echo "results in $OUT"
