"""Benchmark of the Monte-Carlo engine (issue 6): N samples x T frames of one index flexion.

Prints the wall time of ``run_montecarlo`` (sampling, per-sample inverse dynamics, batched Stage II solves)
beside the same work done frame by frame with scipy's SLSQP on the printed problem, timed on a subsample
in the same run and extrapolated.  Target: 2000 samples x 150 frames in at most 10 s on 2 cores.

    python benchmarks/bench_montecarlo.py [--samples 2000] [--frames 150] [--passive with|without|both]
                                          [--slsqp-frames 60] [--trial CSV --hand-length MM]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import minimize

import handdyn  # noqa: F401  (JAX configuration)
from handdyn.analysis.probabilistic import (CHUNK_SAMPLES, PASSIVE_SETTINGS, distribution_from_model,
                                            run_montecarlo, tendon_params_from_samples)
from handdyn.core.parameters import load_model
from handdyn.stage2.tendons import moment_arms, passive_torque, tendon_params


def flexion(frames: int, fs: float = 120.0):
    """Index flexion, half-cosine profiles, PIP leading (rad, rad/s, rad/s^2), ``frames`` samples at fs."""
    t = np.arange(frames) / fs
    dur = t[-1] if frames > 1 else 1.0
    amp = np.radians([50.0, 70.0, 35.0])
    lag = np.array([0.15, 0.0, 0.08]) * dur
    span = dur - lag
    u = np.clip((t[:, None] - lag) / span, 0, 1)
    w = np.pi / span
    inside = (u > 0) & (u < 1)
    th = np.radians(5.0) + amp * 0.5 * (1 - np.cos(np.pi * u))
    return t, th, amp * 0.5 * w * np.sin(np.pi * u) * inside, amp * 0.5 * w ** 2 * np.cos(np.pi * u) * inside


def slsqp_frame(M, tau_net, pcsa, chi_rb, chi_ub):
    """The printed Stage II problem of one frame with scipy SLSQP (x = F / s, alphas), scaled as SPEC 6 asks:
    forces in units of the frame's force scale, objective in (N/cm^2)^2.  Returns (forces N, success)."""
    s = max(np.max(np.abs(tau_net)) / 0.01, 1e-12)
    Mr = M / 0.01
    b = tau_net / 0.01 / s
    w = np.zeros(11)
    for k in (0, 1, 6, 7, 8, 10):
        w[k] = 1.0 / (pcsa[k] * 1e4) ** 2

    def fun(z):
        return float(np.sum(w * z[:11] ** 2))

    def jac(z):
        g = np.zeros(14)
        g[:11] = 2 * w * z[:11]
        return g

    def eq(z):
        F, (aui, alum, ale) = z[:11], z[11:]
        return np.array([
            Mr[2] @ F - b[2], Mr[1] @ F - b[1], Mr[0] @ F - b[0], Mr[3] @ F,
            F[2] - chi_rb * F[5] - chi_ub * F[4],
            F[3] - (1 - aui) * F[8] - (1 - alum) * F[6] - (1 - 2 * ale) * F[9],
            F[4] - ale * (F[9] + F[10]) - alum * F[6],
            F[5] - ale * (F[9] + F[10]) - alum * F[6]])

    z0 = np.concatenate([np.full(11, 0.1), np.full(3, 0.5)])
    r = minimize(fun, z0, jac=jac, method="SLSQP", constraints=[{"type": "eq", "fun": eq}],
                 bounds=[(0, None)] * 11 + [(0, 1)] * 3, options={"maxiter": 200})
    return r.x[:11] * s, bool(r.success)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--passive", default="with", choices=("with", "without", "both"))
    ap.add_argument("--slsqp-frames", type=int, default=60)
    ap.add_argument("--chunk", type=int, default=CHUNK_SAMPLES)
    ap.add_argument("--trial", default=None, help="measured trial CSV (index flexion phase cut out, first "
                    "--frames frames; needs a hand length in its sidecar or --hand-length) instead of the synthetic one")
    ap.add_argument("--hand-length", type=float, default=181.36, help="mm, for --trial")
    args = ap.parse_args()
    settings = {"with": ("with_passive",), "without": ("without_passive",),
                "both": ("with_passive", "without_passive")}[args.passive]
    model = load_model()
    dist = distribution_from_model(model, hand_length_mm=181.36)
    if args.trial:
        from handdyn.core.io import read_trial
        from handdyn.core.signal import prepare_kinematics

        kin = prepare_kinematics(read_trial(args.trial, hand_length_mm=args.hand_length), model, cut="auto")
        sl = slice(0, args.frames)
        t, th, dth, ddth = kin.time[sl], kin.theta[sl, 0], kin.dtheta[sl, 0], kin.ddtheta[sl, 0]
        args.frames = t.size
    else:
        t, th, dth, ddth = flexion(args.frames)

    # warm-up (compilation) on a small run with the same chunk shape, reported separately
    t0 = time.perf_counter()
    run_montecarlo(th, dth, ddth, t, model, dist, n_samples=args.chunk, seed=99, passive=settings, chunk=args.chunk)
    warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = run_montecarlo(th, dth, ddth, t, model, dist, n_samples=args.samples, seed=0, passive=settings,
                         chunk=args.chunk)
    ours = time.perf_counter() - t0
    n_frames = args.samples * args.frames * len(settings)

    # SLSQP baseline on a random subsample of the same sample-frames
    rng = np.random.default_rng(0)
    base = tendon_params(model).digit(0)
    picks = [(int(rng.integers(args.samples)), int(rng.integers(args.frames)), settings[i % len(settings)])
             for i in range(args.slsqp_frames)]
    ok = 0
    worse = []
    t0 = time.perf_counter()
    for si, fi, k in picks:
        tp = tendon_params_from_samples(res.samples.values[si:si + 1], dist.names, base)
        tp0 = type(tp)(*(np.asarray(f)[0] for f in tp))
        M = np.asarray(moment_arms(th[fi], tp0))
        tpas = np.asarray(passive_torque(th[fi], tp0)) if PASSIVE_SETTINGS[k] else np.zeros(3)
        F, succ = slsqp_frame(M, res.tau[si, fi] - tpas, np.asarray(tp0.pcsa), float(tp0.chi_rb), float(tp0.chi_ub))
        ok += succ
        ref = res.forces[k][si, fi]
        w = np.where(np.isin(np.arange(11), [0, 1, 6, 7, 8, 10]), 1 / np.nan_to_num(np.asarray(tp0.pcsa), nan=1) ** 2, 0)
        j_ref, j_sq = float(np.sum(w * ref ** 2)), float(np.sum(w * F ** 2))
        if succ and j_ref > 0:
            worse.append(j_sq / j_ref - 1)
    t_sq = time.perf_counter() - t0
    per = t_sq / len(picks)
    ext = per * n_frames
    print(f"movement: {args.trial or 'synthetic half-cosine flexion'}, {args.frames} frames; samples: {args.samples}; settings: {', '.join(settings)}")
    print(f"handdyn run_montecarlo: {ours:.2f} s wall for {n_frames} sample-frames "
          f"({1e3 * ours / n_frames:.3f} ms/frame; warm-up/compile run {warm:.1f} s); status: {res.message}")
    print(f"scipy SLSQP per frame: {1e3 * per:.2f} ms/frame on {len(picks)} frames ({ok} reported success) "
          f"-> extrapolated {ext:.1f} s")
    if worse:
        w = np.array(worse)
        print(f"SLSQP objective vs ours on its 'successful' frames: median {100 * np.median(w):+.2f} %, "
              f"worst {100 * w.max():+.1f} %")
    print(f"ratio SLSQP / handdyn: {ext / ours:.1f}x; target <= 10 s: {'met' if ours <= 10 else 'NOT met'}")


if __name__ == "__main__":
    main()
