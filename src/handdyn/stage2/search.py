"""The 1-D search over the searched network coefficient a (alpha_LE of the digit) of the printed form.

For a fixed a the problem is a convex QP; over an interval of a its relaxation (``qp_layout.py``, cell layout)
is a lower bound.  :func:`search_printed` solves the [0, 1] relaxation, takes its implied a as the
candidate, and where the candidate does not close the gap searches J(a) locally from it (plus anchors) by
safeguarded secant steps on the envelope derivative dJ/da (:func:`search_local`, :func:`refine_points`);
frames it does not settle get a grid scan (:func:`refine_alpha`); optionally every grid cell's relaxation
certifies the optimum.  Every QP goes through ``batch.run`` (chunks, backends); the frames travel as a
``batch.FrameView``.
"""

from __future__ import annotations

import numpy as np

from .backends import Eval
from .batch import FrameView, run, take, take_eval, warm_of

# Fewest frames to search for which the time-neighbour scheme (two phases, see search_printed) is used.
# It saves QPs (7.1 instead of 7.8 per frame) but runs the search's rounds twice in sequence, and for small
# batches the rounds' fixed costs dominate.  Measured on the index flexion of bench_stage2_forces (about 40 %
# of the frames are searched), one phase against two: 150 frames 48 against 62 ms, 3,000 frames 0.39 against
# 0.45 s, even at 6,000-10,500 frames (2,400-4,300 searched), 2.11 against 1.98 s at 30,000 frames.
PHASED_MIN = 2048

# Round cap of the grid scan's refinement, in units of ``refine_iter`` (see search_printed).
FALLBACK_ROUNDS = 3


def refine_alpha(sub: FrameView, grid_a, gv: Eval, refine_iter: int, kw: dict, rtol: float = 1e-9):
    """Minimise J(a_LE) of every frame of ``sub`` from its grid evaluation ``gv`` (frames x grid): the grid
    as the evaluated points of :func:`refine_points`."""
    ng, G = gv.obj.reshape(-1, len(grid_a)).shape
    A0 = np.broadcast_to(grid_a, (ng, G))
    J0 = gv.obj.reshape(ng, G)
    D0 = np.where(gv.ok, gv.dobj, np.nan).reshape(ng, G)
    return refine_points(sub, A0, J0, D0, gv.x.reshape(sub.problem.cell.n, ng, G), gv.lam.reshape(-1, ng, G), refine_iter, kw,
                          rtol)


def refine_points(sub: FrameView, A0, J0, D0, X0, LAM0, refine_iter: int, kw: dict, rtol: float = 1e-9,
                   return_unfinished: bool = False):
    """Minimise J(a_LE) of every frame of ``sub`` from points already evaluated: A0, J0, D0 (frames x G)
    the a_LE values, J (inf where infeasible) and dJ/da (NaN where unknown), X0 (n_cell, frames, G) and
    LAM0 (m_cell, frames, G) the scaled solutions and multipliers (warm starts).

    Around the best point J is bracketed by its neighbours; each round evaluates three points inside
    the half-bracket the envelope derivative dJ/da points into: the secant root of dJ/da (exact for a
    smooth, locally quadratic minimum), the intersection of the two end tangents (exact for a kink,
    where the active set of the QP changes) and the midpoint (so the bracket at least halves), or instead
    of the midpoint the secant root of dJ/da through a bracket end and the next point beyond it (the
    minimum of a curved piece next to a kink whose other side is nearly linear).  Without a usable far
    end (infeasible, or the bracket fails the convexity test) the points lie 0.1, 0.4 and 0.7 of the way
    to it.  A frame stops when the tangent lower bound of its bracket is within ``rtol`` of its best value
    (J convex near its minimum, which the points bracket; a bracket whose ends violate convexity is
    shrunk instead), when the far end is infeasible and the best point's tangent drops less than ``rtol``
    over the bracket (a minimum on the feasibility boundary), when the best point is a bound with the
    derivative pointing outward (the minimum is a = 0 or a = 1), or when the bracket is below 1e-12.
    Returns the best value, a, scaled solution per frame and the QP count.
    """
    ng, G = J0.shape
    K = G + 3 * refine_iter
    A = np.full((ng, K), np.nan)
    J = np.full((ng, K), np.inf)
    D = np.full((ng, K), np.nan)
    A[:, :G] = A0
    J[:, :G] = J0
    D[:, :G] = D0
    kb = np.argmin(J[:, :G], axis=1)
    best_x = X0[:, np.arange(ng), kb]
    best_lam = LAM0[:, np.arange(ng), kb]
    n_qp = 0
    ar = np.arange(ng)
    active = np.isfinite(J[ar, kb])
    for it in range(refine_iter + 1):
        n = G + 3 * it
        # the round's work on the frames still active only (an inactive frame never becomes active again;
        # with ~10^5 frames the host work on all of them was ~10 % of a Monte-Carlo solve)
        R = np.where(active)[0]
        if not R.size:
            break
        AR, JR, DR = A[R, :n], J[R, :n], D[R, :n]
        r_ = np.arange(R.size)
        b = np.argmin(JR, axis=1)
        ab, jb, db = AR[r_, b], JR[r_, b], DR[r_, b]
        # neighbours of the best point among the points evaluated so far
        left = np.where(AR < ab[:, None], AR, -np.inf)
        right = np.where(AR > ab[:, None], AR, np.inf)
        il, ir = np.argmax(left, axis=1), np.argmin(right, axis=1)
        has_l, has_r = np.isfinite(left[r_, il]), np.isfinite(right[r_, ir])
        go_r = db < 0
        o = np.where(go_r, ir, il)                 # the other end of the half-bracket
        has_o = np.where(go_r, has_r, has_l)
        ao, jo, do = AR[r_, o], JR[r_, o], DR[r_, o]
        # no point evaluated yet beyond the best one in the descent direction (a local search's start):
        # expand towards the bound instead of stopping
        expand = ~has_o & np.isfinite(db) & (db != 0) & np.where(go_r, ab < 1.0, ab > 0.0)
        # a bound with the derivative pointing out of [0, 1], or a stationary best point: done
        act = has_o & np.isfinite(db) & (db != 0)
        u, w = np.where(go_r, ab, ao), np.where(go_r, ao, ab)
        ju, jw = np.where(go_r, jb, jo), np.where(go_r, jo, jb)
        du, dw = np.where(go_r, db, do), np.where(go_r, do, db)
        width = w - u
        both = np.isfinite(jo) & np.isfinite(do) & (du < 0) & (dw > 0)
        # the tangent model (and its lower bound) needs J convex on the bracket: each end must lie above
        # the other end's tangent.  A far point across a non-convex stretch (J falling faster than the
        # far end's slope says) fails this; the bracket is then shrunk like one without a usable far end
        with np.errstate(invalid="ignore"):
            tolc = 1e-12 * np.maximum(np.abs(ju), np.abs(jw))
            both &= (jw >= ju + du * width - tolc) & (ju >= jw - dw * width - tolc)
        with np.errstate(invalid="ignore", divide="ignore"):
            a_tan = (jw - ju + du * u - dw * w) / (du - dw)
            lb = ju + du * (a_tan - u)
            a_sec = u - du * width / (dw - du)
        gap_ok = both & (jb - lb <= rtol * np.abs(jb))
        # The far end infeasible (J = inf): the minimum may sit on the feasibility boundary in between,
        # with dJ/da still pointing at it.  With J convex on the feasible part, J >= J_best - |dJ/da| width
        # there: close enough to the boundary, that is the stopping test (the tangent test needs a
        # derivative at the far end, which an infeasible point has not).
        far_inf = has_o & ~np.isfinite(jo)
        gap_ok |= far_inf & np.isfinite(db) & (np.abs(db) * width <= rtol * np.abs(jb))
        act = (act & ~gap_ok & (width > 1e-12)) | expand
        active[R] = act
        if it == refine_iter or not act.any():
            break
        inner = lambda p: np.clip(np.where(np.isfinite(p), p, 0.5 * (u + w)), u + 1e-3 * width, w - 1e-3 * width)  # noqa: E731
        # without a usable far end (infeasible there): halve towards it, and probe near the best point
        p1 = np.where(both, inner(a_sec), 0.5 * (u + w))
        p2 = np.where(both, inner(a_tan), np.where(go_r, u + 0.1 * width, w - 0.1 * width))
        # and the midpoint: at a kink both model points fall on the best point's side; halving moves the
        # far end, whose tangent then improves
        p3 = 0.5 * (u + w)
        # without a usable far end, three distinct points (the midpoint came twice): 0.1, 0.4 and 0.7 of
        # the way to it, so the bracket shrinks at least 3.3x per round (a feasibility boundary, which
        # only this splitting locates, is then found to 1e-6 of the bracket in 12 rounds, not 20)
        sg = np.where(go_r, 1.0, -1.0)
        p1 = np.where(both, p1, ab + sg * 0.4 * width)
        p3 = np.where(both, p3, ab + sg * 0.7 * width)
        # Most minima of J lie at or next to a kink (the QP's active set changes there), and often one
        # side of the kink is nearly linear while the other is strongly curved: the secant of dJ/da
        # between the two bracket ends (one on each piece) and the tangent intersection then both land
        # next to the flat end, and the midpoint only halves the bracket (seen: 10 rounds, still 7e-7
        # above the minimum).  The secant through an end and the next point beyond it (same piece)
        # finds the curved piece's own minimum, or the kink, in one step.
        with np.errstate(invalid="ignore"):
            beyond_w = np.where(AR > w[:, None], AR, np.inf)
            beyond_u = np.where(AR < u[:, None], AR, -np.inf)
        iw2, iu2 = np.argmin(beyond_w, axis=1), np.argmax(beyond_u, axis=1)
        w2, dw2 = beyond_w[r_, iw2], DR[r_, iw2]           # +-inf where no point lies beyond
        u2, du2 = beyond_u[r_, iu2], DR[r_, iu2]
        with np.errstate(invalid="ignore", divide="ignore"):
            a_r = w - dw * (w2 - w) / (dw2 - dw)
            a_l = u - du * (u - u2) / (du - du2)
            ok_r = both & np.isfinite(w2) & np.isfinite(dw2) & (dw2 > dw) & (a_r > u) & (a_r < w)
            ok_l = both & np.isfinite(u2) & np.isfinite(du2) & (du2 < du) & (a_l > u) & (a_l < w)
            # only where it beats the midpoint's promise (on the best point's half): on a far piece whose
            # dJ/da is far from linear the secant root creeps along next to the far end instead
            ok_r &= np.abs(a_r - ab) <= 0.5 * width
            ok_l &= np.abs(a_l - ab) <= 0.5 * width
        p3 = np.where(ok_r, inner(a_r), np.where(ok_l, inner(a_l), p3))
        if expand.any():
            # steps growing from the distance to the point behind (or 4e-3), and the bound itself
            back = np.where(go_r, np.where(has_l, ab - left[r_, il], 0.0),
                            np.where(has_r, right[r_, ir] - ab, 0.0))
            hh = np.where(back > 0, back, 4e-3)
            p1 = np.where(expand, np.clip(ab + sg * 2 * hh, 0.0, 1.0), p1)
            p2 = np.where(expand, np.clip(ab + sg * 8 * hh, 0.0, 1.0), p2)
            p3 = np.where(expand, np.clip(ab + sg * 32 * hh, 0.0, 1.0), p3)
        loc = np.where(act)[0]
        ids = R[loc]
        pa = np.concatenate([p1[loc], p2[loc], p3[loc]])
        rep = np.concatenate([ids, ids, ids])
        jbi = jb[loc]
        # every trial point warm-starts from its frame's best point (a few dual Newton steps away)
        ev = run(take(sub, rep), pa, pa, 0, cell=False,
                  warm=(best_lam[:, rep], best_x[:, rep], np.isfinite(np.tile(jbi, 3))), **kw)
        n_qp += rep.size
        m = ids.size
        for s, sl in ((0, slice(0, m)), (1, slice(m, 2 * m)), (2, slice(2 * m, 3 * m))):
            col = n + s
            A[ids, col] = pa[sl]
            J[ids, col] = ev.obj[sl]
            D[ids, col] = np.where(ev.ok[sl], ev.dobj[sl], np.nan)
            better = ev.obj[sl] < jbi
            jbi = np.where(better, ev.obj[sl], jbi)
            best_x[:, ids] = np.where(better[None], ev.x[:, sl], best_x[:, ids])
            best_lam[:, ids] = np.where(better[None], ev.lam[:, sl], best_lam[:, ids])
        # frames never improved keep the grid solution; inactive frames keep their best so far
    b = np.argmin(J, axis=1)
    if return_unfinished:
        return J[ar, b], A[ar, b], best_x, n_qp, active
    return J[ar, b], A[ar, b], best_x, n_qp


def run_precheck(sub: FrameView, a, warm, check, kw: dict) -> Eval:
    """Point problems at a_LE = ``a`` like ``run(..., warm=warm)``, except that those marked ``check``
    (warm-started from an infeasible neighbour) are first tested with the Farkas certificate of the warm
    multipliers alone: the ones it proves infeasible are reported so without entering the solver's
    batches (where they would cost as many Newton steps as the slowest problem of the batch)."""
    idx = np.where(check)[0]
    if not idx.size:
        return run(sub, a, a, 0, cell=False, warm=warm, **kw)
    pre = run(take(sub, idx), a[idx], a[idx], 0, cell=False, warm=tuple(w[..., idx] for w in warm),
               dual_first=0, dual_iter=0, fallback=False, **kw)
    proven = np.zeros(check.size, bool)
    proven[idx] = pre.infeasible
    rest = np.where(~proven)[0]
    ev_r = run(take(sub, rest), a[rest], a[rest], 0, cell=False, warm=tuple(w[..., rest] for w in warm), **kw)
    out = Eval(*[np.zeros(np.shape(f)[:-1] + (check.size,), np.asarray(f).dtype) for f in pre])
    for name in Eval._fields:
        getattr(out, name)[..., idx] = getattr(pre, name)
        if rest.size:
            getattr(out, name)[..., rest] = getattr(ev_r, name)
    return out


def search_local(sub: FrameView, a_c, cand: Eval, anchors, refine_iter: int, kw: dict, step: float = 2e-3,
                  pred=None, anchor_warm=None):
    """Minimise J(a_LE) from the relaxation's candidate a_c (evaluated in ``cand``): one probe a_c + step
    in the descent direction, the ``anchors`` (a = 0.5, where EDC's term in eq. 2.13 changes sign, is the
    optimum of many frames), then :func:`refine_points`.  ``pred`` = (a_p, delta) (NaN where none): a
    prediction of the minimum (from the time neighbours); where given, a_p - delta and a_p + delta are
    evaluated instead of the probe and anchors, and the result is accepted only if it lies downhill of a_c
    (else it counts as unfinished).  ``anchor_warm``: per anchor (lam, x, valid) warm starts for its QP (a
    neighbouring frame's solution at that anchor), instead of the candidate's.  Returns (best J, (best a, best
    x), QP count, unfinished: frames whose search did not meet its stopping test within ``refine_iter``
    rounds)."""
    ng = a_c.size
    sgn = np.where(cand.dobj > 0, -1.0, 1.0)
    probe = np.clip(a_c + sgn * step, 0.0, 1.0)
    has_p = np.zeros(ng, bool) if pred is None else np.isfinite(pred[0]) & np.isfinite(pred[1])
    nop = np.where(~has_p)[0]
    pts, rows = [probe[nop]], [nop]
    # the anchors on every frame: the global safeguard (the minimum of J is at a bound on some frames
    # whose a_c lies in another basin)
    for an in anchors:
        # not next to a_c: a near-duplicate point, whose J differs from a_c's by rounding only, could
        # become the best point with a_c as its (too close) bracket end
        rows.append(np.where(np.abs(a_c - an) > 1e-6)[0])
        pts.append(np.full(rows[-1].size, float(an)))
    if has_p.any():
        yp = np.where(has_p)[0]
        for sg in (-1.0, 1.0):
            rows.append(yp)
            pts.append(np.clip(pred[0][yp] + sg * pred[1][yp], 0.0, 1.0))
    rep = np.concatenate(rows)
    pa = np.concatenate(pts)
    P = len(pts)
    warm = tuple(np.array(w[..., rep]) for w in warm_of(cand))
    from_infeasible = np.zeros(rep.size, bool)
    if anchor_warm is not None:
        off = rows[0].size
        for k in range(len(anchors)):
            r = rows[k + 1]
            sl = slice(off, off + r.size)
            off += r.size
            wl, wx, wv, winf = (np.asarray(v)[..., r] for v in anchor_warm[k])
            for dst, src in ((warm[0], wl), (warm[1], wx)):
                dst[..., sl] = np.where(wv, src, dst[..., sl])
            warm[2][sl] |= wv
            from_infeasible[sl] = wv & winf
    ev = run_precheck(take(sub, rep), pa, warm, from_infeasible, kw)
    G = P + 1
    # points per frame; an anchor not evaluated is a NaN point with J = inf (never a neighbour or best)
    A0 = np.full((ng, G), np.nan)
    J0 = np.full((ng, G), np.inf)
    D0 = np.full((ng, G), np.nan)
    X0 = np.zeros((sub.problem.cell.n, ng, G))
    L0 = np.zeros((cand.lam.shape[0], ng, G))
    A0[:, 0], J0[:, 0], D0[:, 0] = a_c, cand.obj, np.where(cand.ok, cand.dobj, np.nan)
    X0[:, :, 0], L0[:, :, 0] = cand.x, cand.lam
    off = 0
    for k, r in enumerate(rows):
        sl = slice(off, off + r.size)
        off += r.size
        A0[r, k + 1], J0[r, k + 1] = pa[sl], ev.obj[sl]
        D0[r, k + 1] = np.where(ev.ok[sl], ev.dobj[sl], np.nan)
        X0[:, r, k + 1], L0[:, r, k + 1] = ev.x[:, sl], ev.lam[:, sl]
    # The search from a_c and the anchors are refined SEPARATELY: in one point set an anchor with a lower J
    # than a_c's first points becomes the best point and can end the search at a bound while a_c's own
    # descent leads to a deeper minimum (seen: J non-convex between 0 and a_c).
    is_anchor = np.zeros(G, bool)
    is_anchor[2:2 + len(anchors)] = True

    def only(cols):
        A1, J1 = A0.copy(), J0.copy()
        A1[:, ~cols], J1[:, ~cols] = np.nan, np.inf
        return A1, J1

    A1, J1 = only(~is_anchor)
    o, a, x, nq, unfinished = refine_points(sub, A1, J1, D0, X0, L0, refine_iter, kw, return_unfinished=True)
    if is_anchor.any():
        A2, J2 = only(is_anchor)
        # only where an anchor beats the search from a_c
        idx = np.where(np.min(J2, axis=1) < o)[0]
        if idx.size:
            o2, a2, x2, nq2, unf2 = refine_points(take(sub, idx), A2[idx], J2[idx], D0[idx], X0[:, idx],
                                                    L0[:, idx], refine_iter, kw, return_unfinished=True)
            nq += nq2
            bt = o2 < o[idx]
            o[idx] = np.where(bt, o2, o[idx])
            a[idx] = np.where(bt, a2, a[idx])
            x[:, idx] = np.where(bt[None], x2, x[:, idx])
            unfinished[idx] = np.where(bt, unf2, unfinished[idx])
    if has_p.any():
        # a predicted start must end where the descent from a_c leads (the basin of a_c, see docs)
        downhill = ((a - a_c) * -cand.dobj >= 0) | (np.abs(a - a_c) <= 1e-12) | (cand.dobj == 0)
        unfinished = unfinished | (has_p & ~downhill)
    # the anchors' solutions (warm starts for the neighbouring frames)
    # (also the infeasible ones: their multipliers are a Farkas direction, which usually proves the
    # neighbour's QP at that anchor infeasible too, before any Newton step)
    asol = [(L0[:, :, k], X0[:, :, k], np.isfinite(A0[:, k]) & np.all(np.isfinite(L0[:, :, k]), axis=0)
             & np.all(np.isfinite(X0[:, :, k]), axis=0), np.isfinite(A0[:, k]) & ~np.isfinite(J0[:, k]))
            for k in range(2, 2 + len(anchors))]
    return o, (a, x), nq + rep.size, unfinished, asol


def search_printed(frv: FrameView, B: int, lead, *, grid: int, refine_iter: int, certify: bool, search: str,
                   anchors, step: float, kw: dict):
    """The printed form's minimum over a of every frame of ``frv`` (B frames; ``lead`` their leading shape,
    its last axis taken as time for the two-phase search).  Returns (x (n_cell, B) scaled solution, obj (B,)
    scaled objective, inf where unsolved, ok (B,), a (B,), lower bound (B,) scaled (NaN unknown), scale (B,)
    N, the relaxation's primal residual (B,), number of QPs)."""
    lay = frv.problem.cell
    zeros, ones = np.zeros(B), np.ones(B)
    n_qp = 0
    rel = run(frv, zeros, ones, 0, **kw)
    n_qp += B
    scale = rel.scale
    relax_res = rel.feas_res
    a_c = lay.alpha_from(rel.x, zeros, ones)
    # Where every interval share p equals a_c G (digit: EDC's and EIP's band shares) the relaxed point IS a
    # point of the printed problem at a_c: the lower bound is attained, the frame is solved and certified
    # without another QP.
    xr = rel.x
    consistent = rel.ok & lay.consistent(xr, a_c)
    best_x, best_obj, best_ok, best_a = xr.copy(), np.where(consistent, rel.obj, np.inf), consistent.copy(), a_c.copy()
    lb = np.where(rel.ok, rel.obj, np.nan)
    tol_gap = 1e-7
    need = np.where(rel.ok & ~consistent)[0]
    if need.size:
        cand = run(take(frv, need), a_c[need], a_c[need], 0, cell=False,
                    warm=tuple(w[..., need] for w in warm_of(rel)), **kw)
        n_qp += need.size
        best_x[:, need] = cand.x
        best_obj[need] = cand.obj
        best_ok[need] = cand.ok
    settled = best_ok[need] & (best_obj[need] <= rel.obj[need] * (1 + tol_gap) + 1e-300)
    todo = need[~settled]
    pos = np.where(~settled)[0]
    if todo.size:
        sub = take(frv, todo)
        grid_a = np.linspace(0.0, 1.0, grid)
        ng = todo.size
        sub_best_obj = np.full(ng, np.inf)
        sub_best_a = np.full(ng, np.nan)
        sub_best_x = np.zeros((lay.n, ng))
        cand_d = cand.dobj[pos]
        if search == "local":
            # the candidate a_c of the [0, 1] relaxation lies in the basin of the global minimum of
            # J(a_LE) (measured, docs/stage2.md): search from it, not from a grid
            loc = np.where(np.isfinite(cand.obj[pos]) & np.isfinite(cand_d))[0]
        else:
            loc = np.zeros(0, int)
        glob = np.setdiff1d(np.arange(ng), loc)
        T = lead[-1] if len(lead) else 1
        if loc.size >= PHASED_MIN and T >= 5:
            # the last leading axis as time (a movement): frames at odd t first search from a_c as
            # below, the others start from the mean of their neighbours' minima (one bracket, few
            # rounds).  Only the starting points depend on this; the stopping test is the same.
            t_of = todo[loc] % T
            second = (t_of % 2 == 1) & (t_of < T - 1)
            phases = [loc[~second], loc[second]]
        else:
            phases = [loc]
        a_known = best_a.copy()
        # the anchors' solutions of the first phase, per frame: the second phase warm-starts its
        # anchor QPs (same a_LE, the neighbouring frame) from them, a Newton step or two instead of
        # the several a start from the candidate (far from the anchor) needs
        anc_l = np.zeros((len(anchors), rel.lam.shape[0], B))
        anc_x = np.zeros((len(anchors), lay.n, B))
        anc_ok = np.zeros((len(anchors), B), bool)
        anc_inf = np.zeros((len(anchors), B), bool)
        for ph, lp in enumerate(phases):
            if not lp.size:
                continue
            pred = None
            anchor_warm = None
            fi = todo[lp]
            if ph == 1:
                ap, an_ = a_known[fi - 1], a_known[fi + 1]
                pred = (0.5 * (ap + an_), np.maximum(0.25 * np.abs(an_ - ap), 1e-5))
                # the neighbour before, else the one after; solutions scale as 1 / s (scaled problem)
                nb = np.where(anc_ok[:, fi - 1], fi - 1, fi + 1)
                anchor_warm = []
                for k in range(len(anchors)):
                    r = scale[nb[k]] / scale[fi]
                    anchor_warm.append((anc_l[k][:, nb[k]] * r, anc_x[k][:, nb[k]] * r, anc_ok[k, nb[k]],
                                        anc_inf[k, nb[k]]))
            o, q, nq, unf, asol = search_local(take(sub, lp), a_c[fi], take_eval(cand, pos[lp]),
                                                anchors, refine_iter, kw, step, pred, anchor_warm)
            if ph == 0:
                for k, (lk, xk, okk, ik) in enumerate(asol):
                    anc_l[k][:, fi], anc_x[k][:, fi], anc_ok[k, fi], anc_inf[k, fi] = lk, xk, okk, ik
            n_qp += nq
            sub_best_obj[lp], sub_best_a[lp], sub_best_x[:, lp] = o, q[0], q[1]
            a_known[todo[lp]] = np.where(unf, np.nan, q[0])
            # a local search that did not settle: the grid scan decides (keeping the better result)
            glob = np.union1d(glob, lp[unf])
        if glob.size:
            gsub = take(sub, glob)
            # the grid as a chain: each point warm-starts from the frame's last solved one
            warm = tuple(w[..., pos[glob]] for w in warm_of(cand))
            evs = []
            ngg = glob.size
            for ak in grid_a:
                ev = run(gsub, np.full(ngg, ak), np.full(ngg, ak), 0, cell=False, warm=warm, **kw)
                evs.append(ev)
                nw = warm_of(ev)
                warm = tuple(np.where(nw[2], a, b) for a, b in zip(nw, warm))
            n_qp += ngg * grid
            # frames x grid, frame-major, as refine_alpha expects
            gv = Eval(*[np.stack([getattr(e, f) for e in evs], axis=-1).reshape(getattr(evs[0], f).shape[:-1] + (-1,))
                         for f in Eval._fields])
            # more rounds than the local search: this is the last resort for its frames, and few
            # frames get here (8 of 30,000 MC frames; on random frames 5-9 of 2,000, of which 3-6 had
            # not met the stopping test within 10 rounds; all do within 30)
            o, q, xg, nq = refine_alpha(gsub, grid_a, gv, FALLBACK_ROUNDS * refine_iter, kw)
            n_qp += nq
            gb = o < sub_best_obj[glob]
            sub_best_obj[glob] = np.where(gb, o, sub_best_obj[glob])
            sub_best_a[glob] = np.where(gb, q, sub_best_a[glob])
            sub_best_x[:, glob] = np.where(gb[None], xg, sub_best_x[:, glob])
        imp = sub_best_obj < best_obj[todo]
        best_obj[todo] = np.where(imp, sub_best_obj, best_obj[todo])
        best_a[todo] = np.where(imp, sub_best_a, best_a[todo])
        best_ok[todo] = best_ok[todo] | np.isfinite(sub_best_obj)
        bx = best_x.copy()
        bx[:, todo] = np.where(imp[None], sub_best_x, best_x[:, todo])
        best_x = bx
        if certify:
            # lower bounds on every grid cell: min over cells certifies the global optimum
            cells = grid - 1
            repc = np.repeat(np.arange(ng), cells)
            lo_c = np.tile(grid_a[:-1], ng)
            hi_c = np.tile(grid_a[1:], ng)
            cv = run(take(sub, repc), lo_c, hi_c, 0, **kw)
            n_qp += repc.size
            # an infeasible cell contributes +inf (no point of the printed problem there)
            cell_lb = np.where(cv.ok, cv.obj, np.where(cv.feas_res > 1e-6, np.inf, -np.inf)).reshape(ng, cells)
            lb_sub = np.min(cell_lb, axis=1)
            # a cell whose QP did not converge leaves its bound unknown: keep the [0, 1] relaxation's
            known = np.isfinite(lb_sub) | (lb_sub == np.inf)
            lb[todo] = np.where(known, np.maximum(lb_sub, lb[todo]), lb[todo])
    alpha_le = best_a
    return best_x, best_obj, best_ok, alpha_le, lb, scale, relax_res, n_qp


__all__ = ["PHASED_MIN", "FALLBACK_ROUNDS", "search_printed", "search_local", "refine_points", "refine_alpha",
           "run_precheck"]
