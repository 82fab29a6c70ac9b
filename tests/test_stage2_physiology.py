"""Stage II on real movements: index-finger flexion phases of reach-to-grasp trials (West & Hogan, CyberGlove).

The data live in ../shared/data (no license: read, never copied); the tests skip when it is absent.
Hand length is not recorded there: 190 mm (a typical adult hand, SPEC section 3) is used.  Torques come from
inverse dynamics of the smoothed flexion phase (5-95 % rule), index finger only.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import handdyn
from handdyn.stage2.forces import OPTIMAL, solve_tendon_forces
from handdyn.stage2.tendons import TendonParams, tendon_params

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reach-to-grasp"
TRIALS = ["s1_o3-screwdriver_r1.csv", "s2_o3-screwdriver_r1.csv", "s3_o3-screwdriver_r1.csv",
          "s4_o3-screwdriver_r1.csv", "s5_o2-ziptie_r1.csv", "s6_o1-scissors_r1.csv"]

pytestmark = [pytest.mark.shared_data,
              pytest.mark.skipif(not DATA.is_dir(), reason=f"real reach-to-grasp data not found at {DATA}")]


@pytest.fixture(scope="module")
def solved():
    from handdyn.core.inverse import trial_inverse_dynamics
    from handdyn.core.io import read_trial

    model = handdyn.load_model()
    p = TendonParams(*[np.asarray(f)[0] for f in tendon_params(model)])
    out = {}
    for name in TRIALS:
        tr = read_trial(DATA / name, hand_length_mm=190.0)
        inv = trial_inverse_dynamics(tr, model, cut="auto")
        th, tau = inv.kin.theta[:, 0], inv.tau[:, 0]
        out[name] = {ps: solve_tendon_forces(th, tau, p, passive=ps) for ps in (True, False)}
    return out


def test_forces_nonnegative_finite_every_frame(solved):
    for name, rr in solved.items():
        for passive, r in rr.items():
            assert np.all(r.status == OPTIMAL), (name, passive, r.message)
            assert np.all(np.isfinite(r.forces)) and np.all(r.forces >= 0), (name, passive)
            assert np.max(r.residual) < 1e-9


def test_flexor_peaks_below_10N_and_magnitudes(solved):
    """Source Ch. II: peak FDP and FDS below 10 N in index flexion.  In-vivo (Kursa 2006, SPEC 9): FDP
    1.3-4.0 N, FDS 1.3-8.5 N means.  Only WITH the passive MCP torque do our forces reach newtons; the net
    free-movement torques alone give about a tenth of a newton (SPEC 6: ~0.01-0.1 N)."""
    peaks_p, peaks_np = [], []
    for rr in solved.values():
        peaks_p.append(np.max(rr[True].forces[:, :2], axis=0))
        peaks_np.append(np.max(rr[False].forces[:, :2], axis=0))
    peaks_p, peaks_np = np.array(peaks_p), np.array(peaks_np)
    assert np.all(peaks_p < 10.0)
    assert np.all(peaks_np < 0.5)
    # the passive torque lifts the flexor forces by about an order of magnitude, into the newton range
    assert np.median(np.max(peaks_p, axis=1)) > 0.5
    assert np.median(np.max(peaks_p, axis=1)) > 5 * np.median(np.max(peaks_np, axis=1))


def test_lumbrical_almost_silent(solved):
    """Source Ch. II (and Kuo 2006 in vivo): LUM almost silent during flexion."""
    for name, rr in solved.items():
        for passive, r in rr.items():
            F = r.forces
            share = F[:, 6].sum() / F[:, [0, 1, 6, 7, 8, 9, 10]].sum()
            assert share < 0.01, (name, passive, share)


def test_fds_active_with_passive_torque(solved):
    """Source Ch. IV: with the passive torque the FDS is not silent (FDS > 0.01 N on part of the movement)."""
    frac = [np.mean(rr[True].forces[:, 1] > 0.01) for rr in solved.values()]
    assert np.median(frac) > 0.2
