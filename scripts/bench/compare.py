#!/usr/bin/env python3
"""Issue 9's comparison: `m2dm bench` against the PyTorch reference (torch_reference.py), on this machine.

For every workload it runs both sides alternately (m2dm, torch, m2dm, torch, ... `--rounds` times), each run a
fresh process, then prints a table of the m2dm / PyTorch ratios of the median times (the median over the rounds of
each run's median) and of the peak RSS, and writes everything as JSON.

It calls the release binary; build it first (that is the user's step):

    cargo build --release                       # CPU (ndarray, matrixmultiply's GEMM)
    cargo build --release --features openblas   # CPU (ndarray, the system OpenBLAS's GEMM: libopenblas-dev)
    cargo build --release --features wgpu       # for --device cuda: m2dm on wgpu, torch on CUDA

    python scripts/bench/compare.py --preset tiny --iters 3           # a quick check
    python scripts/bench/compare.py --preset paper                    # issue 9's figures (2 threads)

Workloads (issue 9): VQ-VAE train step at 32 × 64 frames; denoiser train step at batch 32; sampling one motion
with 10, 25 and 100 steps; 32 motions with 25 steps; tokenising `--clips` clips (2000: the issue's dataset size;
synthetic unless `--data`). Peak memory is each process's peak RSS (for sampling and the denoiser step: of that
part only, both sides reset it first).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = Path(__file__).resolve().parent / "torch_reference.py"

GOALS = {"train": 1.0, "sample": 0.5}


def workloads(args) -> list[dict]:
    """Each workload: the common arguments of both sides, where to read the time and the peak from, its goal."""
    vq_preset = "tiny" if args.preset == "tiny" else "humanml3d"
    diff_preset = "tiny" if args.preset == "tiny" else "paper"

    def it(default: int) -> list[str]:
        warmup = 1 if args.warmup is None else args.warmup
        return ["--iters", str(args.iters or default), "--warmup", str(warmup)]

    out = [
        dict(name="vq_train_b32x64", kind="train",
             cmd=["vq", "--preset", vq_preset, "--batch", "32", "--frames", "64", "--no-tokenize", *it(5)],
             time=("train_step", "median_s"), peak=("train_step", "peak_rss_mib"), params=("train_step", "params")),
        dict(name="denoiser_train_b32", kind="train",
             cmd=["diffusion", "--preset", diff_preset, "--no-sample", "--train-batch", "32", *it(5)],
             time=("train_step", "median_s"), peak=("train_step", "peak_rss_mib"), params=("params", "total")),
    ]
    for batch, steps in [(1, 10), (1, 25), (1, 100), (32, 25)]:
        out.append(dict(
            name=f"sample_b{batch}_s{steps}", kind="sample",
            cmd=["diffusion", "--preset", diff_preset, "--no-train", "--batch", str(batch), "--steps", str(steps),
                 *it(5 if batch == 1 else 3)],
            time=("sample", "per_call", "median_s"), peak=("sample", "peak_rss_mib"), params=("params", "total")))
    tok = ["vq", "--preset", vq_preset, "--batch", "1", "--frames", "4", "--iters", "1", "--warmup", "0",
           "--tokenize-batch", str(args.tokenize_batch)]
    tok += ["--data", str(args.data)]
    out.append(dict(name="tokenize", kind="tokenize", cmd=tok, time=("tokenize", "seconds_per_item"),
                    peak=("tokenize", "peak_rss_mib"), params=("train_step", "params")))
    if args.only:
        keep = set(args.only.split(","))
        out = [w for w in out if w["name"] in keep or w["kind"] in keep]
    return out


def dig(report: dict, path: tuple):
    value = report
    for key in path:
        if value is None:
            return None
        value = value.get(key)
    return value


def run_side(side: str, args, workload: dict) -> dict:
    cmd = list(workload["cmd"])
    env = dict(os.environ)
    if side == "m2dm":
        argv = [str(args.m2dm), "bench", *cmd]
        # m2dm's CPU threads: rayon's pool (burn-ndarray's kernels), matrixmultiply's GEMM, OpenBLAS's with the
        # `openblas` feature (src/backend.rs).
        for variable in ("RAYON_NUM_THREADS", "MATMUL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env.setdefault(variable, str(args.threads))
    else:
        argv = [args.python, str(REFERENCE), "--threads", str(args.threads), "--device", args.device, *cmd]
    started = time.perf_counter()
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        raise SystemExit(f"{side} failed ({proc.returncode}): {' '.join(argv)}")
    report = json.loads(proc.stdout)
    tokenize = report.get("tokenize")
    if tokenize:
        tokenize["seconds_per_item"] = tokenize["seconds"] / max(tokenize["items"], 1)
    return {"argv": argv, "wall_s": wall, "report": report}


def fmt(x, digits=4):
    return "-" if x is None else f"{x:.{digits}g}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", choices=["tiny", "paper"], default="tiny",
                        help="model sizes: tiny, or paper (VQ humanml3d + diffusion paper)")
    parser.add_argument("--rounds", type=int, default=2, help="alternations per workload (m2dm, torch) × rounds")
    parser.add_argument("--iters", type=int, help="timed iterations per run [default: 5 (3 for 32 motions)]")
    parser.add_argument("--warmup", type=int, help="untimed iterations per run [default: 1]")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda); m2dm runs what it was built for")
    parser.add_argument("--clips", type=int, default=2000,
                        help="clips of the synthetic dataset to tokenise (without --data; written by `m2dm data synth` "
                             "to target/bench/synth-CLIPS)")
    parser.add_argument("--data", type=Path, help="tokenise every split of this dataset directory (both sides)")
    parser.add_argument("--tokenize-batch", type=int, default=64)
    parser.add_argument("--only", help="comma-separated workload names or kinds (train, sample, tokenize)")
    parser.add_argument("--m2dm", type=Path, default=ROOT / "target" / "release" / "m2dm")
    parser.add_argument("--python", default=sys.executable, help="the Python with torch")
    parser.add_argument("--json", type=Path, help="write the results here [default: target/bench/compare-PRESET.json]")
    args = parser.parse_args()
    if not args.m2dm.exists():
        raise SystemExit(f"{args.m2dm} not found: build it first (cargo build --release)")
    out_path = args.json or ROOT / "target" / "bench" / f"compare-{args.preset}.json"
    if args.data is None and (args.only is None or "tokenize" in args.only.split(",")):
        args.data = ROOT / "target" / "bench" / f"synth-{args.clips}"
        print(f"writing the {args.clips}-clip synthetic dataset to {args.data}", file=sys.stderr)
        subprocess.run([str(args.m2dm), "data", "synth", "--clips", str(args.clips), "--out", str(args.data),
                        "--force"], check=True, stdout=subprocess.DEVNULL)

    results = []
    for w in workloads(args):
        runs = {"m2dm": [], "torch": []}
        for r in range(args.rounds):
            for side in ("m2dm", "torch"):
                print(f"[{w['name']}] round {r + 1}/{args.rounds}: {side}", file=sys.stderr, flush=True)
                runs[side].append(run_side(side, args, w))
        row = {"name": w["name"], "kind": w["kind"], "goal": GOALS.get(w["kind"])}
        for side in ("m2dm", "torch"):
            times = [dig(run["report"], w["time"]) for run in runs[side]]
            peaks = [p for p in (dig(run["report"], w["peak"]) for run in runs[side]) if p is not None]
            row[side] = {
                "median_s": statistics.median(times), "per_run_median_s": times,
                "peak_rss_mib": max(peaks) if peaks else None,
                "params": dig(runs[side][0]["report"], w["params"]),
                "backend": runs[side][0]["report"].get("backend"),
                "rss_after_import_mib": runs[side][0]["report"].get("rss_after_import_mib"),
                "runs": runs[side],
            }
        row["ratio"] = row["m2dm"]["median_s"] / row["torch"]["median_s"]
        pm, pt = row["m2dm"]["peak_rss_mib"], row["torch"]["peak_rss_mib"]
        row["peak_ratio"] = pm / pt if pm and pt else None
        base = row["torch"]["rss_after_import_mib"]
        row["torch"]["peak_above_import_mib"] = pt - base if pt and base else None
        row["params_equal"] = row["m2dm"]["params"] == row["torch"]["params"]
        if not row["params_equal"]:
            print(f"WARNING [{w['name']}]: parameter counts differ: m2dm {row['m2dm']['params']}, "
                  f"torch {row['torch']['params']}", file=sys.stderr)
        results.append(row)

    unit = {"tokenize": "s/item"}
    header = f"{'workload':<18} {'m2dm':>10} {'PyTorch':>10} {'ratio':>7} {'goal':>6} {'ok':>3} " \
             f"{'m2dm MiB':>9} {'torch MiB':>9} {'(-import)':>9} {'mem ratio':>9}"
    lines = [f"m2dm ({results[0]['m2dm']['backend'] if results else '?'}) vs PyTorch "
             f"({results[0]['torch']['backend'] if results else '?'}), preset {args.preset}, {args.threads} threads, "
             f"{args.rounds} alternating rounds; median seconds per step / call ({unit['tokenize']} for tokenize); "
             "peak RSS in MiB ((-import): torch's above the interpreter with torch imported)",
             header, "-" * len(header)]
    for row in results:
        goal = row["goal"]
        ok = "-" if goal is None else ("yes" if row["ratio"] <= goal else "no")
        lines.append(
            f"{row['name']:<18} {fmt(row['m2dm']['median_s']):>10} {fmt(row['torch']['median_s']):>10} "
            f"{row['ratio']:>7.2f} {fmt(goal, 2):>6} {ok:>3} {fmt(row['m2dm']['peak_rss_mib'], 5):>9} "
            f"{fmt(row['torch']['peak_rss_mib'], 5):>9} {fmt(row['torch']['peak_above_import_mib'], 5):>9} "
            f"{fmt(row['peak_ratio'], 3):>9}"
        )
    table = "\n".join(lines)
    print(table)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"preset": args.preset, "threads": args.threads, "device": args.device, "rounds": args.rounds,
           "host": os.uname().nodename, "cpus": os.cpu_count(), "table": table, "workloads": results}
    tmp = out_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(out_path)
    print(f"wrote {out_path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
