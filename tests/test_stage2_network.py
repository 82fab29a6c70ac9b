"""A tendon network that is not the digit's solves through the same orchestrator (issue 19, item 4), and the QP
backends are interchangeable."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

import handdyn
from handdyn.stage2.backends import DualNewton, InteriorPoint
from handdyn.stage2.forces import (DIGIT_PROBLEM, INFEASIBLE, OPTIMAL, network_problem, solve_network_forces,
                                   solve_tendon_forces)
from handdyn.stage2.batch import Problem
from handdyn.stage2.network import MomentArm, TendonNetwork
from handdyn.stage2.tendons import excursion_g, tendon_params


def chain_network():
    """A 2-joint chain with 3 tendons: a flexor of j1 (excursion model), an extensor of j2 (constant radius)
    and a biarticular one crossing both; no extensor mechanism, no alpha."""
    return TendonNetwork(
        tendons=("flex", "ext", "bi"), joints=("j1", "j2"),
        arms=(MomentArm("flex", "j1", "excursion", d=0.008, y=0.002), MomentArm("ext", "j2", "constant", value=-0.006),
              MomentArm("bi", "j1", "constant", value=0.004), MomentArm("bi", "j2", "constant", value=-0.003)),
        pcsa=np.array([2e-4, 1.5e-4, 1e-4]), specific_tension=35e4, objective=("flex", "ext", "bi"))


def frames(n, seed=0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.0, 1.4, (n, 2))
    # within what F_max allows (flexor 70 N x 8-11 mm, extensor 52.5 N x 6 mm, biarticular 35 N)
    tau = np.stack([rng.uniform(0.005, 0.15, n), -rng.uniform(0.005, 0.15, n)], axis=1)
    return th, tau


def scipy_reference(th, tau, net):
    """SLSQP on the same QP (physical units, forces scaled by 100 N), one frame."""
    M = np.array([[0.008 + 0.002 * float(excursion_g(th[0])), 0.0, 0.004], [0.0, -0.006, -0.003]])
    w = 1.0 / net.pcsa ** 2 * 1e-8
    s = 100.0
    res = minimize(lambda f: np.sum(w * (s * f) ** 2), np.full(3, 0.1), jac=lambda f: 2 * w * s * s * f,
                   constraints=[{"type": "eq", "fun": lambda f: M @ (s * f) - tau, "jac": lambda f: M * s}],
                   bounds=[(0, fm / s) for fm in net.fmax], method="SLSQP", options=dict(ftol=1e-15, maxiter=500))
    assert res.success, res.message
    return s * res.x


def test_small_network_matches_scipy():
    net = chain_network()
    th, tau = frames(12)
    res = solve_network_forces(th, tau, net)
    assert res.success, res.message
    assert res.forces.shape == (12, 3) and res.alpha.shape == (12, 0)
    assert np.max(res.residual) < 1e-9
    for i in range(12):
        ref = scipy_reference(th[i], tau[i], net)
        w = 1.0 / net.pcsa ** 2
        j_ref = np.sum(w * ref ** 2)
        assert abs(res.objective[i] - j_ref) <= 1e-6 * j_ref, (i, res.objective[i], j_ref)
        np.testing.assert_allclose(res.forces[i], ref, rtol=1e-6, atol=1e-6 * np.max(ref))
    # the layout comes from the data: 3 forces, 2 moment rows, nothing else
    lay = network_problem(net).cell
    assert lay.variables == ("flex", "ext", "bi") and lay.rows == ("moment:j1", "moment:j2")


def test_small_network_reports_an_infeasible_frame():
    net = chain_network()
    th, tau = frames(3)
    tau[1, 1] = +0.2          # no tendon extends j1 / flexes j2: cannot be balanced with F >= 0
    res = solve_network_forces(th, tau, net)
    assert res.status[1] == INFEASIBLE and np.all(np.isnan(res.forces[1]))
    assert res.status[0] == OPTIMAL and res.status[2] == OPTIMAL


def test_backend_swap_small_network():
    """The dual Newton method as the cold backend gives the interior point's forces."""
    net = chain_network()
    th, tau = frames(40, seed=3)
    ipm = solve_network_forces(th, tau, net)
    dual = solve_network_forces(th, tau, net, problem=network_problem(net, cold=DualNewton(), warm=InteriorPoint()))
    assert ipm.success and dual.success
    np.testing.assert_allclose(dual.forces, ipm.forces, rtol=1e-7, atol=1e-9 * np.max(ipm.forces))


def test_backend_swap_digit():
    """The digit's convex variant solved by each backend: the same forces on the frames both solve (the dual
    method does not impose upper bounds, so a frame with a binding F_max is left to the interior point)."""
    p = tendon_params(handdyn.load_model())
    rng = np.random.default_rng(7)
    th = np.radians(rng.uniform([-10, 0, 0], [90, 100, 80], (15, 4, 3)))
    tau = rng.choice([-1.0, 1.0], (15, 4, 3)) * 10 ** rng.uniform(-5, np.log10(5e-3), (15, 4, 3))
    ipm = solve_tendon_forces(th, tau, p, passive=False, form="variant")
    swapped = Problem(DIGIT_PROBLEM.cell, DIGIT_PROBLEM.point, cold=DualNewton(), warm=DualNewton())
    dual = solve_tendon_forces(th, tau, p, passive=False, form="variant", problem=swapped)
    both = (ipm.status == OPTIMAL) & (dual.status == OPTIMAL)
    assert both.mean() > 0.8, both.mean()
    F1, F2 = ipm.forces[both], dual.forces[both]
    big = np.max(F1, axis=-1, keepdims=True)
    assert np.all(np.abs(F2 - F1) <= 1e-6 * big), np.max(np.abs(F2 - F1) / big)
    np.testing.assert_allclose(dual.objective[both], ipm.objective[both], rtol=1e-8)


def test_abduction_torque_network_reproduces_the_digit_and_balances_a_given_moment():
    """The finger network with its MCP ab/adduction axis as a joint (issue 20): with a zero ab/adduction
    torque it is the source's problem (the same forces as the digit's solver, printed form, passive MCP
    torque included); with a nonzero one the solved forces balance it through the abd moment arms."""
    from handdyn.stage2.forces import solve_abduction_forces
    from handdyn.stage2.tendons import moment_arms

    p = tendon_params(handdyn.load_model())
    rng = np.random.default_rng(8)
    th = np.radians(rng.uniform([0, 5, 5], [70, 90, 60], (12, 4, 3)))
    tau = 10 ** rng.uniform(-4, np.log10(3e-3), (12, 4, 3))           # flexion torques, N m
    seed = solve_tendon_forces(th, tau, p)
    th4 = np.concatenate([th, np.zeros_like(th[..., :1])], axis=-1)
    zero = solve_abduction_forces(th4, np.concatenate([tau, np.zeros_like(tau[..., :1])], axis=-1), p)
    ok = (seed.status == OPTIMAL) & (zero.status == OPTIMAL)
    assert ok.mean() > 0.9, ok.mean()
    big = np.max(seed.forces[ok], axis=-1, keepdims=True)
    assert np.all(np.abs(zero.forces[ok] - seed.forces[ok]) <= 1e-6 * big)
    # a given ab/adduction torque (ulnar +) is balanced: the abd row of M F equals it
    t_abd = rng.choice([-1.0, 1.0], (12, 4)) * 10 ** rng.uniform(-5, -3.5, (12, 4))
    res = solve_abduction_forces(th4, np.concatenate([tau, t_abd[..., None]], axis=-1), p)
    good = res.status == OPTIMAL
    assert good.mean() > 0.8, good.mean()
    M = np.asarray(moment_arms(th, p))                                # (12, 4, 4, 11), rows mcp pip dip abd
    mom = np.einsum("...rk,...k->...r", M, res.forces)
    np.testing.assert_allclose(mom[good][:, 3], t_abd[good], atol=1e-7)
    np.testing.assert_allclose(mom[good][:, :3], (tau - np.asarray(res.tau_passive)[..., :3])[good], atol=1e-7)
