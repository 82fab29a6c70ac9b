"""The QP's variables and rows declared by name from a :class:`~handdyn.stage2.network.TendonNetwork`.

For a network with tendons F_1..F_n, lifted coefficients alpha_1.. (each multiplying one tendon F) and at most
one searched coefficient a (multiplying the tendons G_1..G_r) the variables of the convex QP are, in order:

* ``<tendon>``: the forces F_1..F_n (scaled: N / s, s the frame's force scale);
* ``w:<alpha>:<tendon>``, ``w':<alpha>:<tendon>`` per lifted alpha: w = alpha F, w' = (1 - alpha) F;
* ``cell`` layouts (a in an interval [lo, hi]) only: ``p:<a>:<tendon>``, ``p':<a>:<tendon>`` per tendon G of a,
  with a G = lo G + (hi - lo) p, p + p' = G (a point layout, lo = hi, has no p, p').

The rows, in order: ``moment:<axis>`` (the network's ``balance_order``: joints balance tau_net, zero-moment
axes 0), ``net:<row>`` (the network equations), ``lift:<alpha>:<tendon>`` (F - w - w' = 0), and in cell
layouts ``interval:<a>:<tendon>`` (G - p - p' = 0).  Within a row the nonzeros come in the network's term
order, the interval parts (the p columns) after the rest.

A :class:`QPLayout` holds structure only (names, indices, float coefficients; hashable, with a repr that
describes it, so it can be a static argument of a compiled call): it generates the sparsity pairs for
``qp.structure`` and the numbers of a :class:`~handdyn.stage2.qp.QPBatch` from a batch of :class:`Frames`,
the envelope derivative dJ/da, the padding of a point solution to the cell layout and the residuals in
physical units.  The per-frame numbers of the network (moment arms, F_max, 1/PCSA^2, row parameters) come in
:class:`Frames`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .network import NetworkError, TendonNetwork
from .qp import QPBatch, QPStructure, structure

MREF = 0.01      # m: row scale of the moment equations (moment arms become O(1))


class Frames(NamedTuple):
    """Flattened, per-frame inputs (batch on axis 0) of a network with n tendons, A = joints + zero-moment axes,
    J joints and P parameters: M (B, A, n) moment arms (m, rows in ``network.axes`` order), tau_net (B, J) N m
    (passive torque removed), fmax (B, n) N, weight (B, n) 1/PCSA^2 on the objective set (m^-4, 0 elsewhere),
    params (B, P) the network parameters in ``network.parameter_names`` order."""

    M: np.ndarray
    tau_net: np.ndarray
    fmax: np.ndarray
    weight: np.ndarray
    params: np.ndarray


@dataclass(frozen=True)
class Coef:
    """How one nonzero of A is computed per frame.

    kind ``arm``: M[axis, tendon] / MREF;  ``const``: c (times the parameter ``param`` if >= 0);  ``lo``: c0 + c
    lo (c lo where c0 = 0), a term c0 F + c a F of the searched a;  ``width``: c (hi - lo), its interval part.
    ``variant_only``: times kappa (0 in the printed form, 1 in the variant)."""

    kind: str
    c: float = 0.0
    c0: float = 0.0
    axis: int = -1
    tendon: int = -1
    param: int = -1
    variant_only: bool = False


@dataclass(frozen=True, eq=False)
class QPLayout:
    """Variables and rows of the QP of one network (module docstring); ``cell``: a in [lo, hi] (else lo = hi).

    Fields: variables, rows (names); pairs ((row, col) nonzeros); coefs (one :class:`Coef` per pair);
    rhs (per row: ``("tau", j)``, or ``("params", ((c, p), ...))``, or ``("zero",)``); scale_params (parameters
    that enter a right-hand side: the force scale covers them); n_tendons; lifts ((alpha, tendon, w, w') per
    lifted alpha, indices); interval ((tendon, p, p') per tendon of the searched alpha; p, p' = -1 in a point
    layout); alphas (network alpha names, output order); searched (its name or None); n_tendons, n_joints,
    n_axes, n_params: the sizes of :class:`Frames`.

    Compared and hashed by identity (a static argument is hashed on every compiled call: a structural hash
    of ~100 records would cost more than some of the calls); :func:`make_layout` interns equal layouts, so
    one network structure has one object.
    """

    variables: tuple[str, ...]
    rows: tuple[str, ...]
    pairs: tuple[tuple[int, int], ...]
    coefs: tuple[Coef, ...]
    rhs: tuple[tuple, ...]
    scale_params: tuple[int, ...]
    n_tendons: int
    n_joints: int
    n_axes: int
    n_params: int
    lifts: tuple[tuple[str, int, int, int], ...]
    interval: tuple[tuple[int, int, int], ...]
    alphas: tuple[str, ...]
    searched: str | None
    cell: bool

    # ---------------------------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.variables)

    @property
    def m(self) -> int:
        return len(self.rows)

    @property
    def n_cell(self) -> int:
        """Variables of the cell layout of the same network (evaluations are returned in it)."""
        return self.n if self.cell else self.n + 2 * len(self.interval)

    @property
    def m_cell(self) -> int:
        """Rows of the cell layout of the same network."""
        return self.m if self.cell else self.m + len(self.interval)

    @cached_property
    def structure(self) -> QPStructure:
        """The static sparsity (``qp.structure``)."""
        return structure(list(self.pairs), self.n, self.m)

    def var(self, name: str) -> int:
        """Index of the variable ``name``."""
        try:
            return self.variables.index(name)
        except ValueError:
            raise KeyError(f"no variable {name!r} in the layout") from None

    def row(self, name: str) -> int:
        """Index of the row ``name``."""
        try:
            return self.rows.index(name)
        except ValueError:
            raise KeyError(f"no row {name!r} in the layout") from None

    @property
    def frame_cols(self) -> tuple[int, ...]:
        """Columns of the :class:`Frames` fields in one packed (B, sum) host array."""
        return (self.n_axes * self.n_tendons, self.n_joints, self.n_tendons, self.n_tendons, self.n_params)

    # ---------------------------------------------------------------------------------------------------
    def build(self, fr: Frames, lo, hi, kappa: int):
        """Scaled QP batch (batch last) for a in [lo, hi] (cell layout) or a = lo (point layout); kappa = 1 keeps
        the ``variant_only`` terms (a Python number or a traced 0. / 1.: kappa v is the same number either way).  Returns the batch and the force scale s (N) of every frame, (B,).

        The problem is positively homogeneous in (tau, right-hand-side parameters): dividing by s makes b and
        the typical x O(1), which the solvers' absolute tolerances assume."""
        M, tau, fmax, wgt, P = fr
        s = jnp.max(jnp.abs(tau), axis=-1) / MREF
        if self.scale_params:
            ps = jnp.abs(P[:, self.scale_params[0]])
            for j in self.scale_params[1:]:
                ps = jnp.maximum(ps, jnp.abs(P[:, j]))
            s = jnp.maximum(s, ps)
        s = jnp.where(s > 0, s, 1.0)
        one = jnp.ones_like(s)
        w = hi - lo
        Mr = M / MREF
        vals = []
        for cf in self.coefs:
            if cf.kind == "arm":
                v = Mr[:, cf.axis, cf.tendon]
            elif cf.kind == "const":
                v = _times(cf.c, P[:, cf.param] if cf.param >= 0 else one)
            elif cf.kind == "lo":
                v = _times(cf.c, lo) if cf.c0 == 0 else cf.c0 + cf.c * lo
            else:
                v = _times(cf.c, w)
            vals.append(kappa * v if cf.variant_only else v)
        a = jnp.stack(vals)
        z = jnp.zeros_like(s)
        rows = []
        for r in self.rhs:
            if r[0] == "tau":
                rows.append(tau[:, r[1]] / MREF)
            elif r[0] == "params":
                acc = None
                for c, j in r[1]:
                    t = _times(c, P[:, j])
                    acc = t if acc is None else acc + t
                rows.append(acc)
            else:
                rows.append(z)
        b = jnp.stack(rows) / s
        nt = self.n_tendons
        # objective in units of (N/cm^2)^2 / s^2: keeps the Hessian O(1) for real muscles
        h = jnp.concatenate([wgt.T * 1e-8, jnp.zeros((self.n - nt,) + s.shape)], axis=0)
        # An upper bound 1e4 times the force scale can never bind (the torques would need forces that size);
        # dropping it keeps its barrier term from slowing the interior point on small-torque frames.
        ub = fmax.T / s
        ub = jnp.where(ub > 1e4, jnp.inf, ub)
        u = jnp.concatenate([ub, jnp.full((self.n - nt,) + s.shape, jnp.inf)], axis=0)
        return QPBatch(h, a, b, u), s

    @cached_property
    def _dobj_groups(self):
        # rows whose dA/da x is the same expression, grouped: (lam_i + lam_j) dA x is both cheaper and the
        # rounding the solver had before this layout existed (the a_LE search's steps depend on it)
        groups: dict[tuple, list[int]] = {}
        for (r, col), cf in zip(self.pairs, self.coefs):
            if cf.kind == "lo":
                groups.setdefault(r, []).append((cf.c, col, cf.variant_only))
        out: dict[tuple, list[int]] = {}
        for r, expr in groups.items():
            out.setdefault(tuple(expr), []).append(r)
        return tuple((expr, tuple(rows)) for expr, rows in out.items())

    def dobj(self, x, lam, kappa: int):
        """dJ/da at lo = hi (J = sum h x^2 = 2 x the QP objective) by the envelope theorem: -2 lam^T (dA/da) x.
        x (n or cell n, B) scaled solution, lam (m, B) equality multipliers; (B,).

        Written as the solver had it before this layout existed, operation for operation (inside a compiled
        evaluation XLA fuses and rounds what it is given: ``-x9 + -x10`` there is not ``-(x9 + x10)`` in the
        last bit, and the a_LE search's steps depend on it): the coefficient of a ``variant_only`` term is
        c kappa, a Python number; a group whose coefficients are all -1 is -(x_1 + x_2 + ...).

        ``kappa`` may also be traced (0. or 1., inside a compiled evaluation that serves both forms): then
        both expressions are formed and the one of the form selected, each rounded as with a Python kappa."""
        if not isinstance(kappa, (int, float)):
            return jnp.where(kappa != 0, self.dobj(x, lam, 1), self.dobj(x, lam, 0))
        acc = None
        for expr, rows in self._dobj_groups:
            cs = [c * kappa if vo else c for c, _, vo in expr]
            if all(c == -1 for c in cs):
                dax = None
                for _, col, _ in expr:
                    dax = x[col] if dax is None else dax + x[col]
                dax = -dax
            else:
                dax = None
                for c, (_, col, _) in zip(cs, expr):
                    t = _times(c, x[col])
                    dax = t if dax is None else dax + t
            lsum = lam[rows[0]]
            for r in rows[1:]:
                lsum = lsum + lam[r]
            t = lsum * dax
            acc = t if acc is None else acc + t
        if acc is None:
            return jnp.zeros_like(x[0])
        return -2.0 * acc

    def pad_point(self, x):
        """A point solution (n_point, B) in the cell layout: p = 0, p' = G for each tendon G of the searched a
        (so callers see one layout)."""
        parts = [x]
        for t, _, _ in self.interval:
            parts += [jnp.zeros_like(x[:1]), x[t:t + 1]]
        return jnp.concatenate(parts, axis=0)

    # ---------------------------------------------------------------------------------------------------
    def alpha_from(self, x, lo, hi):
        """a implied by an interval-relaxation solution x (cell layout, host): from the share p / G of the first
        of its tendons that is active, else 0.5; (B,)."""
        nt = self.n_tendons
        big = np.maximum(np.max(np.abs(x[:nt]), axis=0), 1e-300)
        r = 0.5
        for t, p, _ in reversed(self.interval):
            g = x[t]
            rt = np.where(g > 1e-9 * big, x[p] / np.where(g > 0, g, 1.0), np.nan)
            r = np.where(np.isfinite(rt), rt, r)
        return np.clip(lo + (hi - lo) * np.clip(r, 0.0, 1.0), 0.0, 1.0)

    def share(self, x):
        """(sum p) / (sum G) over the searched a's tendons (the variant's implied a on [0, 1]); NaN where they
        are all silent."""
        nt = self.n_tendons
        tot, ps = None, None
        for t, p, _ in self.interval:
            tot = x[t] if tot is None else tot + x[t]
            ps = x[p] if ps is None else ps + x[p]
        big = np.maximum(np.max(np.abs(x[:nt]), axis=0), 1e-300)
        return np.where(tot > 1e-9 * big, ps / np.where(tot > 0, tot, 1.0), np.nan)

    def consistent(self, x, a):
        """Where every share p equals a G (to 1e-10 of the largest force): the relaxed point is a point of the
        printed problem at a."""
        nt = self.n_tendons
        fscale = np.maximum(np.max(np.abs(x[:nt]), axis=0), 1e-300)
        ok = np.ones(x.shape[1:], bool)
        for t, p, _ in reversed(self.interval):
            ok &= np.abs(x[p] - a * x[t]) <= 1e-10 * fscale
        return ok

    def residuals(self, fr: Frames, F, x_phys, a, kappa: int):
        """Largest residual of the moment rows (N m) and of the network rows plus the lift identities (N), in
        physical units: F (B, n) forces, x_phys (n_var, B) the whole solution times s, a (B,) the searched
        coefficient.  Returns two (B,) arrays."""
        nj = self.n_joints
        mom = np.einsum("bij,bj->bi", fr.M, F)
        r_mom = np.abs(mom[:, :nj] - fr.tau_net).max(-1)
        if self.n_axes > nj:
            r_mom = np.maximum(r_mom, np.abs(mom[:, nj:]).max(-1))
        nt = self.n_tendons
        res = []
        # network rows: re-evaluated with the lifted variables and the searched a (the interval columns p
        # carry no information at lo = hi, so a G replaces lo G + (hi - lo) p)
        by_row: dict[int, np.ndarray] = {}
        for (r, col), cf in zip(self.pairs, self.coefs):
            if not self.rows[r].startswith("net:") or cf.kind == "width":
                continue
            if cf.kind == "const":
                v = cf.c * (fr.params[:, cf.param] if cf.param >= 0 else 1.0)
            else:   # "lo": c0 + c a
                v = cf.c0 + cf.c * a
            if cf.variant_only:
                v = kappa * v
            term = v * (F[:, col] if col < nt else x_phys[col])
            by_row[r] = term if r not in by_row else by_row[r] + term
        for r, lhs in by_row.items():
            spec = self.rhs[r]
            rhs = sum(c * fr.params[:, j] for c, j in spec[1]) if spec[0] == "params" else 0.0
            res.append(np.abs(lhs - rhs))
        for _, t, wi, wpi in self.lifts:
            res.append(np.abs(F[:, t] - x_phys[wi] - x_phys[wpi]))
        net = np.max(np.stack(res), axis=0) if res else np.zeros(F.shape[0])
        return r_mom, net

    def alphas_out(self, F, x_phys, a):
        """(B, n_alpha) the network coefficients of a solution, NaN where the tendon they multiply is silent
        (below 1e-9 of the frame's largest force): lifted ones w / F, the searched one ``a``."""
        fmag = np.maximum(np.abs(F).max(axis=1), 1e-300)
        out = []
        lift = {al: (t, wi) for al, t, wi, _ in self.lifts}
        for al in self.alphas:
            if al in lift:
                t, wi = lift[al]
                out.append(np.where(F[:, t] > 1e-9 * fmag, x_phys[wi] / np.where(F[:, t] > 0, F[:, t], 1.0), np.nan))
            else:
                tot = sum(F[:, t] for t, _, _ in self.interval)
                out.append(np.where(tot > 1e-9 * fmag, a, np.nan))
        return np.stack(out, axis=1) if out else np.zeros((F.shape[0], 0))


def _times(c: float, x):
    """c x, written so that c = 1 and c = -1 are x and -x (the expressions the solver had before the layout:
    the results are bit-identical)."""
    if c == 1.0:
        return x
    if c == -1.0:
        return -x
    return c * x


def make_layout(network: TendonNetwork, cell: bool) -> QPLayout:
    """The :class:`QPLayout` of ``network`` (module docstring); ``cell`` adds the interval variables and rows."""
    tend = network.tendons
    ti = {t: k for k, t in enumerate(tend)}
    axes = network.axes
    pidx = {p: k for k, p in enumerate(network.parameter_names)}
    lifted = network.lifted_alphas()
    searched = network.searched_alpha()
    variables = list(tend)
    lifts = []
    for al in lifted:
        (t,) = network.alpha_tendons(al)
        variables += [f"w:{al}:{t}", f"w':{al}:{t}"]
        lifts.append((al, ti[t], len(variables) - 2, len(variables) - 1))
    interval = []
    if searched is not None:
        for t in network.alpha_tendons(searched):
            if cell:
                variables += [f"p:{searched}:{t}", f"p':{searched}:{t}"]
                interval.append((ti[t], len(variables) - 2, len(variables) - 1))
            else:
                interval.append((ti[t], -1, -1))
    vidx = {v: k for k, v in enumerate(variables)}
    rows, pairs, coefs, rhs = [], [], [], []
    arm_of = {(a.axis, a.tendon) for a in network.arms}
    for ax in network.balance_order:
        r = len(rows)
        rows.append(f"moment:{ax}")
        for t in tend:                     # tendon order: the column order within a moment row
            if (ax, t) in arm_of:
                pairs.append((r, ti[t]))
                coefs.append(Coef("arm", axis=axes.index(ax), tendon=ti[t]))
        rhs.append(("tau", network.joints.index(ax)) if ax in network.joints else ("zero",))
    lift_of = {al: (wi, wpi) for al, _, wi, wpi in lifts}
    p_of = {tend[t]: p for t, p, _ in interval}
    scale_params: list[int] = []
    for nr in network.rows:
        r = len(rows)
        rows.append(f"net:{nr.name}")
        tail = []
        for tm in nr.terms:
            k = ti[tm.tendon]
            if tm.alpha is None:
                pairs.append((r, k))
                coefs.append(Coef("const", c=float(tm.coef), param=pidx[tm.param] if tm.param else -1,
                                  variant_only=tm.variant_only))
            elif tm.alpha in lift_of:
                # (c0 + c1 a) F = (c0 + c1) w + c0 w'
                wi, wpi = lift_of[tm.alpha]
                for col, c in ((wi, tm.coef + tm.alpha_coef), (wpi, tm.coef)):
                    if c != 0:
                        pairs.append((r, col))
                        coefs.append(Coef("const", c=float(c), variant_only=tm.variant_only))
            else:
                pairs.append((r, k))
                coefs.append(Coef("lo", c=float(tm.alpha_coef), c0=float(tm.coef), variant_only=tm.variant_only))
                if cell:
                    tail.append(((r, p_of[tm.tendon]), Coef("width", c=float(tm.alpha_coef),
                                                            variant_only=tm.variant_only)))
        for pr, cf in tail:
            pairs.append(pr)
            coefs.append(cf)
        if nr.rhs:
            rhs.append(("params", tuple((float(c), pidx[nm]) for c, nm in nr.rhs)))
            for _, nm in nr.rhs:
                if pidx[nm] not in scale_params:
                    scale_params.append(pidx[nm])
        else:
            rhs.append(("zero",))
    for al, t, wi, wpi in lifts:
        r = len(rows)
        rows.append(f"lift:{al}:{tend[t]}")
        pairs += [(r, t), (r, wi), (r, wpi)]
        coefs += [Coef("const", c=1.0), Coef("const", c=-1.0), Coef("const", c=-1.0)]
        rhs.append(("zero",))
    if cell:
        for t, p, pp in interval:
            r = len(rows)
            rows.append(f"interval:{searched}:{tend[t]}")
            pairs += [(r, t), (r, p), (r, pp)]
            coefs += [Coef("const", c=1.0), Coef("const", c=-1.0), Coef("const", c=-1.0)]
            rhs.append(("zero",))
    # a variable in no row would be a free costless variable: the QP would be singular
    used = {c for _, c in pairs}
    free = [v for k, v in enumerate(variables) if k not in used]
    if free:
        raise NetworkError(f"tendon network: variable(s) {', '.join(map(repr, free))} in no equation (tendon "
                           "crossing no axis and in no network row)")
    del vidx
    lay = QPLayout(tuple(variables), tuple(rows), tuple(pairs), tuple(coefs), tuple(rhs), tuple(scale_params),
                  len(tend), len(network.joints), len(axes), len(pidx), tuple(lifts),
                  tuple(interval) if cell else tuple((t, -1, -1) for t, _, _ in interval), network.alphas,
                  searched, cell)
    # interned by its repr, which lists every field: one object per structure (see QPLayout)
    return _INTERNED.setdefault(repr(lay), lay)


_INTERNED: dict[str, QPLayout] = {}


__all__ = ["MREF", "Frames", "Coef", "QPLayout", "make_layout"]
