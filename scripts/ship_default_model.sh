#!/usr/bin/env bash
# Rebuilds models/default, the model `m2dm generate` uses without --model: the static-priority denoiser of
# `m2dm demo --plan models/plan.json` (seed 0; the full plan with longer training) with its VQ-VAE, without
# checkpoints. The demo report goes beside it as demo_report.json.
#
#   scripts/ship_default_model.sh [DEMO_DIR]     (default target/demo-default; an existing demo there is continued)
set -euo pipefail
cd "$(dirname "$0")/.."
demo=${1:-target/demo-default}
cargo run --release -- demo --out "$demo" --plan models/plan.json
new=models/default.new
rm -rf "$new"
mkdir -p "$new/vq"
cp "$demo"/static/{config.json,run.json,model.mpk,vocabulary.json,priorities.json,log.jsonl} "$new/"
cp "$demo"/static/vq/{config.json,model.mpk,Mean.npy,Std.npy} "$new/vq/"
cp "$demo"/vq/log.jsonl "$new/vq/"
cp "$demo"/report.json "$new/demo_report.json"
cp models/default/README.md "$new/README.md"
rm -rf models/default.old
mv models/default models/default.old
mv "$new" models/default
rm -rf models/default.old
du -sh models/default
