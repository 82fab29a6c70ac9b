"""Benchmark: batched Stage II solver vs scipy SLSQP frame by frame, and the Monte-Carlo workload.

Prints (same run, same frames): frames/s of ``solve_tendon_forces`` (index finger, passive MCP torque on)
and of SLSQP (one cold start per frame in the scaled problem, analytic gradients), their ratio, and the
objective difference; then the wall time of 2,000 parameter samples x 150 frames (300,000 frames) with a
10 % SD on the moment-arm parameters, PCSA and passive coefficients (certify=False, as issue 6 will call it),
and before it a same-run baseline: the first ``--baseline-samples`` samples solved with the previous
a_LE search (``search="grid"``, the 11-point scan) and with the default one, CPU time and objectives.

    python benchmarks/bench_stage2_forces.py [--compare 150] [--samples 2000] [--frames 150] [--baseline-samples 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import handdyn
from handdyn.core.anthropometry import hand_segments
from handdyn.core.dynamics import ChainParams, inverse_dynamics
from handdyn.stage2 import forces as fz
from handdyn.stage2.forces import solve_tendon_forces
from handdyn.stage2.reference import slsqp_reference
from handdyn.stage2.tendons import TendonParams, tendon_params


def flexion(frames: int, hl_mm: float = 190.0):
    """Index flexion, minimum jerk 0 -> (60, 80, 50) deg (MCP, PIP, DIP) in 1.25 s; inverse-dynamics torques."""
    model = handdyn.load_model()
    t = np.linspace(0, 1.25, frames)
    u = t / t[-1]
    s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5
    sd = (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / t[-1]
    sdd = (60 * u - 180 * u ** 2 + 120 * u ** 3) / t[-1] ** 2
    amp = np.radians([60.0, 80.0, 50.0])
    th, dth, ddth = s[:, None] * amp, sd[:, None] * amp, sdd[:, None] * amp
    seg = hand_segments(model, hl_mm / 1000)
    p = ChainParams.from_segments(seg)
    p0 = ChainParams(*[np.asarray(f)[0] for f in p])
    tau = np.asarray(inverse_dynamics(th, dth, ddth, p0))
    return th, tau


def sample_params(p0: TendonParams, n: int, seed: int = 0, cv: float = 0.1) -> TendonParams:
    rng = np.random.default_rng(seed)

    def draw(v, shape_extra):
        v = np.asarray(v, float)
        out = v * (1 + cv * rng.standard_normal((n, 1) + v.shape))
        return np.where(np.isfinite(v), np.abs(out), v)

    pcsa = draw(p0.pcsa, ())
    tension = np.nanmax(np.asarray(p0.fmax) / np.asarray(p0.pcsa))
    return p0._replace(flex_d=draw(p0.flex_d, ()), flex_y=draw(p0.flex_y, ()), ext_r=draw(p0.ext_r, ()),
                       pcsa=pcsa, fmax=np.where(np.isfinite(pcsa), tension * np.nan_to_num(pcsa), np.inf),
                       passive=np.asarray(p0.passive) * (1 + cv * rng.standard_normal((n, 1, 4))),
                       chi_rb=np.full((n, 1), float(p0.chi_rb)), chi_ub=np.full((n, 1), float(p0.chi_ub)),
                       keps_ub=np.zeros((n, 1)), keps_rb=np.zeros((n, 1)),
                       mcp_const=np.broadcast_to(p0.mcp_const, (n, 1, 5)), abd=np.broadcast_to(p0.abd, (n, 1, 11)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--compare", type=int, default=150, help="frames in the SLSQP comparison")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--baseline-samples", type=int, default=200,
                    help="MC samples also solved with the previous search (11-point grid scan), same run")
    args = ap.parse_args()
    model = handdyn.load_model()
    p0 = TendonParams(*[np.asarray(f)[0] for f in tendon_params(model)])
    th, tau = flexion(args.frames)
    ps = sample_params(p0, max(1, -(-args.compare // args.frames)), seed=1)
    # comparison frames: the movement under a few parameter samples
    thc = np.broadcast_to(th[None], (ps.pcsa.shape[0],) + th.shape)
    tauc = np.broadcast_to(tau[None], thc.shape)
    # warm-up: compiles every padded batch size once (also cached on disk for later runs); not timed below
    t0 = time.perf_counter()
    solve_tendon_forces(thc, tauc, ps, certify=False)
    solve_tendon_forces(th[None], tau[None], sample_params(p0, 40, seed=3), certify=False)
    print(f"warm-up incl. compilation: {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    res = solve_tendon_forces(thc, tauc, ps, certify=False)
    t_ours = time.perf_counter() - t0
    mask = np.zeros(11, bool)
    mask[[0, 1, 6, 7, 8, 10]] = True
    fr, *_ = fz.flatten_frames(thc, tauc, ps, True, mask)
    n = min(args.compare, fr.M.shape[0])
    ours = res.objective.reshape(-1)[:n]
    t0 = time.perf_counter()
    one = [slsqp_reference(fr.M[i], fr.tau_net[i], fr.fmax[i], fr.weight[i], fr.params[i, 0], fr.params[i, 1],
                           n_starts=1, seed=i).objective for i in range(n)]
    t_slsqp = time.perf_counter() - t0
    best = [slsqp_reference(fr.M[i], fr.tau_net[i], fr.fmax[i], fr.weight[i], fr.params[i, 0], fr.params[i, 1],
                            n_starts=8, seed=i).objective for i in range(n)]
    one, best = np.asarray(one), np.asarray(best)
    fps_ours = fr.M.shape[0] / t_ours
    fps_slsqp = n / t_slsqp
    print(f"frames (index flexion x {ps.pcsa.shape[0]} parameter samples): ours {fr.M.shape[0]}, SLSQP {n}")
    print(f"batched solver : {fps_ours:10.1f} frames/s  ({1e3 / fps_ours:.3f} ms/frame, {res.n_qp} convex QPs,"
          f" {res.message})")
    print(f"SLSQP 1 start  : {fps_slsqp:10.1f} frames/s  ({1e3 / fps_slsqp:.3f} ms/frame)")
    print(f"RATIO (ours / SLSQP frames per second): {fps_ours / fps_slsqp:.1f}x")
    with np.errstate(invalid="ignore", divide="ignore"):
        d1 = (ours - one) / one
        d8 = (ours - best) / best
    print(f"objective, ours - SLSQP(1 start) relative: median {np.nanmedian(d1):.2e}, min {np.nanmin(d1):.2e}, "
          f"max {np.nanmax(d1):.2e}; SLSQP 1-start worse by >1e-6 on {np.sum(d1 < -1e-6)} of {n}, "
          f"infeasible/failed on {np.sum(~np.isfinite(one))}")
    print(f"objective, ours - SLSQP(best of 8) relative: median {np.nanmedian(d8):.2e}, max {np.nanmax(d8):.2e}")
    # Monte-Carlo workload
    ps_mc = sample_params(p0, args.samples, seed=2)
    if args.baseline_samples:
        # same-run baseline: the previous search (11-point a_LE grid) on the first samples; CPU time, since
        # the machine is shared and wall times are noisy
        nb = min(args.baseline_samples, args.samples)
        psb = TendonParams(*[np.asarray(f)[:nb] if np.ndim(f) and np.shape(f)[0] == args.samples else f for f in ps_mc])
        timing = {}
        for search in ("grid", "local", "grid", "local"):      # first pass of each compiles its shapes
            c0 = time.process_time()
            rb = solve_tendon_forces(th[None], tau[None], psb, certify=False, search=search)
            timing[search] = (time.process_time() - c0, rb)
        (cg, rg), (cl, rl) = timing["grid"], timing["local"]
        with np.errstate(invalid="ignore", divide="ignore"):
            dd = (rl.objective - rg.objective) / rg.objective
        print(f"BASELINE {nb} samples x {args.frames} frames, CPU time: grid scan {cg:.2f} s ({rg.n_qp / rg.objective.size:.2f}"
              f" QPs/frame), local search {cl:.2f} s ({rl.n_qp / rl.objective.size:.2f} QPs/frame): {cg / cl:.2f}x less CPU;"
              f" objective local - grid relative: max {np.nanmax(dd):.2e}, min {np.nanmin(dd):.2e}")
    t0 = time.perf_counter()
    mc = solve_tendon_forces(th[None], tau[None], ps_mc, certify=False)
    t_mc = time.perf_counter() - t0
    nf = args.samples * args.frames
    print(f"MONTE-CARLO {args.samples} samples x {args.frames} frames = {nf} frames: {t_mc:.2f} s "
          f"({nf / t_mc:.0f} frames/s, {mc.n_qp} QPs, {mc.message})")
    if (args.samples, args.frames) == (2000, 150):
        print(f"TARGET (issue 22): 300,000 frames in <= 10 s: {t_mc:.2f} s, {'met' if t_mc <= 10.0 else 'not met'}")


if __name__ == "__main__":
    main()
