"""Time-function families on real reach-to-grasp recordings (../shared/data/reach-to-grasp, validation only),
one family per process so that a long run survives a crash and is resumable (docs/controller.md section 2).

``handdyn compare-time-functions`` fits every family in one process; on a 2-core machine 15 recordings x 3
families take about 45 minutes, and a JAX process that compiles that many kernels can die of exhausted
memory maps.  This script runs the same fits (``compare_families`` over ``prepare_folder``, the command's own
functions and settings) one family at a time, writing ``<work>/fits_<family>.csv``, and skips a family
whose file exists (within a family, each chunk of 4 trials is stored and skipped alike).  ``--baseline DIR`` takes the first family's rows from stored N = 1 fits of
``fits_realdata_all.py`` (identical settings: lm, cut auto, every complete digit) instead of refitting it;
the windows are checked to be the same length.  Then it prints the command's family table.

    python benchmarks/bench_time_functions_realdata.py --data ../shared/data/reach-to-grasp --work tf \
        --glob 's[123]_*_r1.csv' [--baseline fits140] [--json tf.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

import handdyn  # noqa: F401
from handdyn.commands.compare_time_functions import DEFAULT_FAMILIES, compare_families, family_table, prepare_folder
from handdyn.core.atomic import atomic_write
from handdyn.core.parameters import DIGITS, JOINTS
from handdyn.model import load_hand_model
from handdyn.stage1.model_selection import criteria_from_rmse

HAND_LENGTH_MM = 181.4  # KINE-ADL mean; the data give none (as the other real-data benchmarks)


def baseline_rows(prepared, folder: Path, family: str, lowpass_hz: float) -> pd.DataFrame:
    """Rows of ``compare_families`` for ``family`` from stored N = 1 fits (``<stem>.npz``)."""
    rows = []
    for f, trial, kin, sel, digits, _ in prepared:
        z = np.load(folder / f"{f.stem}.npz", allow_pickle=True)
        dt = 1.0 / float(z["fs"])
        frames = int(z["frames"])
        if frames != kin.theta.shape[0]:
            raise SystemExit(f"{f.name}: stored window {frames} frames, prepared {kin.theta.shape[0]}")
        for di in digits:
            rm, nm = np.asarray(z["rmse_deg"][di], float), np.asarray(z["torque_nmse"][di], float)
            ic = criteria_from_rmse(rm[None], [frames], dt, lowpass_hz, 18)
            rows.append({"family": family, "trial": trial.name, "subject": trial.subject, "digit": DIGITS[di],
                         **{f"rmse_{j}": float(v) for j, v in zip(JOINTS, rm)},
                         **{f"nmse_{j}": float(v) for j, v in zip(JOINTS, nm)},
                         "rmse_mean": float(np.mean(rm)), "nmse_max": float(np.max(nm)),
                         "duration_s": (frames - 1) * dt, "n_eff": float(ic["n_eff"]), "aic": float(ic["aic"]),
                         "bic": float(ic["bic"]), "success": bool(np.all(np.isfinite(rm)))})
    return pd.DataFrame(rows)


def fit_family_resumable(prepared, model, family: str, parts: Path, chunk: int = 4) -> pd.DataFrame:
    """``compare_families`` for one family, one chunk of trials at a time (the command's own grouping), each
    chunk stored as ``<parts>/chunk_<k>.csv`` so that a crashed run resumes at the chunk it was in."""
    parts.mkdir(parents=True, exist_ok=True)
    frames = []
    for c in range(0, len(prepared), chunk):
        out = parts / f"chunk_{c // chunk:03d}.csv"
        if not out.exists():
            df = compare_families(prepared[c:c + chunk], model, [family], chunk=chunk)
            atomic_write(out, lambda tmp, df=df: df.to_csv(tmp, index=False))
        print(f"  {family}: {min(c + chunk, len(prepared))}/{len(prepared)} trials", flush=True)
        frames.append(pd.read_csv(out))
    return pd.concat(frames, ignore_index=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=Path("../shared/data/reach-to-grasp"))
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--glob", default="s[123]_*_r1.csv")
    ap.add_argument("--families", default=",".join(DEFAULT_FAMILIES))
    ap.add_argument("--baseline", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    if not a.data.is_dir():
        raise SystemExit(f"{a.data}: no such folder (the reach-to-grasp data are needed)")
    hand = load_hand_model()
    model = hand.parameters
    fams = [f.strip() for f in a.families.split(",") if f.strip()]
    prepared, skipped = prepare_folder(a.data, hand, hand_length=HAND_LENGTH_MM, cut="auto", select=False,
                                       glob=a.glob)
    lowpass = float(model.section("preprocessing")["lowpass_hz"])
    a.work.mkdir(parents=True, exist_ok=True)
    frames = []
    for i, fam in enumerate(fams):
        out = a.work / f"fits_{fam}.csv"
        if not out.exists():
            if i == 0 and a.baseline is not None:
                df = baseline_rows(prepared, a.baseline, fam, lowpass)
            else:
                df = fit_family_resumable(prepared, model, fam, a.work / fam)
            atomic_write(out, lambda tmp: df.to_csv(tmp, index=False))
        frames.append(pd.read_csv(out))
    df = pd.concat(frames, ignore_index=True)
    tab = family_table(df, float(model.section("stage1")["torque_nmse_tol"]))
    pd.set_option("display.width", 200)
    print(tab.to_string(index=False))
    # paired per digit-trial against the first family
    ref = df[df["family"] == fams[0]].set_index(["trial", "digit"])["rmse_mean"]
    paired = {}
    for fam in fams[1:]:
        d = df[df["family"] == fam].set_index(["trial", "digit"])["rmse_mean"] - ref
        d = d.dropna()
        paired[fam] = {"mean_deg": float(d.mean()), "median_deg": float(d.median()),
                       "share_lower": float((d < 0).mean()), "n": int(len(d))}
        print(f"{fam} - {fams[0]}: mean {d.mean():+.2f} deg, median {d.median():+.2f}, lower in {100 * (d < 0).mean():.0f} %")
    if a.json:
        atomic_write(a.json, json.dumps({"table": tab.to_dict("records"), "paired": paired,
                                         "n_trials": len(prepared), "skipped": skipped,
                                         "baseline": str(a.baseline) if a.baseline else None}, indent=1))


if __name__ == "__main__":
    main()
