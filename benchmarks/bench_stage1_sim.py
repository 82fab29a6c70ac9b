"""Forward-simulation throughput of Stage I (issue 3, benchmark a).

Same run, same machine: 1,000 digits with random plausible actuator parameters (the synthetic generator's
prior), 1 s of movement sampled at 120 Hz, simulated

* batched by handdyn (ROS34PW2, 2 substeps per frame, jit + vmap), after compilation;
* by a plain scipy loop, ``solve_ivp(RK45, rtol = atol = 1e-3, max_step = 1/120)`` (the source's ode45
  settings), on a subsample, extrapolated to 1,000;
* by MuJoCo stepping the same chain (MJCF from benchmarks/peers.py, integrator implicitfast, timestep
  ``--mj-dt``), the actuator torque written to ``qfrc_applied`` before every step, on a subsample,
  extrapolated (a Python call per step: this measures Python, not MuJoCo);
* by MuJoCo running the actuator law itself in C, the fair baseline (issue 22 item 5): two affine-gain
  ``general`` actuators per joint (force = ctrl x (-Kp (theta - theta_end) - Kd dtheta), as
  ``handdyn model export`` writes them), ctrl the precomputed activations q(t) and s(t/T), every digit its
  own model, all stepped by ``mujoco.rollout`` on ``--mj-threads`` threads, ``--mj-batch`` digits
  extrapolated to ``--n``.

Prints digit-simulations per second, digit-steps per second (integrator steps x digits), simulated
digit-seconds per wall second, the ratios, and each method's max deviation from handdyn (deg).

    python benchmarks/bench_stage1_sim.py [--n 1000] [--sub 10] [--mj-dt 1e-4] [--mj-integrator implicitfast]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import handdyn  # noqa: E402,F401
from handdyn.core.anthropometry import hand_segments  # noqa: E402
from handdyn.core.dynamics import ChainParams, forward_dynamics  # noqa: E402
from handdyn.core.parameters import load_model  # noqa: E402
from handdyn.stage1.actuator import actuator_torque  # noqa: E402
from handdyn.stage1.simulate import Boundary, _step_schedule, simulate  # noqa: E402
from handdyn.stage1.synthetic import _draw, effective_inertia  # noqa: E402

DT = 1.0 / 120.0


def np_actuator(t, T, th, w, the, we, p):
    x = p[4] * max(t, 0.0)
    q = 1.0 - (1.0 + x + 0.5 * x * x) * np.exp(-x)
    u = min(max(t / T, 0.0), 1.0)
    s = p[5] * u ** (p[5] - 1.0) if u > 0 else (p[5] if np.all(p[5] == 1) else 0.0 * p[5])
    d, dd = th - the, w - we
    return -q * (p[0] * d + p[2] * dd) - s * (p[1] * d + p[3] * dd)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--sub", type=int, default=10)
    ap.add_argument("--mj-dt", type=float, default=1e-4)
    ap.add_argument("--mj-integrator", default="implicitfast", help="integrator of the rollout baseline")
    ap.add_argument("--mj-batch", type=int, default=20, help="digits stepped by mujoco.rollout (extrapolated)")
    ap.add_argument("--mj-threads", type=int, default=2)
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    model = load_model()
    chains = ChainParams.from_segments(hand_segments(model, 0.19))
    N = a.n
    dig = np.arange(N) % 4
    ch = ChainParams(*(jnp.asarray(np.asarray(f)[dig]) for f in chains))
    th0 = np.radians(rng.uniform(0, 15, (N, 3)))
    the = th0 + np.radians(rng.uniform(30, 70, (N, 3)) * np.array([1, 1, 0.6]))
    T = 1.0
    params = _draw(rng, effective_inertia(ch, th0, the), np.full(N, T))
    n = int(T / DT) + 1
    z = jnp.zeros((N, 3))
    bd = Boundary(jnp.asarray(th0), z, jnp.asarray(the), z, jnp.asarray(T))
    sim = simulate(params, ch, bd, DT, n); sim.theta.block_until_ready()          # compile
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        sim = simulate(params, ch, bd, DT, n); sim.theta.block_until_ready()
    t_ours = (time.perf_counter() - t0) / reps
    steps_ours = len(_step_schedule(n, 2, 8)[1])
    ours = np.asarray(sim.theta)
    print(f"handdyn batched: {N} digits x {n} frames in {t_ours:.3f} s -> {N / t_ours:,.0f} digit-sims/s, "
          f"{N * steps_ours / t_ours:,.0f} digit-steps/s ({steps_ours} steps per digit), "
          f"{N * T / t_ours:,.0f} digit-s/s")

    # scipy RK45 with the source's ode45 settings
    from scipy.integrate import solve_ivp

    sub = rng.choice(N, a.sub, replace=False)
    t0 = time.perf_counter(); dev_sp = 0.0; nfev = 0; fails = 0
    for i in sub:
        c = ChainParams(*(np.asarray(f)[i] for f in ch))
        cj = ChainParams(*(jnp.asarray(f) for f in c))
        fd = jax.jit(lambda th, w, tau: forward_dynamics(th, w, tau, cj))

        def f(t, y, i=i, c=c):
            th, w = y[:3], y[3:]
            tau = np_actuator(t, T, th, w, the[i], np.zeros(3), params[i])
            return np.concatenate([w, _np_fd(th, w, tau, c)])
        sol = solve_ivp(f, (0, T), np.concatenate([th0[i], np.zeros(3)]), method="RK45", rtol=1e-3, atol=1e-3,
                        max_step=DT, t_eval=np.arange(n) * DT)
        nfev += sol.nfev
        if sol.success and sol.y.shape[1] == n:
            dev_sp = max(dev_sp, float(np.degrees(np.abs(sol.y[:3].T - ours[i])).max()))
        else:
            fails += 1
    t_sp = (time.perf_counter() - t0) / a.sub
    print(f"scipy RK45 (ode45 settings) loop: {t_sp * 1e3:.1f} ms per digit ({nfev / a.sub:.0f} RHS evals), "
          f"extrapolated {t_sp * N:.1f} s for {N}; {fails} of {a.sub} failed; max deviation {dev_sp:.3f} deg")

    # MuJoCo
    import mujoco
    from peers import mujoco_chain

    t0 = time.perf_counter(); dev_mj = 0.0; nsteps = int(round(T / a.mj_dt)); every = int(round(DT / a.mj_dt))
    diverged = 0
    for i in sub:
        c = [np.asarray(f)[i] for f in ch]
        m, d = mujoco_chain(*c, timestep=a.mj_dt, integrator="implicitfast")
        d.qpos[:] = th0[i]; d.qvel[:] = 0.0
        out = [d.qpos.copy()]
        for k in range(nsteps):
            d.qfrc_applied[:] = np_actuator(d.time, T, d.qpos, d.qvel, the[i], np.zeros(3), params[i])
            mujoco.mj_step(m, d)
            if (k + 1) % every == 0:
                out.append(d.qpos.copy())
        out = np.array(out)
        if np.isfinite(out).all():
            dev_mj = max(dev_mj, float(np.degrees(np.abs(out[:n] - ours[i, :len(out)])).max()))
        else:
            diverged += 1
    t_mj = (time.perf_counter() - t0) / a.sub
    print(f"MuJoCo implicitfast dt={a.mj_dt:g} s: {t_mj * 1e3:.1f} ms per digit ({nsteps} steps), "
          f"{nsteps / t_mj:,.0f} digit-steps/s, extrapolated {t_mj * N:.1f} s for {N}; {diverged} diverged; "
          f"max deviation {dev_mj:.3f} deg")
    # MuJoCo running the actuator law itself in C (issue 22 item 5), at the loop's step and 10x finer: the
    # held activations make its error first order in the step, so equal accuracy needs the finer one
    for dt_mj in (a.mj_dt, a.mj_dt / 10):
        per, dev, div, t_setup = mujoco_rollout_baseline(ch, params, th0, the, T, n, ours, dt_mj,
                                                         a.mj_integrator, min(a.mj_batch, N), a.mj_threads)
        print(f"MuJoCo actuator law in C ({a.mj_integrator}, dt={dt_mj:g} s, mujoco.rollout, {a.mj_threads} threads): "
              f"{per * 1e3:.2f} ms per digit ({min(a.mj_batch, N)} digits; model building and activations "
              f"{t_setup:.2f} s, not counted), extrapolated {per * N:.2f} s for {N}; {div} diverged; max deviation "
              f"{dev:.3f} deg")
        print(f"RATIO simulation throughput handdyn / MuJoCo rollout with the actuator in C, dt={dt_mj:g} s "
              f"(max deviation {dev:.3f} deg): {per * N / t_ours:.1f}x")
    print(f"RATIO simulation throughput handdyn / scipy-RK45 loop: {t_sp * N / t_ours:.0f}x")
    print(f"RATIO simulation throughput handdyn / MuJoCo Python-stepped loop: {t_mj * N / t_ours:.1f}x "
          f"(digit-steps/s: handdyn {N * steps_ours / t_ours:,.0f} vs MuJoCo {nsteps / t_mj:,.0f})")
    return 0


def mujoco_rollout_baseline(ch, params, th0, the, T, n, ours, dt_mj, integrator, B, threads):
    """(seconds per digit, max deviation from handdyn (deg), diverged digits, setup seconds) of MuJoCo running
    the Stage I actuator law in C on the first ``B`` digits: two affine-gain general actuators per joint
    (:func:`handdyn.model.export.stage1_actuators_mjcf`), ctrl = the activations q(t), s(t/T) at each step's
    midpoint (held over the step: a first-order error in ``dt_mj``), one model per digit, all stepped by
    ``mujoco.rollout`` on ``threads`` threads."""
    import mujoco
    from mujoco import rollout
    from peers import mujoco_mjcf

    from handdyn.model.export import stage1_actuators_mjcf
    from handdyn.stage1.actuator import activations

    nsteps = int(round(T / dt_mj)); every = int(round(DT / dt_mj))
    t_mid = (np.arange(nsteps) + 0.5) * dt_mj
    t0 = time.perf_counter()
    models, s0 = [], []
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    for i in range(B):
        c = [np.asarray(f)[i] for f in ch]
        act = stage1_actuators_mjcf(("mcp", "pip", "dip"), params[i], the[i], np.zeros(3))
        m = mujoco.MjModel.from_xml_string(mujoco_mjcf(*c, timestep=dt_mj, integrator=integrator).replace(
            "</mujoco>", f"<actuator>{act}</actuator></mujoco>"))
        d = mujoco.MjData(m)
        d.qpos[:] = th0[i]
        st = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, st, spec)
        models.append(m); s0.append(st)
    q, s = (np.asarray(v) for v in activations(jnp.asarray(t_mid)[:, None, None], T, jnp.asarray(params[:B]), "gamma"))
    ctrl = np.zeros((B, nsteps, 6))
    ctrl[..., 0::2], ctrl[..., 1::2] = np.moveaxis(q, 0, 1), np.moveaxis(s, 0, 1)   # flexor, extensor per joint
    t_setup = time.perf_counter() - t0
    threads = max(1, min(threads, B))
    datas = [mujoco.MjData(models[0]) for _ in range(threads)]
    rollout.rollout(models[:threads], datas, np.stack(s0[:threads]), ctrl[:threads, :10])      # warm-up
    t0 = time.perf_counter()
    state, _ = rollout.rollout(models, datas, np.stack(s0), ctrl)
    t_ro = time.perf_counter() - t0
    traj = np.concatenate([th0[:B, None], state[:, every - 1::every, 1:4]], axis=1)[:, :n]
    dev = float(np.degrees(np.nanmax(np.abs(traj - ours[:B, :traj.shape[1]]))))
    return t_ro / B, dev, int((~np.isfinite(traj).all(axis=(1, 2))).sum()), t_setup


def _np_fd(th, w, tau, c):
    """Numpy forward dynamics (same closed form as handdyn.core.dynamics) for the scipy baseline."""
    from handdyn.core.planar import mass_coefficients

    k11, k22, k33, a, b, cc = (float(x) for x in mass_coefficients(c))
    c2, c3, c23 = np.cos(th[1]), np.cos(th[2]), np.cos(th[1] + th[2])
    s2, s3, s23 = np.sin(th[1]), np.sin(th[2]), np.sin(th[1] + th[2])
    m11 = k11 + 2 * a * c2 + 2 * b * c23 + 2 * cc * c3
    m12 = k22 + a * c2 + b * c23 + 2 * cc * c3
    m13 = k33 + b * c23 + cc * c3
    m22 = k22 + 2 * cc * c3
    m23 = k33 + cc * c3
    M = np.array([[m11, m12, m13], [m12, m22, m23], [m13, m23, k33]])
    w1, w2, w3 = w
    A = a * s2 + b * s23
    B = b * s23 + cc * s3
    h1 = -A * (2 * w1 * w2 + w2**2) - B * (2 * w1 * w3 + 2 * w2 * w3 + w3**2)
    h2 = A * w1**2 - cc * s3 * (2 * w1 * w3 + 2 * w2 * w3 + w3**2)
    h3 = B * w1**2 + cc * s3 * (2 * w1 * w2 + w2**2)
    return np.linalg.solve(M, -np.array([h1, h2, h3]) + tau)


if __name__ == "__main__":
    sys.exit(main())
