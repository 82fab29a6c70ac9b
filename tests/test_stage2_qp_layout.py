"""Stage II tendon network as data and its declared QP layout (issue 19, item 4).

The layout generated from ``network.finger_network`` must be exactly the 11-tendon problem the solver had
before the network existed: the reference below is a frozen copy of the hand-counted ``_pairs``/``_build`` of
``stage2/forces.py`` at 35b7076.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import handdyn
from handdyn.stage2.forces import DIGIT_PROBLEM, flatten_frames, network_frames
from handdyn.stage2.qp_layout import make_layout
from handdyn.stage2.network import MomentArm, NetworkError, NetworkRow, Term, TendonNetwork, finger_network
from handdyn.stage2.tendons import tendon_params

jax.config.update("jax_enable_x64", True)

# ---------------------------------------------------------------------------------- frozen reference
_MREF = 0.01
_MCP_COLS = (0, 1, 6, 7, 8, 9, 10)


def old_pairs(cell):
    pr = []
    pr += [(0, 0), (0, 2)]
    pr += [(1, k) for k in (0, 1, 3, 4, 5)]
    pr += [(2, k) for k in _MCP_COLS]
    pr += [(3, k) for k in _MCP_COLS]
    pr += [(4, 2), (4, 5), (4, 4)]
    pr += [(5, 3), (5, 12), (5, 14), (5, 9), (5, 10)] + ([(5, 15), (5, 17)] if cell else [])
    pr += [(6, 4), (6, 9), (6, 10), (6, 13)] + ([(6, 15), (6, 17)] if cell else [])
    pr += [(7, 5), (7, 9), (7, 10), (7, 13)] + ([(7, 15), (7, 17)] if cell else [])
    pr += [(8, 8), (8, 11), (8, 12), (9, 6), (9, 13), (9, 14)]
    if cell:
        pr += [(10, 9), (10, 15), (10, 16), (11, 10), (11, 17), (11, 18)]
    return pr


def old_build(M, tau, fmax, wgt, chi_rb, chi_ub, keu, ker, lo, hi, kappa, cell):
    s = jnp.maximum(jnp.max(jnp.abs(tau), axis=-1) / _MREF, jnp.maximum(jnp.abs(keu), jnp.abs(ker)))
    s = jnp.where(s > 0, s, 1.0)
    one = jnp.ones_like(s)
    w = hi - lo
    Mr = M / _MREF
    vals = [Mr[:, 2, 0], Mr[:, 2, 2]]
    vals += [Mr[:, 1, k] for k in (0, 1, 3, 4, 5)]
    vals += [Mr[:, 0, k] for k in _MCP_COLS]
    vals += [Mr[:, 3, k] for k in _MCP_COLS]
    vals += [one, -chi_rb, -chi_ub]
    vals += [one, -one, -one, -(1 - 2 * lo), -kappa * (1 - 2 * lo)] + ([2 * w, 2 * kappa * w] if cell else [])
    vals += [one, -lo, -lo, -one] + ([-w, -w] if cell else [])
    vals += [one, -lo, -lo, -one] + ([-w, -w] if cell else [])
    vals += [one, -one, -one, one, -one, -one]
    if cell:
        vals += [one, -one, -one, one, -one, -one]
    a = jnp.stack(vals)
    z = jnp.zeros_like(s)
    rows = [tau[:, 2] / _MREF, tau[:, 1] / _MREF, tau[:, 0] / _MREF, z, z, keu + ker, -keu, -ker, z, z]
    if cell:
        rows += [z, z]
    b = jnp.stack(rows) / s
    n = 19 if cell else 15
    h = jnp.concatenate([wgt.T * 1e-8, jnp.zeros((n - 11,) + s.shape)], axis=0)
    ub = fmax.T / s
    ub = jnp.where(ub > 1e4, jnp.inf, ub)
    u = jnp.concatenate([ub, jnp.full((n - 11,) + s.shape, jnp.inf)], axis=0)
    return (h, a, b, u), s


def old_dobj(x, lam, kappa):
    dA_x5 = 2 * x[9] + 2 * kappa * x[10]
    dA_x67 = -(x[9] + x[10])
    return -2.0 * (lam[5] * dA_x5 + (lam[6] + lam[7]) * dA_x67)


# ---------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def params():
    return tendon_params(handdyn.load_model())


@pytest.fixture(scope="module")
def frames(params):
    rng = np.random.default_rng(3)
    th = np.radians(rng.uniform([-10, 0, 0], [90, 100, 80], (20, 4, 3)))
    tau = rng.choice([-1.0, 1.0], (20, 4, 3)) * 10 ** rng.uniform(-5, np.log10(5e-3), (20, 4, 3))
    mask = np.array([1, 1, 0, 0, 0, 0, 1, 1, 1, 0, 1], bool)
    p = params._replace(keps_ub=np.linspace(0.1, 0.4, 4), keps_rb=np.linspace(-0.3, 0.2, 4))
    fr, *_ = flatten_frames(th, tau, p, True, mask)
    return th, tau, p, mask, fr


@pytest.mark.parametrize("cell", [True, False])
def test_layout_generates_todays_pairs(cell):
    lay = DIGIT_PROBLEM.cell if cell else DIGIT_PROBLEM.point
    assert list(lay.pairs) == old_pairs(cell)
    assert (lay.n, lay.m) == ((19, 12) if cell else (15, 10))
    st = lay.structure
    assert (st.rows, st.cols) == tuple(map(tuple, zip(*old_pairs(cell))))
    # lookup by name
    assert lay.var("eip") == 10 and lay.var("w:a_ui:ui") == 11 and lay.var("w':a_lum:lum") == 14
    assert lay.row("moment:dip") == 0 and lay.row("net:es") == 5 and lay.row("lift:a_lum:lum") == 9
    if cell:
        assert lay.var("p:a_le:edc") == 15 and lay.var("p':a_le:eip") == 18 and lay.row("interval:a_le:eip") == 11
    # interned: the same structure is the same object (a static argument of the compiled calls)
    assert make_layout(finger_network(tendon_params(handdyn.load_model())), cell) is lay


@pytest.mark.parametrize("cell,kappa", [(True, 0), (True, 1), (False, 0), (False, 1)])
def test_layout_generates_todays_matrices_bitwise(frames, cell, kappa):
    *_, fr = frames
    lay = DIGIT_PROBLEM.cell if cell else DIGIT_PROBLEM.point
    B = fr.M.shape[0]
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 1, B)
    hi = lo + (rng.uniform(0, 1 - lo) if cell else 0.0)
    qp, s = jax.jit(lambda f, l, h: lay.build(f, l, h, kappa))(fr, lo, hi)
    P = fr.params
    ref, s0 = jax.jit(lambda *a: old_build(*a, kappa, cell))(fr.M, fr.tau_net, fr.fmax, fr.weight, P[:, 0], P[:, 1],
                                                           P[:, 2], P[:, 3], lo, hi)
    for new, old in zip((*qp, s), (*ref, s0)):
        np.testing.assert_array_equal(np.asarray(new), np.asarray(old))
    # the envelope derivative, on a random point and multipliers
    x = rng.standard_normal((19, B))
    lam = rng.standard_normal((12, B))
    np.testing.assert_array_equal(np.asarray(lay.dobj(x, lam, kappa)), np.asarray(old_dobj(x, lam, kappa)))
    # and compiled: XLA rounds the expression it is given (``-x9 + -x10`` is not ``-(x9 + x10)`` there), and in
    # the compiled evaluation a last-bit change of dJ/da moved the a_LE search at a near-tie (1e-7 N)
    np.testing.assert_array_equal(np.asarray(jax.jit(lambda x, l: lay.dobj(x, l, kappa))(x, lam)),
                                  np.asarray(jax.jit(lambda x, l: old_dobj(x, l, kappa))(x, lam)))


def test_point_padding_matches_todays(frames):
    x = np.random.default_rng(2).standard_normal((15, 7))
    old = np.concatenate([x, np.zeros_like(x[:1]), x[9:10], np.zeros_like(x[:1]), x[10:11]], axis=0)
    np.testing.assert_array_equal(np.asarray(DIGIT_PROBLEM.point.pad_point(x)), old)


def test_network_moment_arms_are_the_tendon_model(frames):
    """The digit network's arm records evaluate to exactly ``tendons.moment_arms`` (the generic path)."""
    th, tau, p, mask, fr = frames
    net = finger_network(p)
    fr2, lead, M2, _ = network_frames(th, tau, net, cost_mask=mask)
    _, _, M1, _ = flatten_frames(th, tau, p, False, mask)
    np.testing.assert_array_equal(M2, M1)
    np.testing.assert_array_equal(fr2.fmax, fr.fmax)
    np.testing.assert_array_equal(fr2.weight, fr.weight)
    np.testing.assert_array_equal(fr2.params, fr.params)


def _three_tendon(**over):
    kw = dict(tendons=("flex", "ext", "bi"), joints=("j1", "j2"),
              arms=(MomentArm("flex", "j1", "excursion", d=0.008, y=0.002), MomentArm("ext", "j2", "constant", value=-0.006),
                    MomentArm("bi", "j1", "constant", value=0.004), MomentArm("bi", "j2", "constant", value=-0.003)),
              pcsa=np.array([2e-4, 1.5e-4, 1e-4]), specific_tension=35e4, objective=("flex", "ext", "bi"))
    kw.update(over)
    return TendonNetwork(**kw)


@pytest.mark.parametrize("change,match", [
    (dict(arms=(MomentArm("flx", "j1", value=0.01),)), "unknown tendon 'flx'"),
    (dict(arms=(MomentArm("flex", "j3", value=0.01),)), "tendon 'flex' about unknown axis 'j3'"),
    (dict(arms=(MomentArm("flex", "j1", "spline", value=0.01),)), "unknown moment-arm model 'spline'"),
    (dict(pcsa=np.array([2e-4, np.nan, 1e-4])), "tendon 'ext' is in the objective but has no positive PCSA"),
    (dict(pcsa=np.array([2e-4, 1e-4])), r"pcsa has last axis \(2,\)"),
    (dict(rows=(NetworkRow("r1", (Term("flex"), Term("ext", alpha="a", alpha_coef=1.0))),)), "unknown alpha 'a'"),
    (dict(rows=(NetworkRow("r1", (Term("flex"), Term("ext", param="chi"))),)), "row 'r1': unknown parameter 'chi'"),
    (dict(tendons=("flex", "ext", "flex")), "duplicate tendon name"),
])
def test_network_validation_names_the_offender(change, match):
    with pytest.raises(NetworkError, match=match):
        _three_tendon(**change)
    # a ValueError too (and an InputError for the command line)
    assert issubclass(NetworkError, ValueError) and issubclass(NetworkError, handdyn.errors.InputError)
