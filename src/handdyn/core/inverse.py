"""Inverse dynamics of a measured trial: smoothing, segments, torques (the foundation's main job)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .anthropometry import Segments, hand_segments
from .dynamics import ChainParams, inverse_dynamics
from .parameters import ModelParameters
from .signal import Kinematics, prepare_kinematics
from .trial import Trial


class InverseResult(NamedTuple):
    """kin: smoothed kinematics; segments: (4, 3) segment properties; tau: (n, 4, 3) N m (NaN for digits
    with a missing joint); digits: indices of the digits modelled."""

    kin: Kinematics
    segments: Segments
    tau: np.ndarray
    digits: list[int]


def trial_inverse_dynamics(trial: Trial, model: ModelParameters, *, cut: str = "none", **smooth) -> InverseResult:
    """Joint torques tau* = M(theta) theta_dd - V(theta, theta_d) (N m) along the smoothed measurement."""
    kin = prepare_kinematics(trial, model, cut=cut, **smooth)
    seg = hand_segments(model, trial.hand_length_m, trial.hand_breadth_m)
    p = ChainParams.from_segments(seg)
    digits = kin.complete_digits()
    tau = np.full(kin.theta.shape, np.nan)
    if digits:
        th = np.nan_to_num(kin.theta)
        full = np.asarray(inverse_dynamics(th, np.nan_to_num(kin.dtheta), np.nan_to_num(kin.ddtheta), p))
        tau[:, digits] = full[:, digits]
    return InverseResult(kin, seg, tau, digits)
