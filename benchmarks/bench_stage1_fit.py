"""Identification of one 4-digit trial (issue 3, benchmark b): handdyn's default method against a plain
numpy/scipy pattern search that integrates every poll point with ``solve_ivp`` (RK45, the source's ode45
settings).

The baseline is the same GPS (complete poll of the N+1 basis, 150 iterations, one fixed initial guess)
written with plain loops.  It is run on a budget (``--budget-iters`` iterations of one digit); its time per
iteration is extrapolated to the full 150 iterations x 4 digits, and the RMSE it would reach is the RMSE
of handdyn's batched GPS, which runs the identical search (only the integrator differs), reported beside it.
A synthetic trial (0.5 deg noise) is used so that the result does not depend on the data files.

    python benchmarks/bench_stage1_fit.py [--budget-iters 3] [--runs 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import handdyn  # noqa: E402,F401
from handdyn.core.anthropometry import hand_segments  # noqa: E402
from handdyn.core.dynamics import ChainParams  # noqa: E402
from handdyn.core.parameters import load_model  # noqa: E402
from handdyn.core.signal import prepare_kinematics  # noqa: E402
from handdyn.parallel import host_threads  # noqa: E402
from handdyn.stage1.actuator import PARAM_NAMES, bounds_array  # noqa: E402
from handdyn.stage1.identify import ActuatorIdentifier  # noqa: E402
from handdyn.stage1.synthetic import make_synthetic_trials, synthetic_kinematics  # noqa: E402
from bench_stage1_sim import _np_fd, np_actuator  # noqa: E402


def baseline_gps(idf, k, cfg, iters):
    """Plain GPS on digit k of a prepared identifier, solve_ivp per poll point; returns (f, sims, seconds)."""
    from scipy.integrate import solve_ivp

    P = idf.problem_
    dt = P.dt
    on = int(idf.onset_index_[idf.digits_[k]])
    th = np.asarray(P.theta[k])[on:]; dth = np.asarray(P.dtheta[k])[on:]
    n = th.shape[0]; T = (n - 1) * dt
    c = ChainParams(*(np.asarray(f)[k] for f in P.chain))
    lo, hi = bounds_array(cfg); llo, lhi = np.log(lo).ravel(), np.log(hi).ravel()
    ig = cfg["initial_guess"]
    x0 = np.array([[float(ig[nm])] * 3 for nm in PARAM_NAMES]).ravel()
    z = (np.log(x0) - llo) / (lhi - llo)

    def obj(zz):
        p = np.exp(llo + zz * (lhi - llo)).reshape(6, 3)
        f = lambda t, y: np.concatenate([y[3:], _np_fd(y[:3], y[3:], np_actuator(t, T, y[:3], y[3:], th[-1], dth[-1], p), c)])
        s = solve_ivp(f, (0, T), np.concatenate([th[0], dth[0]]), method="RK45", rtol=1e-3, atol=1e-3, max_step=dt,
                      t_eval=np.arange(n) * dt)
        if not s.success or s.y.shape[1] != n:
            return np.inf
        return float(np.linalg.norm(np.degrees(np.sqrt(((s.y[:3].T - th) ** 2).mean(0)))))

    basis = np.concatenate([np.eye(18), -np.ones((1, 18))])
    mesh = float(cfg["gps"]["initial_mesh"]); f = obj(z); sims = 1
    t0 = time.perf_counter()
    for _ in range(iters):
        polls = np.clip(z + mesh * basis, 0, 1)
        vals = [obj(p) for p in polls]; sims += len(polls)
        j = int(np.argmin(vals))
        if vals[j] < f:
            z, f, mesh = polls[j], vals[j], mesh * 2
        else:
            mesh *= 0.5
    return f, sims, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--budget-iters", type=int, default=3)
    ap.add_argument("--runs", type=int, default=5, help="timed identifications of handdyn lm (median)")
    a = ap.parse_args(argv)
    model = load_model()
    cfg = model.section("stage1")
    s = make_synthetic_trials(1, seed=5, T_range=(1.0, 1.0), model=model)[0]
    kin = synthetic_kinematics(s, model)
    chain = ChainParams.from_segments(hand_segments(model, 0.19))
    ActuatorIdentifier("lm", model=model).fit(kin, chain)                       # compile
    times = []
    for _ in range(a.runs):
        t0 = time.perf_counter(); lm = ActuatorIdentifier("lm", model=model).fit(kin, chain)
        times.append(time.perf_counter() - t0)
    t_lm = float(np.median(times))
    rm_lm = np.array([f.rmse_deg for f in lm.result_.digits.values()])
    print(f"handdyn lm (default): 4 digits in {t_lm:.2f} s after compilation (median of {a.runs}, "
          f"{min(times):.2f}-{max(times):.2f} s; {host_threads()} host threads); RMSE mean {rm_lm.mean():.3f} "
          f"max {rm_lm.max():.3f} deg; {lm.result_.n_simulations / 4:.0f} simulations per digit")
    print(f"TARGET (issue 22): a 4-digit trial identified in <= 1 s after compilation: "
          f"{t_lm:.2f} s, {'met' if t_lm <= 1.0 else 'not met'}")
    t0 = time.perf_counter(); g = ActuatorIdentifier("gps", model=model).fit(kin, chain); t_g = time.perf_counter() - t0
    rm_g = np.array([f.rmse_deg for f in g.result_.digits.values()])
    it_g = np.mean([f.n_iterations for f in g.result_.digits.values()])
    print(f"handdyn gps (source's method, batched polls): {t_g:.1f} s incl. compilation; RMSE mean {rm_g.mean():.3f} "
          f"max {rm_g.max():.3f} deg; {g.result_.n_simulations / 4:.0f} simulations and {it_g:.0f} iterations per digit")
    f_b, sims_b, t_b = baseline_gps(lm, 0, cfg, a.budget_iters)
    per_iter = t_b / a.budget_iters
    full = per_iter * 150 * 4
    print(f"plain scipy GPS: {a.budget_iters} iterations of one digit in {t_b:.1f} s ({sims_b} solve_ivp runs, "
          f"{t_b / max(sims_b - 1, 1) * 1e3:.1f} ms each); extrapolated to 150 iterations x 4 digits: {full:.0f} s; "
          f"it reaches at best the RMSE of the identical batched GPS above ({rm_g.mean():.3f} deg mean)")
    print(f"RATIO identification wall time, plain scipy GPS / handdyn lm: {full / t_lm:.0f}x "
          f"(lm RMSE {rm_lm.mean():.3f} vs GPS {rm_g.mean():.3f} deg)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
