"""Issue 21 acceptance: how well ``handdyn angles`` recovers joint angles from noisy markers.

Markers are generated from the whole-hand model's forward kinematics (:func:`handdyn.model.kinematics.
cluster_marker_map`: three markers on every phalanx and metacarpal, 9 mm dorsal and 6 mm to alternate
sides at 15, 50 and 90 % of the bone; four palm markers), 120 Hz, for a reach-to-grasp-like trial: 0.25 s
still, a 1 s minimum-jerk flexion of every joint from a random start to a random end (flexion 0.2-1.2 rad,
ab/adduction a quarter of that), 0.25 s still, while the palm turns (0.4 rad/s) and moves (0.1 m/s) in the
lab.  Gaussian noise per coordinate.  Cases:

* ``exact``: the map is the generating one; angles per frame (``smooth=False``) and smoothed over the
  movement (the default: :mod:`handdyn.core.smoother`);
* ``calibrated``: every non-palm marker of the map 2 mm off in a random direction, the positions then
  estimated from a static trial in the neutral posture (1 mm noise; 0.5 s and 2 s) before the movement is
  solved (smoothed).

Per case the RMSE (deg) of every joint against the generating angles, over the whole trial and over the
movement alone (the 1 s between the holds), the worst joint over ``--seeds`` random hands.

    python benchmarks/markers_accuracy.py [--seeds 5] [--noise-mm 1.0] [--rate 120]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from handdyn.core.markers import MarkerData, MarkerMap
from handdyn.model import load_hand_model
from handdyn.model.kinematics import angles_from_markers, calibrate_markers, cluster_marker_map, markers_from_angles

HL = 0.185
RATE = 120.0


def trial(hand, mmap, seed: int, noise_m: float, hold_s=0.25, move_s=1.0, rate: float = RATE):
    rng = np.random.default_rng(seed)
    n = int(round((2 * hold_s + move_s) * rate)) + 1
    t = np.arange(n) / rate
    u = np.clip((t - hold_s) / move_s, 0.0, 1.0)
    s = 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5                       # minimum jerk, 0 -> 1
    C, J = hand.layout.shape
    true = np.full((n, C, J), np.nan)
    for i, c in enumerate(hand.chains):
        for k, j in enumerate(c.joints):
            amp = rng.uniform(0.2, 1.2) * (0.25 if j.name.endswith("_aa") else 1.0)
            true[:, i, k] = rng.uniform(-0.2, 0.2) + amp * s
    a = 0.4 * t
    R = np.stack([np.stack([np.cos(a), -np.sin(a), 0 * a], -1), np.stack([np.sin(a), np.cos(a), 0 * a], -1),
                  np.stack([0 * a, 0 * a, 1 + 0 * a], -1)], 1)
    p = np.stack([0.3 + 0 * a, 0.1 * t, 0.9 + 0 * a], -1)
    data = markers_from_angles(hand, mmap, true, t, HL, palm_rotation=R, palm_position=p)
    xyz = data.xyz + rng.normal(0.0, noise_m, data.xyz.shape)
    return MarkerData(t, data.names, xyz, rate), true, (u > 0) & (u < 1)


def static(hand, mmap, seconds: float, noise_m: float, seed: int, rate: float = RATE):
    n = int(round(seconds * rate))
    C, J = hand.layout.shape
    zero = np.where(hand.layout.exists, 0.0, np.nan)[None].repeat(n, 0)
    d = markers_from_angles(hand, mmap, zero, np.arange(n) / rate, HL)
    rng = np.random.default_rng(seed)
    return MarkerData(d.time, d.names, d.xyz + rng.normal(0.0, noise_m, d.xyz.shape), rate)


def rmse(hand, est, true, rows):
    e = np.degrees(est - true)[rows]
    return np.sqrt(np.nanmean(e ** 2, axis=0))              # (C, J)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--noise-mm", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=RATE, help="frame rate of the markers, Hz (default 120)")
    a = ap.parse_args()
    hand = load_hand_model("whole-hand")
    mmap = cluster_marker_map(hand, HL)
    noise = a.noise_mm * 1e-3
    ex = hand.layout.exists
    cases = {}
    t0 = time.perf_counter()
    for seed in range(a.seeds):
        data, true, moving = trial(hand, mmap, seed, noise, rate=a.rate)
        allf = np.ones(true.shape[0], bool)
        per = angles_from_markers(hand, data, mmap, HL, iterations=12, smooth=False).angles
        sm = angles_from_markers(hand, data, mmap, HL, iterations=12)
        cases.setdefault("exact map, per frame", []).append((rmse(hand, per, true, allf), rmse(hand, per, true, moving)))
        cases.setdefault("exact map, smoothed", []).append((rmse(hand, sm.angles, true, allf),
                                                            rmse(hand, sm.angles, true, moving)))
        rng = np.random.default_rng(100 + seed)
        off = mmap.position.copy()
        rows = [k for k, s in enumerate(mmap.segment) if s != "palm"]
        d = rng.normal(size=(len(rows), 3))
        off[rows] += 2e-3 * d / np.linalg.norm(d, axis=1, keepdims=True)
        wrong = MarkerMap(mmap.names, mmap.segment, off)
        for secs in (0.5, 2.0):
            cal = calibrate_markers(hand, static(hand, mmap, secs, 1e-3, 200 + seed, a.rate), wrong, HL)
            est = angles_from_markers(hand, data, cal.markers, HL, iterations=12).angles
            cases.setdefault(f"2 mm off, calibrated ({secs:g} s static), smoothed", []).append(
                (rmse(hand, est, true, allf), rmse(hand, est, true, moving)))
        est = angles_from_markers(hand, data, wrong, HL, iterations=12).angles
        cases.setdefault("2 mm off, not calibrated, smoothed", []).append(
            (rmse(hand, est, true, allf), rmse(hand, est, true, moving)))
    print(f"{a.seeds} hands, {a.noise_mm:g} mm noise, {a.rate:g} Hz, {time.perf_counter() - t0:.0f} s")
    print("worst joint RMSE over the hands, deg (whole trial / movement only); per joint group the worst:")
    groups = {"CMC (thumb)": ("cmc_fe", "cmc_aa"), "MCP ab/ad": ("mcp_aa",), "MCP flex": ("mcp",),
              "PIP / thumb IP": ("pip", "ip"), "DIP": ("dip",)}
    names = np.array([[j.name for j in c.joints] + [""] * (hand.layout.shape[1] - c.n_joints) for c in hand.chains])
    for case, vals in cases.items():
        whole = np.max([v[0] for v in vals], axis=0)
        mov = np.max([v[1] for v in vals], axis=0)
        parts = []
        for g, js in groups.items():
            m = np.isin(names, js) & ex
            if m.any():
                parts.append(f"{g} {whole[m].max():.2f}/{mov[m].max():.2f}")
        print(f"| {case} | {np.nanmax(whole[ex]):.2f} / {np.nanmax(mov[ex]):.2f} | " + "; ".join(parts) + " |")


if __name__ == "__main__":
    main()
