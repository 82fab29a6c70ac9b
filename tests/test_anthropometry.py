"""Truncated-cone segments (SPEC section 3): formulas, published check values and scaling laws."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from handdyn.core.anthropometry import cone_properties, hand_segments, segments_from_fractions
from handdyn.core.parameters import load_model

RHO = 1100.0  # kg/m^3, Dempster 1955

# Wu et al. 2008 index finger, proximal/middle/distal phalanx (SPEC section 3)
WU_MASS_KG = np.array([15.5, 6.79, 3.91]) * 1e-3
WU_INERTIA = np.array([2.86e-6, 4.84e-7, 1.90e-7])


def _cone_by_discs(length, r1, r2, rho):
    """Mass, COM and transverse inertia about the COM of a truncated cone, integrated as a stack of thin
    discs: a disc of radius r and thickness dz has mass rho pi r^2 dz and, about its own diameter, inertia
    dm r^2 / 4; the parallel-axis term dm (z - z_c)^2 carries it to the COM."""
    r = lambda z: r1 + (r2 - r1) * z / length  # noqa: E731
    dm = lambda z: rho * np.pi * r(z) ** 2  # noqa: E731
    opts = dict(epsabs=0.0, epsrel=1e-13, limit=200)
    mass = quad(dm, 0.0, length, **opts)[0]
    com = quad(lambda z: z * dm(z), 0.0, length, **opts)[0] / mass
    inertia = quad(lambda z: dm(z) * (r(z) ** 2 / 4.0 + (z - com) ** 2), 0.0, length, **opts)[0]
    return mass, com, inertia


def test_spec_check_value():
    m, z, i = (float(x) for x in cone_properties(0.0466, 0.010, 0.008, RHO))
    assert m == pytest.approx(13.1e-3, abs=0.05e-3)      # 13.1 g as printed (3 significant digits)
    assert i == pytest.approx(2.6e-6, abs=0.05e-6)       # 2.6e-6 kg m^2 as printed
    assert 0 < z < 0.0466 / 2                            # tapering: COM nearer the thick proximal end


@settings(max_examples=60, deadline=None)
@given(length=st.floats(0.005, 0.08), r1=st.floats(0.002, 0.015), taper=st.floats(0.0, 1.5))
def test_cone_formulas_match_disc_integration(length, r1, taper):
    r2 = r1 * taper
    got = [float(x) for x in cone_properties(length, r1, r2, RHO)]
    ref = _cone_by_discs(length, r1, r2, RHO)
    np.testing.assert_allclose(got, ref, rtol=1e-10)


def test_cone_limits():
    L, R = 0.04, 0.009
    m, z, i = (float(x) for x in cone_properties(L, R, R, RHO))
    assert z == pytest.approx(L / 2, rel=1e-14)
    assert i == pytest.approx(m * (L**2 / 12 + R**2 / 4), rel=1e-13)          # solid cylinder
    m, z, i = (float(x) for x in cone_properties(L, R, 0.0, RHO))
    assert m == pytest.approx(np.pi * RHO * R**2 * L / 3, rel=1e-14)
    assert z == pytest.approx(L / 4, rel=1e-14)                                 # full cone, from the base
    assert i == pytest.approx(3 / 20 * m * R**2 + 3 / 80 * m * L**2, rel=1e-13)
    # reversing the cone keeps mass and inertia and mirrors the COM
    a = np.array(cone_properties(L, R, 0.6 * R, RHO), dtype=float)
    b = np.array(cone_properties(L, 0.6 * R, R, RHO), dtype=float)
    assert a[0] == pytest.approx(b[0], rel=1e-14) and a[2] == pytest.approx(b[2], rel=1e-13)
    assert a[1] == pytest.approx(L - b[1], rel=1e-13)


def test_index_finger_against_wu_2008():
    model = load_model()
    hl = model.raw["anthropometry"]["reference_hand_length_mm"] * 1e-3
    seg = hand_segments(model, hl)
    mass = np.asarray(seg.mass[0])
    inertia = np.asarray(seg.inertia[0])
    np.testing.assert_allclose(mass, WU_MASS_KG, rtol=0.02)
    # The radii were chosen to give Wu's masses; the inertias then follow from the cone shape and are a real
    # check of it: measured 3.15e-6, 5.40e-7, 1.71e-7 kg m^2, i.e. +10 %, +12 %, -10 % (see the report).
    rel = inertia / WU_INERTIA - 1.0
    assert np.all(np.abs(rel) < 0.20), rel
    # COM inside each segment, proximal half (tapering segments)
    assert np.all((seg.com > 0) & (seg.com < 0.5 * seg.length))


def test_scaling_with_hand_length():
    model = load_model()
    a = hand_segments(model, 0.17)
    k = 1.23
    b = hand_segments(model, 0.17 * k)
    np.testing.assert_allclose(b.length, k * np.asarray(a.length), rtol=1e-13)
    np.testing.assert_allclose(b.com, k * np.asarray(a.com), rtol=1e-13)
    np.testing.assert_allclose(b.mass, k**3 * np.asarray(a.mass), rtol=1e-13)
    np.testing.assert_allclose(b.inertia, k**5 * np.asarray(a.inertia), rtol=1e-13)


def test_breadth_scaling():
    model = load_model()
    hl = 0.185
    ratio = model.raw["anthropometry"]["breadth_to_length_ratio"]
    plain = hand_segments(model, hl)
    # the expected breadth for that length changes nothing; an unknown (NaN) breadth is ignored
    for breadth in (ratio * hl, float("nan"), None):
        same = hand_segments(model, hl, breadth)
        np.testing.assert_allclose(same.mass, plain.mass, rtol=1e-13)
    s = 1.1
    wide = hand_segments(model, hl, s * ratio * hl)
    np.testing.assert_allclose(wide.length, plain.length, rtol=1e-14)           # lengths from HL only
    np.testing.assert_allclose(wide.radius_proximal, s * np.asarray(plain.radius_proximal), rtol=1e-13)
    np.testing.assert_allclose(wide.mass, s**2 * np.asarray(plain.mass), rtol=1e-13)
    np.testing.assert_allclose(wide.com, plain.com, rtol=1e-13)                # COM is scale-free in radii
    r = np.asarray(wide.inertia) / np.asarray(plain.inertia)                   # L^2 r^2 and r^4 terms
    assert np.all((r > s**2) & (r < s**4))


def test_fractions_function_vmaps_over_samples():
    import jax

    model = load_model()
    lf, rf = model.length_fractions(), model.radius_fractions()
    hls = np.array([0.17, 0.19, 0.21])
    scales = np.array([0.9, 1.0, 1.1])
    batched = jax.vmap(lambda h, s: segments_from_fractions(h, lf, rf, model.density, s))(hls, scales)
    for i in range(3):
        one = segments_from_fractions(hls[i], lf, rf, model.density, scales[i])
        np.testing.assert_allclose(batched.inertia[i], one.inertia, rtol=1e-13)
    assert batched.mass.shape == (3, 4, 3)
