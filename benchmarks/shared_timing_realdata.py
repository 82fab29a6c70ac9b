"""The shared-timing hypothesis (issue 23) on the real reach-to-grasp recordings (../shared/data/reach-to-grasp,
validation only): the four digits of a hand share one onset and their time functions, each digit keeps its
gains (:mod:`handdyn.stage1.shared_timing`).  No population is learned, so there is nothing to hold out:
every hand is fitted on its own.

    python benchmarks/shared_timing_realdata.py --work /tmp/st35 [--glob '*_r1.csv'] [--json out.json]

Inputs per hand (every number fitted or taken from the recording counts): the fitted inputs (2J + 4DJ = 54
with alpha, beta per joint position; 2 + 4DJ = 50 with one alpha, beta for the hand), the shared onset (1),
the four window ends (4), the recorded start and end angles and velocities (48).  Results per subject are
stored in ``--work`` (the run resumes); the summary gives the grand-mean RMSE (mean over digit-trials and
joints), the median digit RMSE and the mean BIC per hand (:func:`handdyn.stage1.model_selection.criteria_from_rmse`
over the whole analysis window).  Hand length 181.4 mm, cut "auto", as the other real-data benchmarks.

``--delta-bic-from benchmarks/results/population_realdata_r1.json`` adds ΔBIC against the full Stage I fits
without refitting them: it refits the kinematic baseline rows of that table (no simulation; the windows do
not depend on the onsets), checks that they reproduce its grand means, and takes the full fits' mean BIC
per hand as the baseline's mean BIC less its stored ΔBIC (every baseline k must give the same value).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import handdyn  # noqa: F401
from handdyn.core.anthropometry import trial_chain
from handdyn.core.io import find_trials, read_trial
from handdyn.core.parameters import load_model
from handdyn.stage1.model_selection import criteria_from_rmse
from handdyn.stage1.selection import fit_window
from handdyn.stage1.shared_timing import SharedTimingIdentifier, inputs_per_hand

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "reach-to-grasp"
HAND_MM = 181.4


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--glob", default="*_r1.csv")
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--variants", default="joint,hand", help="joint: alpha, beta per joint position; hand: one pair")
    ap.add_argument("--strokes", type=int, default=1,
                    help="strokes per digit N (the extra strokes' onsets and durations shared by the digits)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--delta-bic-from", type=Path, default=None,
                    help="population_realdata JSON whose kinematic-baseline rows give the full fits' mean BIC")
    a = ap.parse_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    model = load_model()
    files = sorted(f for f in find_trials(a.data) if f.match(a.glob))
    subjects = sorted({f.stem.split("_")[0] for f in files})
    summary = {}
    for variant in a.variants.split(","):
        by_joint = variant == "joint"
        tag = variant if a.strokes == 1 else f"{variant}-strokes{a.strokes}"
        for s in subjects:
            out = a.work / f"{tag}_{s}.json"
            if out.exists():
                continue
            t0 = time.perf_counter()
            mine = [f for f in files if f.stem.split("_")[0] == s]
            kins, chains = [], []
            for f in mine:
                tr = read_trial(f, hand_length_mm=HAND_MM)
                kin, _, _ = fit_window(tr, model, "auto", None)
                kins.append(kin); chains.append(trial_chain(model, tr)[1])
            fits = SharedTimingIdentifier(by_joint, n_strokes=a.strokes, model=model).fit_many(kins, chains)
            rec = {"variant": tag, "subject": s, "recordings": [f.stem for f in mine],
                   "strokes": [f.strokes_.tolist() for f in fits],
                   "single_stroke_rmse_deg": [f.single_stroke_rmse_deg_.tolist() for f in fits],
                   "rmse_deg": [f.rmse_deg_.tolist() for f in fits],
                   "torque_nmse": [f.torque_nmse_.tolist() for f in fits],
                   "onset": [int(f.onset_index_[0]) for f in fits], "n_inputs_fitted": fits[0].n_inputs_,
                   "frames": [f.n_frames_.tolist() for f in fits], "dt": float(1.0 / kins[0].fs),
                   "cutoff_hz": float(kins[0].info["lowpass_hz"]), "wall_s": time.perf_counter() - t0}
            tmp = out.with_suffix(".part")
            tmp.write_text(json.dumps(rec))
            tmp.replace(out)
            print(f"{tag} {s}: {len(mine)} hands, RMSE {np.mean(rec['rmse_deg']):.2f} deg "
                  f"({rec['wall_s']:.0f} s)", flush=True)
        recs = [json.loads(p.read_text()) for p in sorted(a.work.glob(f"{tag}_s*.json"))]
        if not recs:
            continue
        rm = np.concatenate([np.asarray(r["rmse_deg"]) for r in recs])         # (hands, 4, 3)
        n_in = inputs_per_hand(4, 3, by_joint, a.strokes)
        bic = np.concatenate([[criteria_from_rmse(np.asarray(h), np.asarray(fr), r["dt"], r["cutoff_hz"], n_in)["bic"]
                               for h, fr in zip(r["rmse_deg"], r["frames"])] for r in recs])
        summary[tag] = {"hands": int(len(rm)), "inputs_fitted": int(recs[0]["n_inputs_fitted"]),
                            "inputs_per_hand": int(n_in), "grand_mean_rmse_deg": float(rm.mean()),
                            "median_digit_rmse_deg": float(np.median(rm.mean(axis=2))),
                            "per_joint_mean_deg": rm.mean(axis=(0, 1)).tolist(),
                            "per_digit_mean_deg": rm.mean(axis=(0, 2)).tolist(),
                            "mean_bic_per_hand": float(bic.mean()),
                            # the N = 1 fits the strokes started from (the same hands and windows)
                            "single_stroke_grand_mean_rmse_deg": float(np.mean(np.concatenate(
                                [np.asarray(r["single_stroke_rmse_deg"]) for r in recs]))) if all(
                                "single_stroke_rmse_deg" in r for r in recs) else None,
                            "wall_s": float(sum(r["wall_s"] for r in recs))}
        e = summary[tag]
        print(f"{tag}: {e['hands']} hands, {e['inputs_per_hand']} inputs per hand ({e['inputs_fitted']} fitted), "
              f"grand mean {e['grand_mean_rmse_deg']:.2f} deg, median digit {e['median_digit_rmse_deg']:.2f}, "
              f"per joint {np.round(e['per_joint_mean_deg'], 2).tolist()}, mean BIC {e['mean_bic_per_hand']:.1f}")
    if a.delta_bic_from is not None:
        full = full_fits_mean_bic(json.loads(a.delta_bic_from.read_text()), files, model)
        for e in summary.values():
            e["full_fits_mean_bic_per_hand"] = full
            e["delta_bic_vs_full_mean_per_hand"] = e["mean_bic_per_hand"] - full
        print("full fits' mean BIC per hand", round(full, 2), {v: round(e["delta_bic_vs_full_mean_per_hand"], 1)
                                                                for v, e in summary.items()})
    if a.json is not None:
        a.json.write_text(json.dumps(summary, indent=1))


def full_fits_mean_bic(pop: dict, files, model) -> float:
    """The full Stage I fits' mean BIC per hand behind a population_realdata table, from its kinematic-baseline
    rows: each refitted here (leave-one-subject-out, as there) must reproduce the stored grand mean to 1e-9
    relative, and mean BIC(baseline) - ΔBIC(baseline) must agree across k to 1e-6."""
    from handdyn.analysis.kinematic_baseline import MinimumJerkSynergies
    from handdyn.stage1.central import prepare_each

    kins, chains = [], []
    for f in files:
        tr = read_trial(f, hand_length_mm=HAND_MM)
        kins.append(fit_window(tr, model, "auto", None)[0]); chains.append(trial_chain(model, tr)[1])
    preps, _, _ = prepare_each(kins, chains, model)
    win = [[np.asarray(p.theta[d])[:int(p.end[d]) + 1] for d in range(p.n_digits)] for p in preps]
    subj = np.array([f.stem.split("_")[0] for f in files])
    dt, cutoff = preps[0].dt, float(kins[0].info["lowpass_hz"])
    rows = [r for r in pop["table"] if r["hypothesis"] == "minjerk" and r["k"] <= 4]
    if not rows:
        raise SystemExit("no kinematic-baseline rows with k <= 4 in the population table")
    est = []
    for r in rows:
        k = int(r["k"])
        rm = [None] * len(files)
        for s in sorted(set(subj)):
            mj = MinimumJerkSynergies(k).fit([win[i] for i in np.flatnonzero(subj != s)])
            for i in np.flatnonzero(subj == s):
                rm[i] = np.asarray(mj.fit_hand(win[i], dt).rmse_deg)
        rm = np.stack(rm)
        if not np.isclose(rm.mean(), r["grand_mean_rmse_deg"], rtol=1e-9, atol=0):
            raise SystemExit(f"minjerk k={k}: {rm.mean()} deg here, {r['grand_mean_rmse_deg']} in the table: "
                             "not the same hands or windows")
        bic = [criteria_from_rmse(rm[i], np.array([len(w) for w in win[i]]), dt, cutoff, k)["bic"]
               for i in range(len(files))]
        est.append(float(np.mean(bic)) - float(r["delta_bic_vs_full_mean_per_hand"]))
    if np.ptp(est) > 1e-6 * max(1.0, abs(est[0])):
        raise SystemExit(f"the baseline rows disagree on the full fits' mean BIC: {est}")
    return est[0]


if __name__ == "__main__":
    main()
