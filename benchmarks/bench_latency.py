"""Whole-process latency of the CLI against OpenSim's inverse dynamics (issue 22, item 1).

Times whole processes, as a user starts them: ``handdyn --help``, ``inverse`` (with its figure, and
``--no-figure``), ``fit`` (the 4 digits) and ``forces`` (each also ``--no-figure``) and ``report`` on the bundled example, each a median
of ``--runs`` (5) rounds after one warm-up run, with the minimum and maximum (a round runs every command once).  Beside them, the named baseline measured in the same run: a Python process that
imports OpenSim, builds a 3-link planar finger (the index finger of the bundled example, its segments from
handdyn's anthropometry, written out beforehand), runs ``InverseDynamicsTool`` on the example's index
angles (a .mot written beforehand) and writes the result.  Ratios to it are the targets of issue 22 (warm
machine): ``--help`` 1.7x, ``inverse`` 3.5x, ``forces`` 7x, ``fit`` 10x, ``report`` 7x.

The commands run with Python's bytecode cache on (``PYTHONDONTWRITEBYTECODE`` removed from their
environment), as a user's interpreter has it.

``--cold`` also times the first run of each command with an empty JAX compilation cache (a new user after
install; one run each, the warm-up then fills the cache).

    python benchmarks/bench_latency.py [--runs 5] [--cold] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {"--help": 1.7, "inverse": 3.5, "inverse --no-figure": 3.5, "forces": 7.0, "forces --no-figure": 7.0,
           "fit": 10.0, "fit --no-figure": 10.0, "report": 7.0}

OPENSIM_SCRIPT = r'''
import sys, json
import opensim as osim
spec = json.load(open(sys.argv[1]))
m = osim.Model()
m.setName("finger")
m.setGravity(osim.Vec3(0, 0, 0))
parent = m.getGround()
offset = osim.Vec3(0, 0, 0)
for k, (L, mass, c, I) in enumerate(zip(spec["length"], spec["mass"], spec["com"], spec["inertia"])):
    b = osim.Body(f"seg{k}", mass, osim.Vec3(c, 0, 0), osim.Inertia(I / 10, I, I))
    m.addBody(b)
    j = osim.PinJoint(spec["joints"][k], parent, offset, osim.Vec3(0, 0, 0), b, osim.Vec3(0, 0, 0),
                      osim.Vec3(0, 0, 0))
    m.addJoint(j)
    parent, offset = b, osim.Vec3(L, 0, 0)
m.finalizeConnections()
m.initSystem()
tool = osim.InverseDynamicsTool()
tool.setModel(m)
tool.setCoordinatesFileName(sys.argv[2])
tool.setLowpassCutoffFrequency(6.0)
tool.setResultsDir(sys.argv[3])
tool.setOutputGenForceFileName("id.sto")
ex = osim.ArrayStr(); ex.append("Muscles"); tool.setExcludedForces(ex)
tool.setStartTime(spec["t0"]); tool.setEndTime(spec["t1"])
tool.run()
'''


def timed(cmd, env=None, cwd=None) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({r.returncode}): {r.stderr[-800:]}")
    return dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--cold", action="store_true", help="also the first runs with an empty compilation cache")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import numpy as np

    import handdyn
    from handdyn.core.io import read_trial, write_mot
    from handdyn.model import load_hand_model

    exe = [sys.executable, "-m", "handdyn.cli"]
    data = Path(handdyn.__file__).parent / "data"
    trial = data / "example_grasp.csv"
    work = Path(tempfile.mkdtemp(prefix="handdyn-latency-"))
    # the baseline's inputs, prepared outside its timing: the index finger's segments and angles
    tr = read_trial(trial)
    hand = load_hand_model(None)
    seg = hand.segment_arrays(hand.chain("index"), tr.hand_length_m)
    spec = {"length": seg["length"].tolist(), "mass": seg["mass"].tolist(), "com": seg["com_distance"].tolist(),
            "inertia": seg["transverse_inertia"].tolist(), "joints": ["index_mcp", "index_pip", "index_dip"]}
    # the example's index angles on a uniform 100 Hz grid, the first 1.5 s (150 frames)
    t = np.arange(150) / 100.0
    cols = tr.angles_deg_table()
    mot = {f"index_{j}": np.interp(t, tr.time, cols[f"index_{j}"]) for j in ("mcp", "pip", "dip")}
    write_mot(work / "index.mot", t, mot, in_degrees=True, name="index", force=True)
    spec.update(t0=float(t[0]), t1=float(t[-1]))
    (work / "spec.json").write_text(json.dumps(spec))
    (work / "osim.py").write_text(OPENSIM_SCRIPT)
    (work / "osim_out").mkdir()

    fit_dir = work / "fit"
    commands = {
        "OpenSim ID (baseline)": [sys.executable, str(work / "osim.py"), str(work / "spec.json"),
                                  str(work / "index.mot"), str(work / "osim_out")],
        "--help": exe + ["--help"],
        "inverse": exe + ["-q", "inverse", str(trial), "-o", str(work / "inv"), "--force"],
        "inverse --no-figure": exe + ["-q", "inverse", str(trial), "-o", str(work / "inv2"), "--force",
                                      "--no-figure"],
        "fit": exe + ["-q", "fit", str(trial), "-o", str(fit_dir), "--force"],
        "fit --no-figure": exe + ["-q", "fit", str(trial), "-o", str(work / "fit2"), "--force", "--no-figure"],
        "forces": exe + ["-q", "forces", str(trial), "-o", str(work / "frc"), "--force"],
        "forces --no-figure": exe + ["-q", "forces", str(trial), "-o", str(work / "frc2"), "--force",
                                     "--no-figure"],
        "report": exe + ["-q", "report", str(fit_dir), "-o", str(work / "report.html"), "--force"],
    }
    env = dict(os.environ)
    # Python's own cache counts among the warm caches: a user's interpreter writes the bytecode of the
    # modules it imports (pip compiles an installed package's at install), and with an editable install the
    # first run writes handdyn's.  A machine that sets PYTHONDONTWRITEBYTECODE (this project's sandbox does)
    # would compile every handdyn module from source in every run: 0.1-0.3 s of each command (measured
    # alternated, stop 44), a cost no user's Python pays and OpenSim's installed modules never pay either.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    results = {}
    if a.cold:
        cold_env = dict(env, HANDDYN_JAX_CACHE=str(work / "empty-cache"))
        for name, cmd in commands.items():
            if name.startswith("OpenSim"):
                continue
            results.setdefault(name, {})["cold_s"] = timed(cmd, cold_env)
    for name, cmd in commands.items():
        timed(cmd, env)                                   # warm-up (fills the caches)
    # rounds: every command once per round, so that a drift of the machine's speed during the run (35 %
    # within one session, seen) moves the baseline with the commands instead of between them
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(a.runs):
        for name, cmd in commands.items():
            times[name].append(timed(cmd, env))
    for name, ts in times.items():
        results.setdefault(name, {}).update(median_s=statistics.median(ts), min_s=min(ts), max_s=max(ts))
    base = results["OpenSim ID (baseline)"]["median_s"]
    print(f"{'command':24s} {'median s':>9s} {'min':>7s} {'max':>7s} {'x OpenSim':>10s} {'target':>7s}"
          + ("  cold s" if a.cold else ""))
    for name, r in results.items():
        ratio = r["median_s"] / base
        r["ratio"] = ratio
        tgt = TARGETS.get(name)
        r["target_ratio"] = tgt
        r["meets_target"] = None if tgt is None else bool(ratio <= tgt)
        print(f"{name:24s} {r['median_s']:9.2f} {r['min_s']:7.2f} {r['max_s']:7.2f} {ratio:10.2f} "
              f"{'' if tgt is None else f'{tgt:g}x':>7s}" + (f"  {r['cold_s']:6.1f}" if 'cold_s' in r else ""))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
