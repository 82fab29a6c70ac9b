"""Benchmark (issue 2 item 7): inverse dynamics of 10,000 frames x 4 digits.

handdyn's jitted, batched closed form against a Python loop over Pinocchio's RNEA and one over MuJoCo's
``mj_inverse`` (the peers' per-state APIs), all in the same run on the same random states.  A frame is one
time sample of all four digits (12 joints).  Prints frames/s of each and the ratios; target: handdyn at least
10x Pinocchio.  The engines are optional: a missing one is reported and skipped.

    python benchmarks/bench_inverse_dynamics.py [--frames 10000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import peers  # noqa: E402

import jax  # noqa: E402

from handdyn.core.anthropometry import hand_segments  # noqa: E402
from handdyn.core.dynamics import ChainParams, inverse_dynamics  # noqa: E402
from handdyn.core.parameters import load_model  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5,
                    help="interleaved timing rounds (each: 5 handdyn calls, 1 loop of each peer); medians")
    args = ap.parse_args(argv)

    n = args.frames
    rng = np.random.default_rng(0)
    q = np.deg2rad(rng.uniform(-30, 120, (n, 4, 3)))
    v = rng.uniform(-20, 20, (n, 4, 3))
    a = rng.uniform(-2000, 2000, (n, 4, 3))
    p = ChainParams.from_segments(hand_segments(load_model(), 0.19))

    print(f"inverse dynamics, {n} frames x 4 digits (float64, {jax.devices()[0].platform})")
    f = jax.jit(inverse_dynamics)
    qj, vj, aj = (jax.device_put(x) for x in (q, v, a))
    tau = np.asarray(f(qj, vj, aj, p).block_until_ready())  # warm-up: compile

    def peer_loop(build, call):
        models = [build(*peers.digit_params(p, d)) for d in range(4)]
        out = np.empty((n, 4, 3))

        def run():
            for d, (model, data) in enumerate(models):
                qd, vd, ad = q[:, d], v[:, d], a[:, d]
                for i in range(n):
                    out[i, d] = call(model, data, qd[i], vd[i], ad[i])

        return run, out

    methods = {"handdyn (jit, batched)": lambda: f(qj, vj, aj, p).block_until_ready(),
               # including the host -> device copy of numpy inputs and the copy back, as a caller sees it
               "handdyn incl. numpy in/out": lambda: np.asarray(f(q, v, a, p))}
    outputs = {}
    for label, module, build, call in (("Pinocchio rnea loop", "pinocchio", peers.pinocchio_chain,
                                        peers.pin_inverse),
                                       ("MuJoCo mj_inverse loop", "mujoco", peers.mujoco_chain,
                                        peers.mj_inverse)):
        try:
            __import__(module)
        except ImportError:
            print(f"  {label}: skipped ({module} not installed)")
            continue
        methods[label], outputs[label] = peer_loop(build, call)
    # Interleaved rounds (every method once per round, medians over rounds): on a shared machine the load
    # changes from second to second, and the ratio must compare like with like.
    times: dict[str, list[float]] = {k: [] for k in methods}
    for _ in range(args.repeats):
        for label, fn in methods.items():
            reps = 1 if label in outputs else 5
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            times[label].append((time.perf_counter() - t0) / reps)
    for label, out in outputs.items():
        err = np.max(np.abs(out - tau)) / np.max(np.abs(out))
        print(f"  ({label}: max relative difference to handdyn {err:.1e})")
    rows = [(label, statistics.median(ts)) for label, ts in times.items()]
    t_ours, t_ours_np = rows[0][1], rows[1][1]

    print(f"{'method':<28}{'time (ms)':>12}{'frames/s':>14}{'time / handdyn time':>22}")
    for label, t in rows:
        print(f"{label:<28}{1e3 * t:>12.3f}{n / t:>14.3g}{t / t_ours:>22.1f}")
    for label, t in rows[2:]:
        print(f"speed-up of handdyn over {label}: {t / t_ours:.0f}x "
              f"(incl. numpy in/out {t / t_ours_np:.0f}x)")
    if len(rows) > 2 and rows[2][0].startswith("Pinocchio"):
        ok = rows[2][1] / t_ours >= 10
        print(f"target >= 10x Pinocchio: {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
