"""Stage II tendon model: excursion moment arms, sparsity, digit scaling, passive torque, parameter file."""

from __future__ import annotations

import numpy as np
import pytest

import handdyn
from handdyn.errors import ModelFileError
from handdyn.stage2.tendons import (MOMENT_MASK, TENDONS, excursion_g, finger_length_ratios, moment_arms,
                                    objective_mask, passive_torque, tendon_names, tendon_params)


@pytest.fixture(scope="module")
def model():
    return handdyn.load_model()


@pytest.fixture(scope="module")
def params(model):
    return tendon_params(model)


def test_g_closed_form_and_series():
    assert float(excursion_g(0.0)) == 0.0
    assert float(excursion_g(np.pi / 2)) == pytest.approx(np.pi / 2 - 1, rel=1e-12)   # m(90 deg) = d + 0.571 y
    th = np.array([-1.5, -0.3, 0.0099, 0.0101, 0.7, 1.9])
    ref = th / (2 * np.sin(th / 2) ** 2) - 1 / np.tan(th / 2)
    assert np.allclose(np.asarray(excursion_g(th)), ref, rtol=1e-12, atol=1e-14)


def test_moment_arm_is_derivative_of_excursion(params):
    # eq. 4.10 E = theta d + 2 y (1 - (theta/2) / tan(theta/2)); eq. 4.13 m = dE/dtheta
    d, y = 5.457e-3, 5.193e-3
    th = np.linspace(0.05, 1.7, 30)
    E = lambda t: t * d + 2 * y * (1 - (t / 2) / np.tan(t / 2))   # noqa: E731
    h = 1e-6
    num = (E(th + h) - E(th - h)) / (2 * h)
    assert np.allclose(d + y * np.asarray(excursion_g(th)), num, rtol=1e-7)


def test_sparsity_and_signs(params):
    rng = np.random.default_rng(3)
    th = np.radians(rng.uniform(-20, 100, (50, 4, 3)))
    M = np.asarray(moment_arms(th, params))
    assert M.shape == (50, 4, 4, 11)
    assert np.all(M[..., ~MOMENT_MASK] == 0)
    flex = M[..., :3, :]
    for k, name in enumerate(TENDONS):
        col = flex[..., k][..., MOMENT_MASK[:3, k]]
        if name in ("fdp", "fds", "lum", "ri", "ui"):
            assert np.all(col > 0), name
        else:
            assert np.all(col < 0), name


def test_index_moment_arms_reproduce_table_4_1_means(params):
    # the d, y defaults were derived from Table 4.1 (mm) over an assumed uniform ROM 0-90/100/80 deg
    p0 = params.digit(0)
    rom = np.radians([90.0, 100.0, 80.0])
    th = np.linspace(0, 1, 4001)[1:, None] * rom
    M = np.asarray(moment_arms(th, p0)) * 1e3          # (n, 4 rows, 11)
    assert M[:, 2, 0].mean() == pytest.approx(3.04, rel=0.01)     # DIP FDP
    assert M[:, 1, 0].mean() == pytest.approx(7.05, rel=0.01)     # PIP FDP
    assert M[:, 1, 1].mean() == pytest.approx(5.27, rel=0.01)     # PIP FDS
    assert M[:, 0, 0].mean() == pytest.approx(10.56, rel=0.01)    # MCP FDP
    assert M[:, 0, 1].mean() == pytest.approx(11.78, rel=0.01)    # MCP FDS
    assert -M[:, 2, 2].mean() == pytest.approx(1.88, rel=1e-9)    # TE
    assert -M[:, 1, 3].mean() == pytest.approx(2.92, rel=1e-9)    # ES


def test_digits_scaled_by_finger_length(model, params):
    ratio = finger_length_ratios(model)
    fr = np.asarray(model.length_fractions()).sum(1)
    assert np.allclose(ratio, fr / fr[0])
    th = np.radians(np.array([30.0, 40.0, 20.0]))
    M = np.asarray(moment_arms(np.broadcast_to(th, (4, 3)), params))
    assert np.allclose(M[1:], M[0] * ratio[1:, None, None], rtol=1e-12)


def test_tendon_names_and_virtual_muscles(params):
    assert tendon_names("index")[10] == "eip"
    assert tendon_names("middle")[10] == "virtual"
    assert tendon_names("little")[8] == "adq" and tendon_names("little")[10] == "edq"
    pcsa = np.asarray(params.pcsa)
    assert pcsa[1, 10] < 1e-2 * pcsa[0, 10] and pcsa[2, 10] < 1e-2 * pcsa[0, 10]
    assert pcsa[3, 8] == pcsa[0, 8]           # ADQ takes UI properties
    fmax = np.asarray(params.fmax)
    assert fmax[0, 0] == pytest.approx(30.0 * 4.79)      # 30 N/cm^2 x 4.79 cm^2
    assert np.all(np.isinf(fmax[:, 2:6]))               # bands are not muscles


def test_passive_torque_cubic(params):
    t0 = 0.35
    tp = lambda t: float(np.asarray(passive_torque(np.array([t, 0.0, 0.0]), params.digit(0)))[0, 0])  # noqa: E731
    assert abs(tp(t0)) < 1e-9
    h = 1e-5
    k0 = -(tp(t0 + h) - tp(t0 - h)) / (2 * h)
    k90 = -(tp(np.pi / 2 + h) - tp(np.pi / 2 - h)) / (2 * h)
    assert 0.025 <= k0 <= 0.058                  # Esteki & Mansour 1996 mid-range stiffness
    assert k90 == pytest.approx(0.20, rel=0.01)  # inside Kuo & Deshpande 2012's 0.016-0.21
    assert tp(np.pi / 2) < 0 < tp(0.0)          # extends beyond rest, flexes below it
    z = np.asarray(passive_torque(np.array([1.0, 1.0, 1.0]), params.digit(0)))
    assert z[0, 1] == 0 and z[0, 2] == 0


def test_objective_set_configurable(model):
    m2 = handdyn.load_model(overrides={"tendons": {"objective_set": ["fdp", "fds", "edc"]}})
    mask = objective_mask(m2)
    assert mask.tolist() == [True, True] + [False] * 7 + [True, False]
    assert objective_mask(model).sum() == 6
    with pytest.raises(ModelFileError):
        objective_mask(handdyn.load_model(overrides={"tendons": {"objective_set": ["te"]}}))
    with pytest.raises(ModelFileError):
        objective_mask(handdyn.load_model(overrides={"tendons": {"objective_set": ["nope"]}}))


def test_tendon_tables_carry_citations(model):
    t = model.raw["tendons"]
    for key, val in t.items():
        if isinstance(val, dict):
            assert isinstance(val.get("citation"), str) and val["citation"].strip(), key
