"""Which real movements Stage I fits: the source's 'well-coordinated' criterion made explicit (SPEC 5.3a).

The source fitted trials with a bell-shaped joint velocity and a single- or double-peaked acceleration.
Rule used here, per digit, on the MCP and the PIP inside the flexion window (the DIP is not used: gloves
such as the reach-to-grasp CyberGlove derive it from the PIP).  A chain of another model is judged on the
joints ``[phase_cut] joints`` names (the seed: MCP and PIP) where it has them all, else on its two
proximal joints (:func:`judged_joints`):

1. all joints of the chain recorded and finite in the window;
2. the flexion velocity peaks at least ``min_peak_velocity_deg_s`` (the joint really flexes);
3. at most ``max_velocity_peaks`` velocity peaks above ``peak_fraction`` of the largest (and at least that
   prominent): one bell, or two merged bells;
4. no reversal: the velocity never falls below ``-max_reversal_fraction`` of the peak;
5. the acceleration has at most ``max_acceleration_peaks`` positive and at most as many negative peaks
   above ``peak_fraction`` of its largest magnitude.

Every reason a digit fails is reported (``reasons``), not only the first.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.filters import find_peaks
from ..core.parameters import ModelParameters, load_model
from .config import stage1_config


class Selection(NamedTuple):
    """ok: qualifies; reasons: list of failed rules (empty when ok); metrics: numbers behind the decision."""

    ok: bool
    reasons: list
    metrics: dict


def _peaks(x, frac):
    top = np.max(x) if x.size else 0.0
    if top <= 0:
        return 0
    pk = find_peaks(x, height=frac * top, prominence=frac * top)
    # a maximum at the window edge counts as a peak too
    n = len(pk) + int(x[0] >= frac * top and (x.size < 2 or x[0] > x[1])) \
        + int(x[-1] >= frac * top and (x.size < 2 or x[-1] > x[-2]))
    return n


def judged_joints(joint_names, phase_joints=("mcp", "pip")) -> tuple[tuple[int, str], ...]:
    """(index, name) of the joints of a chain (names ``joint_names``) that the selection judges: those of
    ``phase_joints`` (the ``[phase_cut] joints`` the flexion-phase rule sums) where the chain has them all,
    else its two proximal joints (all of them for a shorter chain)."""
    names = tuple(joint_names)
    if all(n in names for n in phase_joints):
        return tuple((names.index(n), n) for n in phase_joints)
    return tuple((k, n) for k, n in enumerate(names[:2]))


def select_digit(dtheta: np.ndarray, ddtheta: np.ndarray, present_ok: bool, cfg: dict,
                 joints=((0, "mcp"), (1, "pip"))) -> Selection:
    """Apply the rule to one digit: ``dtheta`` (n, J) rad/s and ``ddtheta`` (n, J) rad/s^2 in the window,
    judged on ``joints`` ((index, name) pairs, :func:`judged_joints`; the seed's MCP and PIP by default)."""
    reasons, metrics = [], {}
    if not present_ok or not (np.isfinite(dtheta).all() and np.isfinite(ddtheta).all()):
        return Selection(False, ["missing joint data"], metrics)
    frac = float(cfg["peak_fraction"])
    for k, jn in joints:
        v = np.degrees(dtheta[:, k]); a = np.degrees(ddtheta[:, k])
        vp = float(v.max())
        nv = _peaks(v, frac)
        rev = float(-v.min() / vp) if vp > 0 else np.inf
        na_pos, na_neg = _peaks(a, frac * np.abs(a).max() / max(a.max(), 1e-12)) if a.max() > 0 else 0, \
            _peaks(-a, frac * np.abs(a).max() / max((-a).max(), 1e-12)) if (-a).max() > 0 else 0
        metrics[jn] = {"peak_velocity_deg_s": vp, "velocity_peaks": nv, "reversal_fraction": rev,
                       "acceleration_peaks_pos": na_pos, "acceleration_peaks_neg": na_neg}
        if vp < float(cfg["min_peak_velocity_deg_s"]):
            reasons.append(f"{jn}: peak flexion velocity {vp:.0f} deg/s below {cfg['min_peak_velocity_deg_s']}")
            continue
        if nv > int(cfg["max_velocity_peaks"]):
            reasons.append(f"{jn}: {nv} velocity peaks (not bell-shaped)")
        if rev > float(cfg["max_reversal_fraction"]):
            reasons.append(f"{jn}: velocity reverses to {rev:.0%} of its peak")
        if max(na_pos, na_neg) > int(cfg["max_acceleration_peaks"]):
            reasons.append(f"{jn}: acceleration has {na_pos}+{na_neg} peaks")
    return Selection(not reasons, reasons, metrics)


def rest_runs(speed: np.ndarray, vmax: float, min_frames: int) -> np.ndarray:
    """Boolean per frame: inside a run of at least ``min_frames`` consecutive frames with ``speed`` below
    ``vmax``.  A single slow frame is not rest: where a digit reverses (pre-shaping opens, then closes) its
    joint speed passes through zero mid-movement."""
    slow = np.asarray(speed) < vmax
    out = np.zeros_like(slow)
    n, i = slow.size, 0
    while i < n:
        if not slow[i]:
            i += 1
            continue
        j = i
        while j < n and slow[j]:
            j += 1
        if j - i >= max(1, int(min_frames)):
            out[i:j] = True
        i = j
    return out


def digit_rest(kin, model: ModelParameters | None = None) -> dict[int, np.ndarray]:
    """{digit index: rest mask (n,)} for each complete digit of kinematics ``kin``: joint speed (norm over the
    digit's joints, smoothed) below ``[stage1.onset] rest_speed_deg_s`` for at least ``rest_min_s``."""
    cfg = stage1_config(model).onset
    vmax = np.radians(float(cfg["rest_speed_deg_s"]))
    min_frames = int(round(float(cfg["rest_min_s"]) * kin.fs))
    dth = np.asarray(kin.dtheta)
    size = [len(j) for j in kin.layout.joints]
    return {i: rest_runs(np.linalg.norm(dth[:, i, :size[i]], axis=-1), vmax, min_frames)
            for i in kin.complete_digits()}


def flexion_window(kin, model: ModelParameters | None = None) -> tuple[int, int, int, dict]:
    """Indices (i_fit, i0, i1) in full-record kinematics: the lead's flexion-phase cut i0..i1
    (:func:`handdyn.core.signal.cut_flexion_phase`; the selection is judged on it) and the start of the fit
    window i_fit.  The window opens ``[stage1.onset] pre_onset_s`` before i0 (the 5 % point is already
    moving, the onset needs a quiet start), and earlier still where a complete digit is not at rest there:
    at the latest rest frame (:func:`digit_rest`) that every complete digit has reached, so that no motion
    between rest and the cut is outside the window (pre-shaping, a digit that leads the summed rise).  It
    never opens inside the low-pass filter's edge transient; a record that starts in motion starts its
    window there, and :func:`window_motion` reports it (no rest frame before)."""
    from ..core.signal import cut_flexion_phase, filter_edge_frames

    model = model or load_model()
    pc = model.phase_cut
    i0, i1, info = cut_flexion_phase(kin.time, kin.theta, kin.present,
                                     search_window_s=float(pc["search_window_s"]),
                                     lower_fraction=float(pc["lower_fraction"]),
                                     upper_fraction=float(pc["upper_fraction"]), layout=kin.layout,
                                     joints=tuple(pc.get("joints", ("mcp", "pip"))))
    pre = int(round(float(stage1_config(model).onset.pre_onset_s) * kin.fs))
    # not inside the filter's edge transient at the record start (spurious torque), but never after the cut
    edge = filter_edge_frames(kin.fs, float(kin.info.get("lowpass_hz", 5.0)))
    i_fit = min(i0, max(edge, i0 - pre))
    for rest in digit_rest(kin, model).values():
        at_rest = np.flatnonzero(rest[: i_fit + 1])
        i_fit = min(i_fit, max(edge, int(at_rest[-1]) if at_rest.size else edge))
    info = dict(info, fit_start_index=i_fit, cut_start_index=i0, end_index=i1)
    return i_fit, i0, i1, info


def window_motion(kin, i_start: int, i_end: int, model: ModelParameters | None = None) -> dict:
    """What the analysis window ``i_start``..``i_end`` of full-record kinematics ``kin`` leaves out, per
    complete digit: the last frame at rest (:func:`digit_rest`) at or before the window start and the largest
    excursion of a joint (deg) between it and the start; likewise from the window end to the next frame at
    rest.  :func:`flexion_window` opens the window at rest where the record has rest before the cut, so a
    ``before`` value above zero means the record itself starts in motion (``rest_time_s`` None) or starts
    inside the filter's edge transient.  Times are s in the kinematics' own clock; None when no frame of the
    record is at rest on that side (then the motion is measured from the record's first or last frame and
    ``rest_time_s`` is None)."""
    th = np.asarray(kin.theta)
    t = np.asarray(kin.time)
    lay = kin.layout
    out = {}
    for i, rest in digit_rest(kin, model).items():
        before = np.flatnonzero(rest[: i_start + 1])
        after = np.flatnonzero(rest[i_end:]) + i_end
        rec = {}
        for side, idx, ref, bound in (("before", before[-1] if before.size else None, i_start, 0),
                                      ("after", after[0] if after.size else None, i_end, t.size - 1)):
            a, b = sorted((int(bound if idx is None else idx), int(ref)))
            J = len(lay.joints[i])
            seg = th[a:b + 1, i, :J]
            rec[side] = {"rest_time_s": None if idx is None else float(t[idx]),
                         "motion_deg": float(np.degrees(np.max(np.abs(seg - th[ref, i, :J]))))}
        out[lay.chains[i]] = rec
    return out


def fit_window(trial, model: ModelParameters | None = None, cut: str = "auto", lowpass=None):
    """(kin, selection, info) of a trial as Stage I fits it: the smoothed kinematics of the analysis window
    (``cut="auto"``: :func:`flexion_window`; ``"none"``: the whole record), the selection per digit judged on
    the cut (:func:`select_trial`) and the window info, with what the window leaves out on either side
    (``left_out``, :func:`window_motion`).  ``lowpass``: cut-off in Hz (None: the model's)."""
    from ..core.signal import prepare_kinematics

    model = model or load_model()
    kin = prepare_kinematics(trial, model, cut="none", cutoff_hz=lowpass)
    if cut == "auto":
        i_fit, i0, i1, info = flexion_window(kin, model)
        if info.get("status") != "ok":
            i_fit, i0, i1 = 0, 0, kin.time.size - 1
    else:
        i_fit, i0, i1, info = 0, 0, kin.time.size - 1, {"status": "none"}
    # the window is the movement the fit claims: say what it leaves out on either side
    info = dict(info, left_out=window_motion(kin, i_fit, i1, model))
    sel = select_trial(slice_kinematics(kin, i0, i1), model)
    return slice_kinematics(kin, i_fit, i1), sel, info


def slice_kinematics(kin, i0: int, i1: int):
    """Kinematics restricted to samples i0..i1 (inclusive), time restarting at 0."""
    sl = slice(i0, i1 + 1)
    return kin._replace(time=kin.time[sl] - kin.time[i0], theta=kin.theta[sl], dtheta=kin.dtheta[sl],
                        ddtheta=kin.ddtheta[sl], t_offset=kin.t_offset + float(kin.time[i0]))


def select_trial(kin_window, model: ModelParameters | None = None) -> dict:
    """{chain: :class:`Selection`} for windowed kinematics (every chain of ``kin_window.layout``)."""
    model = model or load_model()
    cfg = stage1_config(model).selection
    phase = tuple(model.phase_cut.get("joints", ("mcp", "pip")))
    lay = kin_window.layout
    out = {}
    for i, d in enumerate(lay.chains):
        J = len(lay.joints[i])
        out[d] = select_digit(np.asarray(kin_window.dtheta)[:, i, :J], np.asarray(kin_window.ddtheta)[:, i, :J],
                              bool(kin_window.present[i, :J].all()), cfg, judged_joints(lay.joints[i], phase))
    return out
