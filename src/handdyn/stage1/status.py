"""The enumerated outcome of a Stage I fit (in the spirit of ``scipy.optimize.OptimizeResult.status``).

Every fit result of Stage I (:class:`~handdyn.stage1.identify.DigitFit`, the N-stroke fits,
:class:`~handdyn.stage1.central.CentralResult`) carries one :class:`FitStatus` beside its human-readable
``status``/``message`` strings.  The codes are ordered by severity: a fit reports the most severe condition
that holds, and it is a success exactly when its code is at most ``MAX_ITERATIONS`` (:func:`is_success`):
a solver that stopped at its iteration cap with errors within the tolerances has still produced a usable
fit, one whose torque misfits the tolerance or that skipped motion has not.
"""

from __future__ import annotations

import enum


class FitStatus(enum.IntEnum):
    """Outcome codes, least severe first."""

    CONVERGED = 0                 # the solver ended by its own rule (LM's iteration count, trf's or GPS's tolerances)
    BELOW_STOP = 1                # GPS: the L2 norm of the per-joint RMSEs fell below the source's stop (4 deg)
    MAX_ITERATIONS = 2            # the solver's iteration or evaluation cap ended it before its tolerances
    TORQUE_ABOVE_TOLERANCE = 3    # finite, but some joint's torque NMSE is at or above the tolerance
    MOTION_BEFORE_ONSET = 4       # the onset lies after more motion than the stated tolerance (issue 18)
    NON_FINITE = 5                # the simulation or the errors are not finite
    NOT_COMPUTED = 6              # the chain was not fitted (missing joints, no data)


def is_success(code: FitStatus | int) -> bool:
    """The one success rule of Stage I: the code is at most ``MAX_ITERATIONS``."""
    return int(code) <= FitStatus.MAX_ITERATIONS


def worst(codes) -> FitStatus:
    """The most severe of ``codes`` (``CONVERGED`` for none)."""
    return FitStatus(max((int(c) for c in codes), default=0))


def assess(solver_code: FitStatus | int, finite: bool, torque_ok: bool, motion_ok: bool = True) -> FitStatus:
    """The fit's code from its solver's code and the checks on its result (most severe first)."""
    if not finite:
        return FitStatus.NON_FINITE
    if not motion_ok:
        return FitStatus.MOTION_BEFORE_ONSET
    if not torque_ok:
        return FitStatus.TORQUE_ABOVE_TOLERANCE
    return FitStatus(int(solver_code))


__all__ = ["FitStatus", "assess", "is_success", "worst"]
