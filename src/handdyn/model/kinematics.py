"""Where the hand is: joint and fingertip positions of a whole model in the hand frame.

The chains' own dynamics do not depend on where their bases sit (palm fixed, no gravity), but a person looking
at a movement, and every exported model, does: each chain is placed by its base origin and rotation
(:meth:`~handdyn.model.Chain.base_position`, :meth:`~handdyn.model.Chain.base_rotation`) and its joints are
posed by :func:`handdyn.core.chain.forward_kinematics` (the one forward kinematics of the project).  Units:
metres in, metres out; the hand frame is the model file's (the whole-hand model's: x distal, y radial, z dorsal
for a right hand).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from ..core.chain import forward_kinematics
from .export import placed_chains
from .structure import Model


def chain_points(model: Model, chain: int | str, theta, hand_length_m: float,
                 hand_breadth_m: float | None = None) -> np.ndarray:
    """Positions (..., J + 1, 3) m in the hand frame of one chain's J joints and its tip for joint angles
    ``theta`` (..., J) rad.  The tip is the distal end of the last segment (its length along the segment's
    x axis); a massless link between two axes gives two coincident points."""
    i = chain if isinstance(chain, int) else model.chain_names.index(chain)
    scale = model.thickness_scale(hand_length_m, hand_breadth_m)
    sc = list(placed_chains(model, hand_length_m, hand_breadth_m))[i][1]
    length = model.segment_arrays(model.chains[i], hand_length_m, scale)["length"]
    poses = forward_kinematics(np.asarray(theta, float), sc)
    rot, pos = np.asarray(poses.rotation), np.asarray(poses.position)
    tip = pos[..., -1, :] + rot[..., -1, :, 0] * length[-1]
    return np.concatenate([pos, tip[..., None, :]], axis=-2)


def palm_points(model: Model, hand_length_m: float) -> np.ndarray:
    """The outline of the palm (P, 3) m in the hand frame, for drawing: the hand frame's origin (the wrist
    reference point) and the chains' base origins, ordered by angle around the origin."""
    bases = np.array([c.base_position(hand_length_m) for c in model.chains])
    pts = np.concatenate([np.zeros((1, 3)), bases])
    uniq = np.unique(np.round(pts, 12), axis=0)
    if len(uniq) < 3:
        return uniq
    c = uniq.mean(axis=0)
    order = np.argsort(np.arctan2(uniq[:, 1] - c[1], uniq[:, 0] - c[0]))
    return uniq[order]


def hand_view(model: Model, hand_length_m: float, hand_breadth_m: float | None, time,
              series: Mapping[str, Mapping[int, np.ndarray]], *, max_frames: int = 600) -> dict:
    """JSON-ready 3-D view of a movement (the results file ``hand3d.json``, drawn by the report): for each
    series label (e.g. ``measured``, ``simulated``) and each chain of it (layout index -> angles (n, J) rad on
    the frames of ``time`` (n,) s), the positions of its joints and tip in mm, hand frame, on at most
    ``max_frames`` evenly spaced frames.  A frame with a non-finite angle gives null points."""
    t = np.asarray(time, float)
    step = max(1, int(np.ceil(t.size / max_frames)))
    keep = np.arange(0, t.size, step)
    chains = sorted({int(i) for s in series.values() for i in s})
    out = {"units": "mm", "frame": "hand frame of the model file (see its header)",
           "model": model.name, "hand_length_mm": round(1e3 * float(hand_length_m), 3),
           "time": np.round(t[keep], 5).tolist(), "chains": [model.chain_names[i] for i in chains],
           "joints": {model.chain_names[i]: list(model.chains[i].joint_names) for i in chains},
           "palm": np.round(1e3 * palm_points(model, hand_length_m), 3).tolist(), "series": {}}
    for label, per in series.items():
        frames = []
        pts = {}
        for i in chains:
            if i in per:
                th = np.asarray(per[i], float)[keep]
                p = 1e3 * chain_points(model, i, np.where(np.isfinite(th), th, 0.0), hand_length_m, hand_breadth_m)
                p[~np.isfinite(th).all(axis=-1)] = np.nan
                pts[i] = np.round(p, 3)
        for f in range(keep.size):
            frames.append([None if i not in pts or not np.isfinite(pts[i][f]).all() else pts[i][f].tolist()
                           for i in chains])
        out["series"][label] = frames
    return out
