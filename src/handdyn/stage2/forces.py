"""Stage II solver: joint torques -> forces of the 11 tendons of a digit (source eq. 2.10-2.16, 4.2-4.9).

Per digit and frame the unknowns are F1..F11 >= 0 (``tendons.TENDONS``) and alpha_UI, alpha_LUM,
alpha_LE in [0, 1], subject to 8 equations: the 3 flexion moment balances tau - tau_passive = M F, no MCP
ab/adduction moment, and the four extensor-mechanism constraints as printed (eq. 2.12-2.15)::

    F3 = chi_RB F6 + chi_UB F5
    F4 = (1 - a_UI) F9 + (1 - a_LUM) F7 + (1 - 2 a_LE) F10 + K (eps_UB + eps_RB)
    F5 = a_LE (F10 + F11) + a_LUM F7 - K eps_UB
    F6 = a_LE (F10 + F11) + a_LUM F7 - K eps_RB

minimising J = sum_{i in A} (F_i / PCSA_i)^2 (Pa^2), 0 <= F_i <= F_max,i = specific tension x PCSA_i.

How it is solved exactly (SPEC section 6):

* The products a_UI F9 and a_LUM F7 are lifted exactly: F9 = w + w', F7 = v + v' with w, w', v, v' >= 0
  (w = a_UI F9).  What remains bilinear is a_LE, shared by EDC and EIP.
* For a fixed a_LE the problem is a convex QP.  Over an interval a_LE in [lo, hi] the substitution
  a_LE F10 = lo F10 + (hi - lo) p, 0 <= p <= F10 (same for F11 with q) gives a convex QP whose value is a
  LOWER bound of the printed problem on that interval (exact when lo = hi, and exact for the
  ``(1 - 2 a_LE)(F10 + F11)`` variant on [0, 1]).
* ``form="printed"``: the [0, 1] relaxation gives a lower bound and a candidate a_LE; where the candidate
  does not close the gap, a local search over a_LE from that candidate (plus the anchors 0, 0.5, 1) of
  convex QPs with a safeguarded secant search on dJ/da_LE (envelope theorem, from the QP multipliers)
  finds the minimum (frames it does not settle: a grid scan), and interval relaxations on the grid cells
  certify it (``certified_gap``).  ``form="variant"``: one convex QP, a certified optimum.
* Every frame is scaled first (the problem is positively homogeneous in (tau, K eps)); every returned
  frame is checked in physical units: equation residual, bounds, KKT signs.  A frame that is infeasible
  or did not converge gets NaN forces and its status, never a solution.

The code is split by concern: ``network.py`` (the tendon network as data, :func:`network.finger_network` for
this digit), ``qp_layout.py`` (the QP's variables and rows by name, the matrices), ``backends.py`` (the QP
solvers behind one interface, the compiled evaluation), ``batch.py`` (the batching rule: chunks, buckets,
threads, warm/cold passes), ``search.py`` (the a_LE search and certification); this module flattens the
frames, runs the form's solve, checks every frame and assigns its status (:func:`solve_frames`), for the
digit (:func:`solve_tendon_forces`, :class:`TendonForceSolver`) and for any network
(:func:`solve_network_forces`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._jitcache import cached_jit, release_kernels_if_crowded
from .backends import DualNewton, InteriorPoint, QPBackend
from .batch import DEFAULT_THREADS, FRAME_BLOCK, Problem, frame_blocks, preload, run, size_floor, view
from .qp_layout import Frames, make_layout
from .network import TendonNetwork, finger_network
from .search import search_printed
from .tendons import N_TENDONS, TENDONS, TendonParams, excursion_g, moment_arms, passive_torque

# status codes of a frame
OPTIMAL, INFEASIBLE, MAX_ITER, INACCURATE = 0, 1, 2, 3
STATUS_NAMES = {OPTIMAL: "optimal", INFEASIBLE: "infeasible", MAX_ITER: "max_iter", INACCURATE: "inaccurate"}
# A frame of a digit that was not solved at all (a joint of it was not recorded): not a solver outcome, so it
# is not in STATUS_NAMES (whose counts describe what the solver did) but has its own code and name.
NOT_COMPUTED = -1
NOT_COMPUTED_NAME = "not computed"

#: the default objective set of the digit (source eq. 2.16)
DEFAULT_OBJECTIVE = ("fdp", "fds", "lum", "ri", "ui", "eip")


def _structure_params() -> TendonParams:
    # numbers only to build the digit network's STRUCTURE once (its layout does not depend on them)
    pcsa = np.ones(N_TENDONS)
    pcsa[[TENDONS.index(t) for t in ("te", "es", "ub", "rb")]] = np.nan
    return TendonParams(flex_d=np.zeros((2, 3)), flex_y=np.zeros((2, 3)), ext_r=np.ones(4), mcp_const=np.zeros(5),
                        abd=np.zeros(N_TENDONS), pcsa=pcsa, fmax=np.full(N_TENDONS, np.inf), chi_rb=0.0, chi_ub=0.0,
                        keps_ub=0.0, keps_rb=0.0, passive=np.zeros(4))


#: the digit's problem: the 11-tendon network's cell and point layouts, interior point and dual Newton
DIGIT_NETWORK_STRUCTURE: TendonNetwork = finger_network(_structure_params())
DIGIT_PROBLEM = Problem(make_layout(DIGIT_NETWORK_STRUCTURE, True), make_layout(DIGIT_NETWORK_STRUCTURE, False))


class ForceResult(NamedTuple):
    """Result of :func:`solve_tendon_forces`; arrays have the frames' leading shape (...).

    forces (..., 11) N, NaN where status != optimal; alpha (..., 3) a_UI, a_LUM, a_LE, NaN where the muscle
    it multiplies is silent (UI, LUM, EDC+EIP) or the frame failed; objective (...) Pa^2; status (...) int
    (``STATUS_NAMES``); residual (...) largest moment-equation residual (N m: 3 flexion rows and ab/ad)
    of the returned point (of the best point found for failed frames); network_residual (...) largest
    residual of eq. 2.12-2.15 and the lift identities (N); lower_bound (...) Pa^2, a certified lower bound on
    the objective (``form="printed"``: from interval relaxations; ``variant``: the optimum itself);
    certified_gap (...) (objective - lower_bound) / objective; kkt_ok (...) bound multipliers of the
    final convex QP have the right sign; moment_arms (..., 4, 11) m; tau_passive (..., 3) N m;
    form; n_qp total convex QPs solved; success True when every frame is optimal; message.
    """

    forces: np.ndarray
    alpha: np.ndarray
    objective: np.ndarray
    status: np.ndarray
    residual: np.ndarray
    network_residual: np.ndarray
    lower_bound: np.ndarray
    certified_gap: np.ndarray
    kkt_ok: np.ndarray
    moment_arms: np.ndarray
    tau_passive: np.ndarray
    form: str
    n_qp: int
    success: bool
    message: str

    def status_counts(self) -> dict[str, int]:
        """Frames per solver status; frames of digits that were not computed under ``"not computed"``."""
        out = {name: int(np.sum(self.status == code)) for code, name in STATUS_NAMES.items()}
        skipped = int(np.sum(self.status == NOT_COMPUTED))
        return {**out, NOT_COMPUTED_NAME: skipped} if skipped else out


def embed_digits(result: ForceResult, digits, n_digits: int, *, reason="a joint was not recorded",
                 names=None) -> ForceResult:
    """The :class:`ForceResult` of frames (n, len(digits)) solved for the digits ``digits`` (indices), placed
    into the full layout (n, n_digits): the other digits come out as not computed (status ``NOT_COMPUTED``,
    forces and every number NaN, ``kkt_ok`` False), never as a solved movement; ``message`` names them with
    ``reason`` (one string, or {index: reason} per digit; ``names`` the chains' names, default the indices).
    ``success`` keeps its meaning (every solved frame optimal)."""
    sel = np.asarray(digits, int)
    n = np.asarray(result.status).shape[0]
    missing = [d for d in range(int(n_digits)) if d not in set(sel.tolist())]

    def full(a, fill, dtype=float):
        a = np.asarray(a)
        out = np.full((n, int(n_digits)) + a.shape[2:], fill, dtype=dtype)
        out[:, sel] = a
        return out

    msg = result.message
    if missing and isinstance(reason, str) and names is None:
        msg += f"; digit(s) {missing} not computed ({reason})"
    elif missing:
        label = (lambda d: str(d)) if names is None else (lambda d: str(names[d]))
        why = (lambda d: reason) if isinstance(reason, str) else (lambda d: reason.get(d, "not solved"))
        msg += "; not computed: " + "; ".join(f"{label(d)} ({why(d)})" for d in missing)
    return result._replace(forces=full(result.forces, np.nan), alpha=full(result.alpha, np.nan),
                           objective=full(result.objective, np.nan),
                           status=full(result.status, NOT_COMPUTED, int),
                           residual=full(result.residual, np.nan),
                           network_residual=full(result.network_residual, np.nan),
                           lower_bound=full(result.lower_bound, np.nan),
                           certified_gap=full(result.certified_gap, np.nan),
                           kkt_ok=full(result.kkt_ok, False, bool),
                           moment_arms=full(result.moment_arms, np.nan),
                           tau_passive=full(result.tau_passive, np.nan), message=msg)




def _arms_passive(theta, params: TendonParams):
    return moment_arms(theta, params), passive_torque(theta, params)


# one compiled call instead of ~60 eagerly dispatched operations (~10 ms per solve of a short movement)
_arms_passive_jit = cached_jit(_arms_passive)


def _weights(pcsa, mask):
    """1/PCSA^2 (m^-4) on the objective set ``mask``, 0 elsewhere; a ValueError if a unit in it has no PCSA."""
    weight = np.where(mask, 1.0 / np.where(np.isfinite(pcsa) & (pcsa > 0), pcsa, 1.0) ** 2, 0.0)
    weight = np.where(mask & ~(np.isfinite(pcsa) & (pcsa > 0)), np.nan, weight)
    if np.isnan(weight).any():
        raise ValueError("objective set contains a unit without a positive PCSA")
    return weight


def flatten_frames(theta, tau, params: TendonParams, passive: bool, cost_mask):
    """The digit's frames flattened: (:class:`~handdyn.stage2.qp_layout.Frames` of B frames, leading shape,
    moment arms (..., 4, 11) m, passive torque (..., 3) N m).  Row parameters in the network's order
    (chi_rb, chi_ub, keps_ub, keps_rb: ``DIGIT_NETWORK_STRUCTURE.parameter_names``)."""
    th = jnp.asarray(theta, dtype=float)
    tq = jnp.asarray(tau, dtype=float)
    M, tp = _arms_passive_jit(th, params)
    if not passive:
        tp = jnp.zeros_like(th)
    lead = jnp.broadcast_shapes(M.shape[:-2], tq.shape[:-1], tp.shape[:-1], jnp.shape(params.fmax)[:-1],
                                jnp.shape(params.chi_rb))
    M = np.asarray(jnp.broadcast_to(M, lead + (4, N_TENDONS)))
    tp = np.asarray(jnp.broadcast_to(tp, lead + (3,)))
    tq = np.asarray(jnp.broadcast_to(tq, lead + (3,)))
    pcsa = np.broadcast_to(np.asarray(params.pcsa, float), lead + (N_TENDONS,))
    weight = _weights(pcsa, np.asarray(cost_mask, bool))

    def b(x, extra=()):
        return np.broadcast_to(np.asarray(x, float), lead + extra).reshape((-1,) + extra)

    P = np.stack([b(getattr(params, k)) for k in DIGIT_NETWORK_STRUCTURE.parameter_names], axis=1)
    fr = Frames(M.reshape(-1, 4, N_TENDONS), (tq - tp).reshape(-1, 3), b(params.fmax, (N_TENDONS,)),
                weight.reshape(-1, N_TENDONS), P)
    return fr, lead, M, tp


def _network_arms(theta, D, Y, C, spec, n_axes: int, n_tendons: int):
    """Moment arms (..., A, n) m of a network: ``spec`` (static) lists per nonzero (axis, tendon, model, k,
    joint): model 0 constant C[..., k], 1 excursion D[..., k] + Y[..., k] g(theta[..., joint])."""
    th = jnp.asarray(theta)
    g = excursion_g(th)
    shape = jnp.broadcast_shapes(th.shape[:-1], D.shape[:-1], C.shape[:-1])
    z = jnp.zeros(shape)
    ent = {}
    for ax, t, model, k, j in spec:
        v = C[..., k] if model == 0 else D[..., k] + Y[..., k] * g[..., j]
        ent[(ax, t)] = jnp.broadcast_to(v, shape)
    return jnp.stack([jnp.stack([ent.get((a, t), z) for t in range(n_tendons)], -1) for a in range(n_axes)], -2)


_network_arms_jit = cached_jit(_network_arms, static_argnames=("spec", "n_axes", "n_tendons"))


def network_frames(theta, tau, network: TendonNetwork, *, tau_passive=None, cost_mask=None):
    """Frames of any network: theta, tau (..., J) rad, N m (J = ``network.joints``), tau_passive (..., J)
    N m or None, cost_mask (n,) bool or None (the network's objective).  Moment arms from the network's
    arm models (excursion: g of the joint's own angle).  Returns (Frames, leading shape, moment arms
    (..., A, n) m, passive torque (..., J) N m)."""
    nt, J = network.n_tendons, len(network.joints)
    th = jnp.asarray(theta, dtype=float)
    tq = jnp.asarray(tau, dtype=float)
    if th.shape[-1:] != (J,) or tq.shape[-1:] != (J,):
        raise ValueError(f"theta and tau need a last axis of {J} (joints {network.joints}), got "
                         f"{th.shape} and {tq.shape}")
    exc = [a for a in network.arms if a.model == "excursion"]
    con = [a for a in network.arms if a.model == "constant"]

    def stack(vals):
        if not vals:
            return np.zeros((1,))
        arrs = np.broadcast_arrays(*[np.asarray(v, float) for v in vals])
        return np.stack(arrs, axis=-1)

    D, Y, C = stack([a.d for a in exc]), stack([a.y for a in exc]), stack([a.value for a in con])
    ti, axes = network.tendon_index, network.axes
    spec = tuple((axes.index(a.axis), ti(a.tendon), 1, k, network.joints.index(a.axis)) for k, a in enumerate(exc))
    spec += tuple((axes.index(a.axis), ti(a.tendon), 0, k, 0) for k, a in enumerate(con))
    M = _network_arms_jit(th, jnp.asarray(D), jnp.asarray(Y), jnp.asarray(C), spec=spec, n_axes=len(axes),
                          n_tendons=nt)
    tp = jnp.zeros_like(th) if tau_passive is None else jnp.asarray(tau_passive, dtype=float)
    P = [np.asarray(v, float) for v in network.parameters.values()]
    lead = jnp.broadcast_shapes(M.shape[:-2], tq.shape[:-1], tp.shape[:-1], network.fmax.shape[:-1],
                                network.pcsa.shape[:-1], *[p.shape for p in P])
    M = np.asarray(jnp.broadcast_to(M, lead + M.shape[-2:]))
    tp = np.asarray(jnp.broadcast_to(tp, lead + (J,)))
    tq = np.asarray(jnp.broadcast_to(tq, lead + (J,)))
    mask = network.objective_mask() if cost_mask is None else np.asarray(cost_mask, bool)
    weight = _weights(np.broadcast_to(network.pcsa, lead + (nt,)), mask)

    def b(x, extra=()):
        return np.broadcast_to(np.asarray(x, float), lead + extra).reshape((-1,) + extra)

    Pm = np.stack([b(p) for p in P], axis=1) if P else np.zeros((int(np.prod(lead, dtype=int)), 0))
    fr = Frames(M.reshape((-1,) + M.shape[-2:]), (tq - tp).reshape(-1, J), b(network.fmax, (nt,)),
                weight.reshape(-1, nt), Pm)
    return fr, lead, M, tp


def solve_frames(fr: Frames, lead, problem: Problem, *, form: str = "printed", grid: int = 11, refine_iter: int = 10,
                 certify: bool = False, chunk: int = 1024, threads: int = DEFAULT_THREADS, search: str = "local",
                 anchors=(0.0, 0.5, 1.0), step: float = 2e-3, moment_arms=None, tau_passive=None,
                 block: int = FRAME_BLOCK) -> ForceResult:
    """The orchestrator: solve the flattened frames ``fr`` (leading shape ``lead``) of ``problem``, check every
    frame in physical units and assign its status (options as :func:`solve_tendon_forces`; ``block``: frames
    searched at a time, see :func:`~handdyn.stage2.batch.frame_blocks`).  A network without a
    searched coefficient is one convex QP per frame in either form."""
    if form not in ("printed", "variant"):
        raise ValueError("form must be 'printed' or 'variant'")
    if search not in ("local", "grid"):
        raise ValueError("search must be 'local' or 'grid'")
    release_kernels_if_crowded()
    lay = problem.cell
    nt = lay.n_tendons
    B = fr.M.shape[0]
    finite_in = np.all(np.isfinite(fr.tau_net), axis=1) & np.all(np.isfinite(fr.M.reshape(B, -1)), axis=1)
    if not finite_in.all():
        # non-finite inputs: solve a dummy (zero) frame and mark it afterwards (only then a copy: 300,000
        # frames' moment arms are 105 MB, whose first touch cost 0.3 s of a Monte-Carlo solve)
        fr = fr._replace(tau_net=np.where(finite_in[:, None], fr.tau_net, 0.0),
                         M=np.where(finite_in[:, None, None], fr.M, 0.0 if B == 0 else fr.M[0:1] * 0 + 1e-3))
    kw = dict(chunk=chunk, threads=threads, floor=size_floor(min(B, block), chunk))
    # the kernels of this solve load beside each other and beside its first pass (batch.preload)
    preload(problem, kw["floor"] or chunk, point=form == "printed" and lay.searched is not None)
    # the solver works on a view of the packed frames (see batch.FrameView); ``fr`` stays for the checks
    kappa = 1 if form == "variant" else 0
    if form == "variant" or lay.searched is None:
        frv = view(fr, problem)
        zeros, ones = np.zeros(B), np.ones(B)
        ev = run(frv, zeros, ones, kappa, **kw)
        n_qp = B
        best_x, best_obj, best_ok = ev.x, ev.obj, ev.ok
        # in the variant the share of the searched coefficient is (sum p) / (sum G) (digit: EDC + EIP)
        alpha_s = lay.share(ev.x) if lay.searched is not None else np.full(B, np.nan)
        lb = np.where(ev.ok, ev.obj, np.nan)
        scale = ev.scale
        relax_res = ev.feas_res
    else:
        # block by block (batch.frame_blocks: whole movements, bounded host memory); frames never interact
        # across movements, so the blocks are independent searches
        T = lead[-1] if len(lead) else 1
        parts = []
        for a, b in frame_blocks(B, T, block):
            # each block packed on its own (batch.view): one block's packed copy at a time, its memory
            # reused by the next, instead of all frames' at once (300,000 frames: 175 MB, whose first touch
            # cost 0.5 s)
            sub = view(fr if (a, b) == (0, B) else Frames(*[f[a:b] for f in fr]), problem)
            parts.append(search_printed(sub, b - a, lead, grid=grid, refine_iter=refine_iter, certify=certify,
                                        search=search, anchors=anchors, step=step, kw=kw))
        best_x, best_obj, best_ok, alpha_s, lb, scale, relax_res = (
            np.concatenate([p[k] for p in parts], axis=-1) for k in range(7))
        n_qp = sum(p[7] for p in parts)

    # ---------------- unscale, verify in physical units, assign status -------------------------------
    x = best_x
    F = (x[:nt] * scale).T
    x_phys = x * scale
    a_eff = np.where(np.isfinite(alpha_s), alpha_s, 0.0)
    # the variant's residual is evaluated with the implied share (and its variant-only terms)
    res, net = lay.residuals(fr, F, x_phys, a_eff, kappa)
    obj = np.sum(fr.weight * F * F, axis=1)
    in_bounds = np.all((F >= 0) & (F <= fr.fmax * (1 + 1e-12)), axis=1)
    status = np.full(B, OPTIMAL)
    conv = best_ok & np.isfinite(best_obj)
    infeasible = ~conv & (relax_res > 1e-6)
    status[infeasible] = INFEASIBLE
    status[~infeasible & ~conv] = MAX_ITER
    # moment rows: absolute 1e-9 N m; network rows (forces, N): 1e-9 relative to the largest force
    fbig = np.maximum(1.0, np.max(np.abs(np.nan_to_num(F)), axis=1))
    good = conv & (res < 1e-9) & (net < 1e-9 * fbig) & in_bounds
    status[conv & ~good] = INACCURATE
    status[~finite_in] = INFEASIBLE
    good &= finite_in
    Fout = np.where(good[:, None], F, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = lay.alphas_out(F, x_phys, alpha_s)
    # the lift identities hold to the network tolerance, so w / F may exceed 1 by rounding where F is tiny
    alpha = np.where(good[:, None], np.clip(alpha, 0.0, 1.0), np.nan)
    # objective bound in Pa^2 (scaled objective * s^2 * 1e8)
    lb_pa = np.where(np.isfinite(lb), lb * scale ** 2 * 1e8, np.nan)
    obj_out = np.where(good, obj, np.nan)
    # relative distance to the certified lower bound; may be ~ -1e-9 from the interior-point tolerance
    gap = np.where(good, (obj_out - lb_pa) / np.where(obj_out > 0, obj_out, 1.0), np.nan)
    gap = np.where(good & (obj_out == 0), 0.0, gap)
    counts = {name: int(np.sum(status == code)) for code, name in STATUS_NAMES.items()}
    success = counts["optimal"] == B
    msg = ("all %d frames optimal" % B) if success else \
        "; ".join(f"{v} {k}" for k, v in counts.items() if v) + f" of {B} frames"
    shp = lambda a, extra=(): np.asarray(a).reshape(lead + extra)  # noqa: E731
    return ForceResult(forces=shp(Fout, (nt,)), alpha=shp(alpha, (len(lay.alphas),)), objective=shp(obj_out),
                       status=shp(status), residual=shp(res), network_residual=shp(net), lower_bound=shp(lb_pa),
                       certified_gap=shp(gap), kkt_ok=shp(good), moment_arms=np.asarray(moment_arms),
                       tau_passive=np.asarray(tau_passive), form=form, n_qp=int(n_qp), success=bool(success),
                       message=msg)


def solve_tendon_forces(theta, tau, params: TendonParams, *, cost_mask=None, passive: bool = True,
                        form: str = "printed", grid: int = 11, refine_iter: int = 10,
                        certify: bool = False, chunk: int = 1024, threads: int = DEFAULT_THREADS,
                        search: str = "local", anchors=(0.0, 0.5, 1.0), step: float = 2e-3,
                        problem: Problem | None = None, block: int = FRAME_BLOCK) -> ForceResult:
    """Tendon forces for every frame (pure function of arrays; batched over any leading axes).

    theta: (..., 3) joint angles (mcp, pip, dip) in rad; tau: (..., 3) net joint torques in N m (flexion
    +, the torque the muscles and passive tissue must supply, i.e. inverse-dynamics torque); params: a
    :class:`TendonParams` broadcasting against the leading axes (e.g. (4,) digits against (n, 4) frames,
    or (S, 1) samples against (1, T) frames); cost_mask: (11,) bool objective set (default eq. 2.16);
    passive: subtract the MCP passive torque of eq. 4.3; form: ``"printed"`` (eq. 2.13 as printed, exact
    1-D treatment of a_LE) or ``"variant"`` ((1 - 2 a_LE)(F10 + F11), one convex QP); grid / refine_iter:
    the a_LE scan and the round cap of the refinement (the scan's own refinement, the last resort of frames
    the local search does not settle, gets ``_FALLBACK_ROUNDS`` times as many); certify: also bound every
    grid cell by its relaxation (10 more QPs per frame the [0, 1] relaxation does not settle) so that
    ``certified_gap`` is tight — the forces do not change; chunk, threads: problems per compiled call and
    host threads running them; search: ``"local"`` (from the relaxation's candidate, with ``anchors`` and
    a first probe ``step`` away; a frame that does not settle falls back to the grid) or ``"grid"`` (the
    ``grid``-point scan).  When the last leading axis has >= 5 entries and at least ``search.PHASED_MIN`` frames
    need the search, it is treated as time: frames at odd positions along it start their search from their
    neighbours' minima (the stopping test, and so the result's accuracy, is the same).
    ``problem``: the digit's layouts with other QP backends (default ``DIGIT_PROBLEM``: interior point
    cold, dual Newton warm).  ``block``: at most this many frames are searched together, in whole rows of
    the last leading axis (:func:`~handdyn.stage2.batch.frame_blocks`: bounded memory on large batches).
    """
    if cost_mask is None:
        cost_mask = np.array([t in DEFAULT_OBJECTIVE for t in TENDONS])
    if form not in ("printed", "variant"):
        raise ValueError("form must be 'printed' or 'variant'")
    if search not in ("local", "grid"):
        raise ValueError("search must be 'local' or 'grid'")
    fr, lead, Mfull, tp = flatten_frames(theta, tau, params, passive, cost_mask)
    return solve_frames(fr, lead, problem or DIGIT_PROBLEM, form=form, grid=grid, refine_iter=refine_iter, certify=certify,
                        chunk=chunk, threads=threads, search=search, anchors=anchors, step=step, moment_arms=Mfull,
                        tau_passive=tp, block=block)


def network_problem(network: TendonNetwork, *, cold: QPBackend | None = None, warm: QPBackend | None = None) -> Problem:
    """The :class:`~handdyn.stage2.batch.Problem` of ``network`` (its two layouts), with the given backends
    (default interior point cold, dual Newton warm)."""
    return Problem(make_layout(network, True), make_layout(network, False), cold or InteriorPoint(),
                   warm or DualNewton())


def solve_network_forces(theta, tau, network: TendonNetwork, *, tau_passive=None, cost_mask=None,
                         form: str = "printed", problem: Problem | None = None, **options) -> ForceResult:
    """Tendon forces of any :class:`~handdyn.stage2.network.TendonNetwork` through the same orchestrator as
    the digit: theta, tau (..., J) rad, N m (J = ``network.joints``); tau_passive (..., J) N m subtracted
    from tau (None: none); cost_mask (n,) bool (None: ``network.objective``); ``problem``: layouts and
    backends (default :func:`network_problem`); ``options`` as :func:`solve_tendon_forces` (grid,
    refine_iter, certify, chunk, threads, search, anchors, step, block).  forces (..., n) N, alpha (..., n_alpha)."""
    fr, lead, M, tp = network_frames(theta, tau, network, tau_passive=tau_passive, cost_mask=cost_mask)
    return solve_frames(fr, lead, problem or network_problem(network), form=form, moment_arms=M, tau_passive=tp,
                        **options)


def solve_abduction_forces(theta, tau, params: TendonParams, *, passive: bool = True, form: str = "printed",
                           cost_mask=None, problem: Problem | None = None, **options) -> ForceResult:
    """Tendon forces of digits whose MCP ab/adduction torque is given (the whole hand; issue 20): theta,
    tau (..., 4) rad, N m in the order (mcp, pip, dip, abd), abd positive ulnar (the sign of the ``abd``
    moment arms, :func:`handdyn.stage2.network.finger_network`).  The source's network with its ab/adduction
    axis balancing ``tau[..., 3]`` instead of zero (:func:`solve_network_forces`); ``passive``: the MCP
    passive torque of eq. 4.3 subtracted as in :func:`solve_tendon_forces` (none about ab/adduction).
    With a zero ab/adduction torque it solves the source's problem (tests: the same forces)."""
    th = jnp.asarray(theta, dtype=float)
    tp = None
    if passive:
        p3 = passive_torque(th[..., :3], params)
        tp = jnp.concatenate([p3, jnp.zeros_like(p3[..., :1])], axis=-1)
    net = finger_network(params, abduction_torque=True)
    return solve_network_forces(th, tau, net, tau_passive=tp, cost_mask=cost_mask, form=form, problem=problem,
                                **options)


class TendonForceSolver:
    """scikit-learn-style wrapper of :func:`solve_tendon_forces`.

    ``TendonForceSolver(params, form="printed", passive=True).fit(theta, tau)`` stores ``forces_`` (N),
    ``alpha_``, ``objective_`` (Pa^2), ``status_``, ``residual_``, ``certified_gap_``, ``result_`` (the
    full :class:`ForceResult`) and ``success_`` / ``message_``; ``score()`` is the fraction of optimal
    frames.  With ``compare_variant=True`` it also solves the convex variant and stores
    ``variant_objective_`` and ``form_gap_`` = (J_printed - J_variant) / J_printed per frame.
    """

    def __init__(self, params: TendonParams, *, form: str = "printed", passive: bool = True, cost_mask=None,
                 compare_variant: bool = False, grid: int = 11, certify: bool = True, threads: int = DEFAULT_THREADS,
                 abduction_torque: bool = False):
        self.params = params
        self.abduction_torque = abduction_torque
        self.form = form
        self.passive = passive
        self.cost_mask = cost_mask
        self.compare_variant = compare_variant
        self.grid = grid
        self.certify = certify
        self.threads = threads

    def fit(self, theta, tau) -> "TendonForceSolver":
        kw = dict(cost_mask=self.cost_mask, passive=self.passive, threads=self.threads)
        # abduction_torque: theta, tau (..., 4) with the MCP ab/adduction torque (solve_abduction_forces)
        solve = solve_abduction_forces if self.abduction_torque else solve_tendon_forces
        res = solve(theta, tau, self.params, form=self.form, grid=self.grid, certify=self.certify, **kw)
        self.result_ = res
        self.forces_, self.alpha_, self.objective_ = res.forces, res.alpha, res.objective
        self.status_, self.residual_, self.certified_gap_ = res.status, res.residual, res.certified_gap
        self.success_, self.message_ = res.success, res.message
        if self.compare_variant and self.form == "printed":
            var = solve(theta, tau, self.params, form="variant", **kw)
            self.variant_result_ = var
            self.variant_objective_ = var.objective
            with np.errstate(invalid="ignore", divide="ignore"):
                self.form_gap_ = np.where(res.objective > 0, (res.objective - var.objective) / res.objective, 0.0)
        return self

    def score(self) -> float:
        return float(np.mean(self.status_ == OPTIMAL))


__all__ = ["solve_tendon_forces", "solve_network_forces", "solve_frames", "network_problem", "network_frames",
           "flatten_frames", "TendonForceSolver", "ForceResult", "STATUS_NAMES", "OPTIMAL", "INFEASIBLE",
           "MAX_ITER", "INACCURATE", "NOT_COMPUTED", "NOT_COMPUTED_NAME", "embed_digits", "TENDONS",
           "DEFAULT_THREADS", "DIGIT_PROBLEM", "DIGIT_NETWORK_STRUCTURE", "DEFAULT_OBJECTIVE"]

