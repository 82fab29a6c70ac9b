"""Issue 20 acceptance run: ``handdyn fit --model whole-hand --strokes auto`` on every whole-hand
reach-to-grasp recording (../shared/data/reach-to-grasp-whole-hand, validation only), and its tables.

Each recording is fitted by the command a user runs, one process per recording::

    handdyn fit REC.csv -o WORK/REC --model whole-hand --strokes auto --all-digits --hand-length 181.4 -q

(hand length 181.4 mm: the KINE-ADL mean, the data give none; cut "auto": the flexion phase; lm).  A compact
record per recording (per degree of freedom: RMSE over the whole analysis window, the measured range of
motion over the same window, the chain's chosen number of strokes and inputs, status; the code's commit) is
appended to ``--results`` (JSON lines), so the run resumes where it stopped, across sessions; a second
process with ``--reverse`` takes recordings from the other end (lock files in ``--work``).  The fit folders
themselves stay in ``--work``.  Nothing of the recordings is stored: only numbers computed from them.

    python benchmarks/whole_hand_strokes_realdata.py [--reverse] [--time-limit-s S]
    python benchmarks/whole_hand_strokes_realdata.py --tables      # the closing tables from --results

A digit-trial is 'within 2.32 deg' (the source's Table 2.2 grand mean) when the mean of its joint RMSEs is;
the tables give it with the DIP joints and without them (the glove derives DIP from PIP).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "reach-to-grasp-whole-hand"
RESULTS = HERE / "results" / "whole_hand_strokes.jsonl"
SOURCE_GRAND_MEAN = 2.32
HAND_LENGTH_MM = 181.4


def commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def done(results: Path) -> dict:
    if not results.exists():
        return {}
    out = {}
    for line in results.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[r["recording"]] = r
    return out


def compact(rec: str, folder: Path, wall: float, code: str) -> dict:
    """The record of one fitted recording from its fit folder."""
    import pandas as pd

    s = json.loads((folder / "summary.json").read_text())
    sim = pd.read_csv(folder / "simulated.csv")
    chains = {}
    for d, js in s["rmse_deg"].items():
        st = (s.get("strokes") or {}).get(d) or {}
        dig = s["digits"][d]
        rom = {}
        for j in js:
            col = f"measured_{d}_{j}"
            rom[j] = float(sim[col].max() - sim[col].min()) if col in sim else None
        chains[d] = {"rmse_deg": js, "rom_deg": rom, "torque_nmse": s["torque_nmse"][d],
                     "n_strokes": st.get("n_strokes"), "n_inputs": s["n_inputs"].get(d),
                     "onset_s": dig.get("onset_s"), "window_frames": dig.get("window_frames"),
                     "status": dig.get("status_code")}
    return {"recording": rec, "commit": code, "handdyn": s.get("handdyn_version") or s.get("version"),
            "wall_s": round(wall, 1), "fit_wall_s": s.get("wall_time_s"), "success": s.get("success"),
            "not_fitted": s.get("not_fitted"), "chains": chains}


def run(args) -> int:
    if not args.data.is_dir():
        print(f"data folder {args.data} is absent: nothing to fit", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    files = sorted(args.data.glob("*.csv"))
    if args.reverse:
        files = files[::-1]
    code = commit()
    t_start = time.monotonic()
    exe = Path(sys.executable).with_name("handdyn")
    for f in files:
        if time.monotonic() - t_start > args.time_limit_s:
            print("time limit reached", flush=True)
            break
        rec = f.stem
        if rec in done(args.results):
            continue
        lock = args.work / f"{rec}.lock"
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            os.close(fd)
        except FileExistsError:
            continue
        out = args.work / rec
        t0 = time.monotonic()
        cmd = [str(exe), "fit", str(f), "-o", str(out), "--model", "whole-hand", "--strokes", "auto",
               "--all-digits", "--hand-length", str(HAND_LENGTH_MM), "--quiet", "--force"]
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if p.returncode != 0 or not (out / "summary.json").exists():
            print(f"{rec}: exit {p.returncode}: {p.stderr[-400:]}", flush=True)
            lock.unlink(missing_ok=True)
            continue
        r = compact(rec, out, wall, code)
        with open(args.results, "a") as fh:        # one short line per append: whole lines from two writers
            fh.write(json.dumps(r) + "\n")
        print(f"{rec}: {wall:.0f} s ({len(done(args.results))} recorded)", flush=True)
    return 0


def markdown(df) -> str:
    """A DataFrame as a markdown table (index first), without the optional ``tabulate`` package."""
    cols = [df.index.name or ""] + [str(c) for c in df.columns]
    fmt = lambda v: f"{v:.2f}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join([str(row[0])] + [fmt(v) for v in row[1:]]) + " |" for row in df.itertuples()]
    return "\n".join(lines)


def tables(results: Path) -> None:
    import pandas as pd

    recs = done(results)
    rows = []
    for rec, r in recs.items():
        for d, c in r["chains"].items():
            for j, v in c["rmse_deg"].items():
                rows.append(dict(rec=rec, digit=d, joint=j, rmse=v, rom=c["rom_deg"].get(j),
                                 n_strokes=c["n_strokes"], n_inputs=c["n_inputs"]))
    df = pd.DataFrame(rows)
    if df.empty:
        print("no recordings recorded yet")
        return
    df["rom"] = df.rom.astype(float)
    df["share"] = 100 * df.rmse / df.rom
    print(f"recordings {df.rec.nunique()}, digit-trials {df.groupby(['rec', 'digit']).ngroups}, "
          f"commits {sorted({r['commit'] for r in recs.values()})}")
    df["dof"] = df.digit + " " + df.joint
    t = df.groupby("dof", sort=False).agg(rmse_mean=("rmse", "mean"), rmse_median=("rmse", "median"),
                                          rom_median=("rom", "median"), share_mean_pct=("share", "mean"),
                                          share_median_pct=("share", "median"), n=("rmse", "size"))
    print(markdown(t))
    print(f"grand mean over the 20 DOF: {df.rmse.mean():.2f} (median {df.rmse.median():.2f}) deg")
    flex = df[df.joint.isin(["mcp", "pip", "dip"]) & (df.digit != "thumb")]
    print("\ndigits 2-5 flexion joints (beside the planar model):")
    print(markdown(flex.groupby("joint").rmse.agg(["mean", "median"])))
    print(f"digits 2-5 flexion grand mean {flex.rmse.mean():.2f} deg")
    per = df.groupby(["rec", "digit"])
    with_dip = per.rmse.mean()
    no_dip = df[df.joint != "dip"].groupby(["rec", "digit"]).rmse.mean()
    print(f"\ndigit-trials within {SOURCE_GRAND_MEAN} deg (mean of the chain's DOF): with DIP "
          f"{100 * np.mean(with_dip < SOURCE_GRAND_MEAN):.1f} %, without DIP {100 * np.mean(no_dip < SOURCE_GRAND_MEAN):.1f} %"
          f" (n = {len(with_dip)})")
    fw = flex.groupby(["rec", "digit"]).rmse.mean()
    fn = flex[flex.joint != "dip"].groupby(["rec", "digit"]).rmse.mean()
    print(f"digits 2-5, flexion joints only: with DIP {100 * np.mean(fw < SOURCE_GRAND_MEAN):.1f} %, "
          f"without DIP {100 * np.mean(fn < SOURCE_GRAND_MEAN):.1f} %")
    # per subject: the pooled numbers weigh the subjects by their recordings, and subjects differ
    df["subject"] = df.rec.str.split("_").str[0]
    sub = df.groupby("subject").agg(recordings=("rec", "nunique"), rmse_mean=("rmse", "mean"),
                                    rmse_median=("rmse", "median"))
    sub["within_pct_with_dip"] = 100 * (with_dip < SOURCE_GRAND_MEAN).groupby(
        with_dip.index.get_level_values(0).str.split("_").str[0]).mean()
    print("\nper subject (RMSE over the 20 DOF, deg; share of digit-trials within the grand mean):")
    print(markdown(sub))
    ns = df.drop_duplicates(["rec", "digit"]).groupby("digit").n_strokes.value_counts().unstack(fill_value=0)
    print("\nstrokes chosen by BIC per chain:")
    print(markdown(ns))
    print(f"wall per recording: mean {np.mean([r['wall_s'] for r in recs.values()]):.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--work", type=Path, default=Path("/tmp/handdyn-wh140"))
    ap.add_argument("--reverse", action="store_true")
    ap.add_argument("--time-limit-s", type=float, default=float("inf"))
    ap.add_argument("--tables", action="store_true")
    a = ap.parse_args(argv)
    if a.tables:
        tables(a.results)
        return 0
    return run(a)


if __name__ == "__main__":
    sys.exit(main())
