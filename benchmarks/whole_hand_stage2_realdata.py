"""Stage II with the MCP ab/adduction torque on real recordings (issue 20): the planar seed model on the
12-channel reach-to-grasp files beside the whole hand on the 23-channel files, flexion phases (cut auto),
hand length 181.4 mm, passive MCP torque on, digits 2-5.  Prints the share of digit-frames solved, force
quantiles per tendon and the FDS/FDP switch for both models (docs/whole-hand.md reports the 140-recording
numbers).  Long JAX processes on this 2-core machine can exhaust XLA's code memory: run the 140 recordings
in slices (--start/--stop) and --merge the slices' JSON.

    python benchmarks/whole_hand_stage2_realdata.py --start 0 --stop 50 --json part0.json   # ... 50-100, 100-140
    python benchmarks/whole_hand_stage2_realdata.py --merge part0.json part1.json part2.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HAND_LENGTH_MM = 181.4   # KINE-ADL mean, as the other real-data benchmarks (the data give none)
TENDONS_SHOWN = ("fdp", "fds", "edc", "ri", "ui", "lum", "te", "es")


def measure(r12: Path, r23: Path, start: int, stop: int) -> dict:
    import handdyn as hd
    from handdyn.stage2.forces import OPTIMAL
    from handdyn.stage2.tendons import TENDONS

    seed, whole = hd.load_hand_model(), hd.load_hand_model("whole-hand")
    out = {"planar": [], "whole": []}
    for name in sorted(p.name for p in r12.glob("*.csv"))[start:stop]:
        for key, folder, model, dig in (("planar", r12, seed, [0, 1, 2, 3]), ("whole", r23, whole, [1, 2, 3, 4])):
            tr = hd.read_trial(folder / name, layout=model.layout, hand_length_mm=HAND_LENGTH_MM)
            res = hd.forces(tr, model=model, cut="auto", passive=True)
            tau = np.asarray(hd.inverse(tr, model, cut="auto").tau)[:, dig]
            F, st = np.asarray(res.forces)[:, dig], np.asarray(res.status)[:, dig]
            ok = st == OPTIMAL
            rec = {"name": name, "ok": int(ok.sum()), "frames": int(st.size),
                   "fds_gt_fdp": int((F[..., 1][ok] > F[..., 0][ok]).sum()),
                   "tau_mcp_abs_median": float(np.median(np.abs(tau[..., 1 if key == "whole" else 0])))}
            if key == "whole":
                rec["tau_abd_abs_median"] = float(np.median(np.abs(tau[..., 0])))
            for t in TENDONS_SHOWN:
                v = F[..., TENDONS.index(t)][ok]
                rec[t] = [float(np.percentile(v, 50)), float(np.percentile(v, 95)), float(v.max())] if v.size else None
            out[key].append(rec)
    return out


def report(d: dict) -> None:
    for key in ("planar", "whole"):
        R = d[key]
        ok, fr = sum(r["ok"] for r in R), sum(r["frames"] for r in R)
        print(f"{key}: {len(R)} recordings, digit-frames solved {ok}/{fr} ({100 * ok / fr:.1f} %), "
              f"FDS > FDP in {sum(r['fds_gt_fdp'] for r in R)} frames; median |tau_mcp| "
              f"{np.median([r['tau_mcp_abs_median'] for r in R]):.3g} N m" +
              (f", |tau_abd| {np.median([r['tau_abd_abs_median'] for r in R]):.3g} N m" if key == "whole" else ""))
        for t in TENDONS_SHOWN:
            v = np.array([r[t] for r in R if r[t] is not None])
            print(f"  {t:4s} median {np.median(v[:, 0]):.3f} N, p95 {np.median(v[:, 1]):.3f} N, max {v[:, 2].max():.3f} N")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("../shared/data"))
    ap.add_argument("--start", type=int, default=0)
    ap.add_argument("--stop", type=int, default=140)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--merge", type=Path, nargs="*", default=None)
    a = ap.parse_args()
    if a.merge:
        d = {"planar": [], "whole": []}
        for p in a.merge:
            part = json.loads(p.read_text())
            for k in d:
                d[k] += part[k]
    else:
        r12, r23 = a.data / "reach-to-grasp", a.data / "reach-to-grasp-whole-hand"
        if not (r12.is_dir() and r23.is_dir()):
            raise SystemExit(f"{a.data}: the reach-to-grasp data (12- and 23-channel) are needed")
        d = measure(r12, r23, a.start, a.stop)
        if a.json:
            a.json.write_text(json.dumps(d))
    report(d)


if __name__ == "__main__":
    main()
