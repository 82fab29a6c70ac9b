"""The 'well-coordinated' selection rule on constructed velocity profiles (SPEC 5.3a)."""

import numpy as np

import handdyn  # noqa: F401
from handdyn.core.parameters import load_model
from handdyn.stage1.selection import select_digit

FS = 120.0
T = np.arange(0, 1.0, 1 / FS)


def _digit(theta_fn):
    th = np.stack([theta_fn(T)] * 3, axis=1)
    d1 = np.gradient(th, 1 / FS, axis=0)
    return d1, np.gradient(d1, 1 / FS, axis=0)


def _cfg():
    return load_model().section("stage1")["selection"]


def minimum_jerk(t, amp=np.radians(60), t0=0.1, dur=0.7):
    u = np.clip((t - t0) / dur, 0, 1)
    return amp * (10 * u**3 - 15 * u**4 + 6 * u**5)


def test_bell_shaped_qualifies():
    s = select_digit(*_digit(minimum_jerk), True, _cfg())
    assert s.ok, s.reasons
    assert s.metrics["mcp"]["velocity_peaks"] == 1


def test_two_merged_bells_qualify_three_do_not():
    two = lambda t: minimum_jerk(t, np.radians(30), 0.05, 0.45) + minimum_jerk(t, np.radians(30), 0.45, 0.45)
    assert select_digit(*_digit(two), True, _cfg()).ok
    three = lambda t: sum(minimum_jerk(t, np.radians(20), a, 0.3) for a in (0.0, 0.33, 0.66))
    s = select_digit(*_digit(three), True, _cfg())
    assert not s.ok and any("velocity peaks" in r for r in s.reasons)


def test_reversal_and_missing_data_are_rejected_with_reasons():
    dip_then_flex = lambda t: minimum_jerk(t) - np.radians(25) * np.exp(-((t - 0.12) / 0.06) ** 2)
    s = select_digit(*_digit(dip_then_flex), True, _cfg())
    assert not s.ok and any("reverses" in r for r in s.reasons)
    d1, d2 = _digit(minimum_jerk)
    assert select_digit(d1, d2, False, _cfg()).reasons == ["missing joint data"]
    d1[5, 0] = np.nan
    assert not select_digit(d1, d2, True, _cfg()).ok


def test_still_joint_is_rejected():
    s = select_digit(*_digit(lambda t: minimum_jerk(t, np.radians(2))), True, _cfg())
    assert not s.ok and any("peak flexion velocity" in r for r in s.reasons)
