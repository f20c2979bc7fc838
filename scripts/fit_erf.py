#!/usr/bin/env python3
"""Fits the f32 erf of m2dm-core's one-pass GELU (crates/m2dm-core/src/ops/cpu.rs, `erf_f32`).

erf(z) ≈ z · P(z²) / Q(z²) on [0, 4] (erf is odd; beyond 4 it is ±1 in f32), P of degree 6 and Q of degree 4 in z²,
Q(0) = 1: Sanathanan–Koerner iterations of the linearised least-squares problem, inside Lawson reweighting towards
the minimax fit. Prints the coefficients rounded to f32 and the largest error of the f32 Horner evaluation the
Rust code does, against math.erf, over [-6, 6].

    python3 -m venv /tmp/venv-bench && /tmp/venv-bench/bin/pip install numpy
    /tmp/venv-bench/bin/python scripts/fit_erf.py

It printed (numpy 2, this project's machine): f64 fit error 5.6e-08, f32 evaluation error 3.7e-07.
"""

import math

import numpy as np

NP, NQ = 7, 5


def fit():
    x = np.linspace(0, 4, 40001)
    y = np.array([math.erf(v) for v in x])
    u = x * x
    q_prev = np.ones_like(x)
    lawson = np.ones_like(x) / len(x)
    best = None
    for _ in range(40):
        for _ in range(8):
            a = np.concatenate(
                [np.stack([x * u**i for i in range(NP)], 1), np.stack([-y * u**j for j in range(1, NQ)], 1)], 1)
            w = np.sqrt(lawson) / np.abs(q_prev)
            scale = np.abs(a * w[:, None]).max(0)
            sol, *_ = np.linalg.lstsq(a * w[:, None] / scale, y * w, rcond=None)
            sol = sol / scale
            p, q = sol[:NP], np.concatenate([[1.0], sol[NP:]])
            q_prev = sum(q[j] * u**j for j in range(NQ))
        err = x * sum(p[i] * u**i for i in range(NP)) / q_prev - y
        if best is None or np.abs(err).max() < best[0]:
            best = (np.abs(err).max(), p.copy(), q.copy())
        lawson = lawson * np.abs(err) ** 0.5
        lawson /= lawson.sum()
    return best


def main():
    error, p, q = fit()
    f = np.float32
    z = np.linspace(-6, 6, 2000001).astype(f)
    reference = np.array([math.erf(float(v)) for v in z])
    zc = np.clip(z, f(-4), f(4))
    uu = zc * zc
    pv = f(p[-1])
    for c in p[-2::-1]:
        pv = pv * uu + f(c)
    qv = f(q[-1])
    for c in q[-2::-1]:
        qv = qv * uu + f(c)
    ours = np.where(np.abs(z) >= 4, np.sign(z), np.clip(zc * pv / qv, f(-1), f(1)))
    print(f"f64 fit error {error:.2g}, f32 evaluation error {np.abs(ours - reference).max():.2g}")
    print("P (z^0 first):", ", ".join(repr(float(f(c))) for c in p))
    print("Q (z^0 first):", ", ".join(repr(float(f(c))) for c in q))


if __name__ == "__main__":
    main()
