"""Stage I actuator: rising functions and torque components (SPEC 5.1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import handdyn  # noqa: F401
from handdyn.stage1.actuator import (FAMILIES, ActuatorParams, actuator_stiffness, actuator_torque, get_family,
                                     q_gamma, q_lognormal, q_printed, regressors, s_beta, s_lognormal)
from handdyn.errors import InputError


def test_gamma_cdf_matches_scipy_and_is_monotone():
    t = np.linspace(0, 2, 201)
    for a in (1.0, 7.5, 50.0):
        q = np.asarray(q_gamma(t, 1.0, a))
        np.testing.assert_allclose(q, stats.gamma.cdf(t, 3, scale=1 / a), atol=1e-12)
        assert np.all(np.diff(q) >= -1e-15) and q[0] == 0.0


def test_printed_form_overshoots_one():
    t = np.linspace(0, 3, 3001)
    q = np.asarray(q_printed(t, 1.0, 5.0))
    assert q.max() > 1.05          # the SPEC's reason for not using it by default
    np.testing.assert_allclose(q, 1 - (1 - 5 * t + 2.5 * t**2) * np.exp(-5 * t), atol=1e-12)


def test_beta_density_on_clipped_normalized_time():
    T = 0.8
    t = np.array([0.0, 0.2, 0.4, 0.8, 1.2])
    for b in (1.0, 1.5, 7.0):
        s = np.asarray(s_beta(t, T, b))
        u = np.clip(t / T, 0, 1)
        np.testing.assert_allclose(s[1:], b * u[1:] ** (b - 1), rtol=1e-12)
        assert s[-1] == pytest.approx(b)    # clipped at u = 1
    assert float(s_beta(0.0, T, 1.0)) == pytest.approx(1.0)
    assert float(s_beta(0.0, T, 3.0)) == pytest.approx(0.0, abs=1e-300)
    # integral of Beta(b, 1) density over u in [0, 1] is 1 (S0 = 1)
    u = np.linspace(0, 1, 20001)
    assert np.trapezoid(np.asarray(s_beta(u * T, T, 4.0)), u) == pytest.approx(1.0, abs=1e-6)


def test_lognormal_family():
    t = np.linspace(0, 2, 401)
    q = np.asarray(q_lognormal(t, 1.0, 10.0))
    assert q[0] == 0 and np.all(np.diff(q) >= -1e-15) and q[-1] > 0.99
    assert float(q_lognormal(2.6740603137235753 / 10.0, 1.0, 10.0)) == pytest.approx(0.5)
    u = np.linspace(1e-6, 1, 20001)
    s = np.asarray(s_lognormal(u, 1.0, 5.0))
    assert np.all(np.isfinite(s)) and s.max() > 0
    assert set(FAMILIES) >= {"gamma", "printed", "lognormal"}
    with pytest.raises(InputError):
        get_family("nope")


def _params(seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([np.exp(rng.uniform(np.log(1e-6), np.log(1e-2), (4, 3))), rng.uniform(1, 50, (2, 3))])


@pytest.mark.parametrize("family", ["gamma", "printed", "lognormal"])
def test_components_sum_and_formula(family):
    p = _params(1)
    rng = np.random.default_rng(2)
    th, w, the, we = (rng.normal(size=3) for _ in range(4))
    t, T = 0.3, 0.9
    out = actuator_torque(t, T, th, w, the, we, p, family)
    fam = get_family(family)
    q, s = np.asarray(fam.flexor(t, T, p[4])), np.asarray(fam.extensor(t, T, p[5]))
    d, dd = th - the, w - we
    np.testing.assert_allclose(out.tau_flex, -q * (p[0] * d + p[2] * dd), rtol=1e-12)
    np.testing.assert_allclose(out.tau_ext, -s * (p[1] * d + p[3] * dd), rtol=1e-12)
    np.testing.assert_allclose(out.tau, out.tau_flex + out.tau_ext, rtol=1e-12)
    # both components pull toward theta_end (SPEC 5.1): positive torque when below the target at rest
    o2 = actuator_torque(t, T, the - 0.5, we, the, we, p, family)
    assert np.all(np.asarray(o2.tau_flex) > 0) and np.all(np.asarray(o2.tau_ext) >= 0)
    # regressors are the linear map from the four gains to the torque
    A = np.asarray(regressors(t, T, th, w, the, we, p[4], p[5], family))
    np.testing.assert_allclose(A @ np.array([0, 0, 0, 0]) + (A * p[:4].T).sum(-1), out.tau, rtol=1e-12)
    # the stiffness used by the integrator is the exact diagonal Jacobian of the torque
    jt = jax.jacfwd(lambda x: actuator_torque(t, T, x, w, the, we, p, family).tau)(jnp.asarray(th))
    jw = jax.jacfwd(lambda x: actuator_torque(t, T, th, x, the, we, p, family).tau)(jnp.asarray(w))
    kp, kd = actuator_stiffness(t, T, p, family)
    np.testing.assert_allclose(np.diag(jt), kp, rtol=1e-12)
    np.testing.assert_allclose(np.diag(jw), kd, rtol=1e-12)


def test_params_roundtrip():
    p = _params(3)
    ap = ActuatorParams.from_array(p.ravel())
    np.testing.assert_array_equal(np.asarray(ap.as_array()), p)
    assert np.asarray(ap.alpha).shape == (3,)
