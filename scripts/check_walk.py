#!/usr/bin/env python3
"""Does a generated motion walk forward? Reads joints.npy (T, 22, 3) of the t2m skeleton (Y up, metres,
20 fps, facing +Z at frame 0 as HumanML3D's processing leaves it) and prints JSON:

- forward_m: root displacement along the initial facing direction (+Z), metres;
- lateral_m: root displacement across it (X);
- contacts: per-foot stance frames (foot slow and near the floor);
- alternations: how many times single-foot stance switches from one foot to the other;
- walks_forward: forward_m >= --min-forward and alternations >= --min-alternations.

Exit status 0 when walks_forward, 1 otherwise. Usage:
    python3 scripts/check_walk.py OUT/joints.npy [--min-forward 0.5] [--min-alternations 2]
"""

import argparse
import json
import sys

import numpy as np

LEFT_FOOT = (7, 10)  # t2m: left ankle, left foot
RIGHT_FOOT = (8, 11)  # right ankle, right foot
FPS = 20.0


def stance(joints, foot, floor, speed_max, height_max):
    """Frames where the foot's joints are all slow (m/s) and near the floor (m above the lowest point)."""
    pos = joints[:, foot, :]  # (T, 2, 3)
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=2) * FPS  # (T-1, 2)
    speed = np.concatenate([speed[:1], speed], axis=0)
    height = pos[:, :, 1] - floor
    return np.all((speed < speed_max) & (height < height_max), axis=1)


def alternations(left, right):
    """Switches between left-only and right-only stance, ignoring double support and flight in between."""
    phases = []
    for l, r in zip(left, right):
        if l and not r:
            phases.append("L")
        elif r and not l:
            phases.append("R")
    switches = sum(1 for a, b in zip(phases, phases[1:]) if a != b)
    return switches


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("joints")
    parser.add_argument("--min-forward", type=float, default=0.5)
    parser.add_argument("--min-alternations", type=int, default=2)
    parser.add_argument("--speed-max", type=float, default=0.5, help="stance: foot speed below this, m/s")
    parser.add_argument("--height-max", type=float, default=0.08, help="stance: foot below floor + this, m")
    args = parser.parse_args()

    joints = np.load(args.joints).astype(np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (22, 3) or len(joints) < 2:
        sys.exit(f"{args.joints}: expected joints of shape (T >= 2, 22, 3), got {joints.shape}")
    if not np.isfinite(joints).all():
        sys.exit(f"{args.joints}: contains NaN or infinite values")
    floor = joints[:, list(LEFT_FOOT + RIGHT_FOOT), 1].min()
    left = stance(joints, list(LEFT_FOOT), floor, args.speed_max, args.height_max)
    right = stance(joints, list(RIGHT_FOOT), floor, args.speed_max, args.height_max)
    root = joints[:, 0, :]
    report = {
        "frames": int(len(joints)),
        "forward_m": float(root[-1, 2] - root[0, 2]),
        "lateral_m": float(root[-1, 0] - root[0, 0]),
        "path_m": float(np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=1).sum()),
        "contacts": {"left": int(left.sum()), "right": int(right.sum())},
        "alternations": int(alternations(left, right)),
    }
    report["walks_forward"] = bool(
        report["forward_m"] >= args.min_forward and report["alternations"] >= args.min_alternations
    )
    print(json.dumps(report))
    sys.exit(0 if report["walks_forward"] else 1)


if __name__ == "__main__":
    main()
