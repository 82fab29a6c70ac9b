"""Benchmark (issue 19 item 2): the generic serial-chain dynamics against the closed-form planar kernel.

Baseline: ``handdyn.core.dynamics`` (closed form, the production kernel).  Candidate: ``handdyn.core.chain``
on ``planar_chain`` of the same hand (the same digits, the same equations).  Inverse dynamics and forward
dynamics of ``--frames`` frames x 4 digits, both jitted and warm, measured in the same run on the same random
states in interleaved rounds (medians), CPU time per call.  Prints each time and the ratio generic / closed
form (> 1: the generic path is slower), and the largest relative difference of the results.

    python benchmarks/bench_chain_dynamics.py [--frames 1000] [--repeats 7] [--calls 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import handdyn  # noqa: F401  (JAX configuration: float64)
from handdyn.core import chain, dynamics
from handdyn.core.anthropometry import hand_segments
from handdyn.core.parameters import load_model


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=7, help="interleaved timing rounds; medians")
    ap.add_argument("--calls", type=int, default=20, help="calls per method per round")
    args = ap.parse_args(argv)

    n = args.frames
    rng = np.random.default_rng(0)
    q, v, a, t = (jax.device_put(x) for x in (np.deg2rad(rng.uniform(-30, 120, (n, 4, 3))),
                                                rng.uniform(-20, 20, (n, 4, 3)),
                                                rng.uniform(-2000, 2000, (n, 4, 3)),
                                                rng.uniform(-5e-3, 5e-3, (n, 4, 3))))
    p = dynamics.ChainParams(*(jnp.asarray(f) for f in
                               dynamics.ChainParams.from_segments(hand_segments(load_model(), 0.19))))
    c = chain.planar_chain(p)

    cases = {
        "inverse dynamics": ((jax.jit(dynamics.inverse_dynamics), (q, v, a, p)),
                             (jax.jit(chain.inverse_dynamics), (q, v, a, c))),
        "forward dynamics": ((jax.jit(dynamics.forward_dynamics), (q, v, t, p)),
                             (jax.jit(chain.forward_dynamics), (q, v, t, c))),
    }
    print(f"{n} frames x 4 digits, float64, {jax.devices()[0].platform}, jit, warm; "
          f"baseline: handdyn.core.dynamics (closed form)")
    for label, ((f_ref, x_ref), (f_gen, x_gen)) in cases.items():
        r_ref = np.asarray(f_ref(*x_ref).block_until_ready())  # compile (warm-up)
        r_gen = np.asarray(f_gen(*x_gen).block_until_ready())
        err = np.max(np.abs(r_gen - r_ref)) / np.max(np.abs(r_ref))
        times = {"closed form": [], "generic": []}
        for _ in range(args.repeats):
            for name, (f, x) in (("closed form", (f_ref, x_ref)), ("generic", (f_gen, x_gen))):
                t0 = time.perf_counter()
                for _ in range(args.calls):
                    f(*x).block_until_ready()
                times[name].append((time.perf_counter() - t0) / args.calls)
        t_ref, t_gen = (statistics.median(times[k]) for k in ("closed form", "generic"))
        print(f"  {label:<18} closed form {1e3 * t_ref:8.3f} ms   generic {1e3 * t_gen:8.3f} ms   "
              f"ratio generic/closed form {t_gen / t_ref:6.2f}   (max rel. difference {err:.1e})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
