"""The tendon network of a chain as data: tendons, the joints they cross, the network constraints.

A :class:`TendonNetwork` describes one Stage II problem family: per frame, find tendon forces F >= 0,
F <= F_max, and network coefficients alpha in [0, 1] such that

* the moment balance holds at every joint: ``sum_k m_jk(theta) F_k = tau_j - tau_passive_j`` (N m),
* the moment about every *zero-moment axis* (e.g. MCP ab/adduction) vanishes,
* every network row holds: ``sum_terms (c0 + c1 alpha) [param] F = sum rhs`` (N),

minimising ``J = sum_{k in objective} (F_k / PCSA_k)^2`` (Pa^2).  A network coefficient alpha that multiplies
a single tendon is *lifted* exactly (alpha F = w, (1 - alpha) F = w'); one that multiplies several tendons
(at most one such per network) is *searched*: the solver treats it by interval relaxation and a 1-D search
(``stage2/search.py``).

Everything is plain data: names, arrays and the small frozen records :class:`MomentArm`, :class:`Term`,
:class:`NetworkRow`.  Numbers (moment-arm parameters, PCSA, F_max, row parameters) are arrays whose leading
axes broadcast against the frames' (e.g. (4,) digits, or (S, 1) Monte-Carlo samples); the structure (which
tendon crosses which axis, which term is in which row) is the same for the whole batch.

Units: metres (moment arms, excursion parameters d, y), radians (angles), m^2 (PCSA), N (forces, F_max, row
parameters that are forces such as K eps), dimensionless (alpha, chi).

:func:`finger_network` builds today's 11-tendon digit (source eq. 2.10-2.16) from a
:class:`~handdyn.stage2.tendons.TendonParams`, with the numbers unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .tendons import EXTENSOR_TENDONS, ROWS, TENDONS, TendonParams


class NetworkError(InputError, ValueError):
    """An inconsistent tendon network (names the offending tendon, axis or row); a ValueError too."""


#: moment-arm models: ``constant`` m = value; ``excursion`` m = d + y g(theta_axis) (source eq. 4.13,
#: ``tendons.excursion_g``; the angle of the axis' own joint)
ARM_MODELS = ("constant", "excursion")


@dataclass(frozen=True, eq=False)
class MomentArm:
    """Tendon ``tendon`` crosses axis ``axis`` with moment arm (m) ``value`` (model ``constant``) or
    ``d + y g(theta)`` (model ``excursion``; theta the angle of ``axis``, which must then be a joint).
    Values are floats or arrays (leading axes broadcasting against the frames), in metres, signed
    (flexion +)."""

    tendon: str
    axis: str
    model: str = "constant"
    value: object = 0.0
    d: object = 0.0
    y: object = 0.0


@dataclass(frozen=True, eq=False)
class Term:
    """One term ``(coef + alpha_coef * alpha) * [param] * F_tendon`` of a network row (N).

    ``param``: a network parameter (``TendonNetwork.parameters``) multiplying ``coef``; only without alpha.
    ``variant_only``: the term is present only in the convex variant form (``form="variant"``); in the
    printed form its coefficient is zero (its position stays in the QP structure, so both forms share it).
    """

    tendon: str
    coef: float = 1.0
    alpha: str | None = None
    alpha_coef: float = 0.0
    param: str | None = None
    variant_only: bool = False


@dataclass(frozen=True, eq=False)
class NetworkRow:
    """A network equation ``sum(terms) = sum(c * parameters[name] for c, name in rhs)`` (N)."""

    name: str
    terms: tuple[Term, ...]
    rhs: tuple[tuple[float, str], ...] = ()


@dataclass(frozen=True, eq=False)
class TendonNetwork:
    """A chain's tendon network (module docstring).

    tendons: names of F1..Fn (n tendons);  joints: flexion joints, in the order of the frames' theta and tau
    columns;  zero_moment_axes: axes about which the tendons' moment must vanish (moment-arm rows after the
    joints);  arms: the nonzero moment arms;  rows: the network equations;  alphas: the network coefficients
    in output order (``ForceResult.alpha``);  pcsa: (..., n) m^2, NaN for tendon bands without a muscle;
    fmax: (..., n) N, inf where unbounded (default specific_tension * PCSA, inf where no PCSA);
    specific_tension: N/m^2 (used when fmax is None);  objective: tendons in J (each needs a PCSA > 0);
    parameters: name -> (...) values used by rows (chi, K eps, ...);  balance_order: the order of the moment
    rows in the QP, names from joints + zero_moment_axes (default that order; it fixes the elimination order
    of the solver's unrolled factorisation, so a solution depends on it in the last bits).
    """

    tendons: tuple[str, ...]
    joints: tuple[str, ...]
    arms: tuple[MomentArm, ...]
    pcsa: object
    objective: tuple[str, ...]
    zero_moment_axes: tuple[str, ...] = ()
    rows: tuple[NetworkRow, ...] = ()
    alphas: tuple[str, ...] = ()
    fmax: object = None
    specific_tension: float | None = None
    parameters: dict = field(default_factory=dict)
    balance_order: tuple[str, ...] | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "tendons", tuple(self.tendons))
        set_(self, "joints", tuple(self.joints))
        set_(self, "zero_moment_axes", tuple(self.zero_moment_axes))
        set_(self, "arms", tuple(self.arms))
        set_(self, "rows", tuple(self.rows))
        set_(self, "alphas", tuple(self.alphas))
        set_(self, "objective", tuple(self.objective))
        set_(self, "parameters", dict(self.parameters))
        if self.balance_order is None:
            set_(self, "balance_order", self.axes)
        set_(self, "balance_order", tuple(self.balance_order))
        pcsa = np.asarray(self.pcsa, float)
        set_(self, "pcsa", pcsa)
        if self.fmax is None:
            if self.specific_tension is None:
                raise NetworkError("tendon network: give fmax or specific_tension")
            if not (np.isfinite(self.specific_tension) and self.specific_tension > 0):
                raise NetworkError(f"tendon network: specific_tension must be > 0 (N/m^2), got {self.specific_tension}")
            set_(self, "fmax", np.where(np.isnan(pcsa), np.inf, self.specific_tension * np.nan_to_num(pcsa)))
        set_(self, "fmax", np.asarray(self.fmax, float))
        self._validate()

    # -------------------------------------------------------------------------------------------------
    @property
    def axes(self) -> tuple[str, ...]:
        """Rows of the moment-arm matrix: the joints, then the zero-moment axes."""
        return self.joints + self.zero_moment_axes

    @property
    def n_tendons(self) -> int:
        return len(self.tendons)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Network parameters in the order the solver packs them per frame."""
        return tuple(self.parameters)

    def tendon_index(self, name: str) -> int:
        try:
            return self.tendons.index(name)
        except ValueError:
            raise NetworkError(f"tendon network: unknown tendon {name!r}", hint=f"tendons: {', '.join(self.tendons)}") from None

    def alpha_tendons(self, alpha: str) -> tuple[str, ...]:
        """Tendons that ``alpha`` multiplies, in order of first appearance in the rows."""
        out: list[str] = []
        for row in self.rows:
            for t in row.terms:
                if t.alpha == alpha and t.tendon not in out:
                    out.append(t.tendon)
        return tuple(out)

    def lifted_alphas(self) -> tuple[str, ...]:
        """Alphas multiplying one tendon: lifted exactly (alpha F = w, (1 - alpha) F = w')."""
        return tuple(a for a in self.alphas if len(self.alpha_tendons(a)) == 1)

    def searched_alpha(self) -> str | None:
        """The alpha multiplying several tendons (relaxed on intervals and searched), or None."""
        s = [a for a in self.alphas if len(self.alpha_tendons(a)) > 1]
        return s[0] if s else None

    def objective_mask(self) -> np.ndarray:
        """(n,) bool: the tendons in the objective."""
        return np.array([t in self.objective for t in self.tendons], bool)

    # -------------------------------------------------------------------------------------------------
    def _validate(self) -> None:
        err = lambda msg, **kw: NetworkError("tendon network: " + msg, **kw)  # noqa: E731
        n = len(self.tendons)
        if n == 0:
            raise err("no tendons")
        for name, seq in (("tendon", self.tendons), ("joint/axis", self.axes), ("row", [r.name for r in self.rows]),
                          ("alpha", self.alphas)):
            dup = sorted({x for x in seq if list(seq).count(x) > 1})
            if dup:
                raise err(f"duplicate {name} name(s) {', '.join(map(repr, dup))}")
        if not self.joints:
            raise err("no joints")
        if sorted(self.balance_order) != sorted(self.axes):
            raise err(f"balance_order {self.balance_order} must list every joint and axis {self.axes} once")
        if self.pcsa.shape[-1:] != (n,):
            raise err(f"pcsa has last axis {self.pcsa.shape[-1:]}, expected ({n},) (one per tendon)")
        if self.fmax.shape[-1:] != (n,):
            raise err(f"fmax has last axis {self.fmax.shape[-1:]}, expected ({n},) (one per tendon)")
        for k, t in enumerate(self.tendons):
            f = self.fmax[..., k]
            if np.any(np.isnan(f)) or np.any(f <= 0):
                raise err(f"tendon {t!r}: fmax must be > 0 (N; inf for unbounded)")
            p = self.pcsa[..., k]
            if t in self.objective and not np.all(np.isfinite(p) & (p > 0)):
                raise err(f"tendon {t!r} is in the objective but has no positive PCSA (m^2)")
        for t in self.objective:
            if t not in self.tendons:
                raise err(f"objective names unknown tendon {t!r}")
        if not self.objective:
            raise err("empty objective set")
        seen = set()
        crossing = set()
        for arm in self.arms:
            if arm.tendon not in self.tendons:
                raise err(f"moment arm of unknown tendon {arm.tendon!r}")
            if arm.axis not in self.axes:
                raise err(f"moment arm of tendon {arm.tendon!r} about unknown axis {arm.axis!r}",
                          hint=f"axes: {', '.join(self.axes)}")
            if (arm.tendon, arm.axis) in seen:
                raise err(f"tendon {arm.tendon!r} has two moment arms about {arm.axis!r}")
            seen.add((arm.tendon, arm.axis))
            crossing.add(arm.tendon)
            if arm.model not in ARM_MODELS:
                raise err(f"tendon {arm.tendon!r} at {arm.axis!r}: unknown moment-arm model {arm.model!r}",
                          hint=f"models: {', '.join(ARM_MODELS)}")
            if arm.model == "excursion" and arm.axis not in self.joints:
                raise err(f"tendon {arm.tendon!r}: excursion model about {arm.axis!r}, which is not a joint")
            vals = (arm.value,) if arm.model == "constant" else (arm.d, arm.y)
            if not all(np.all(np.isfinite(np.asarray(v, float))) for v in vals):
                raise err(f"tendon {arm.tendon!r} at {arm.axis!r}: moment-arm parameters must be finite (m)")
        alphas_used = set()
        for row in self.rows:
            if not row.terms:
                raise err(f"row {row.name!r} has no terms")
            pos = set()
            for t in row.terms:
                if t.tendon not in self.tendons:
                    raise err(f"row {row.name!r}: unknown tendon {t.tendon!r}")
                if t.tendon in pos:
                    raise err(f"row {row.name!r}: tendon {t.tendon!r} appears twice (merge the terms)")
                pos.add(t.tendon)
                if t.alpha is not None:
                    if t.alpha not in self.alphas:
                        raise err(f"row {row.name!r}: unknown alpha {t.alpha!r}", hint=f"alphas: {self.alphas}")
                    if t.alpha_coef == 0:
                        raise err(f"row {row.name!r}, tendon {t.tendon!r}: alpha {t.alpha!r} with alpha_coef 0")
                    if t.param is not None:
                        raise err(f"row {row.name!r}, tendon {t.tendon!r}: a term has alpha or param, not both")
                    alphas_used.add(t.alpha)
                if t.param is not None and t.param not in self.parameters:
                    raise err(f"row {row.name!r}: unknown parameter {t.param!r}")
            for c, name in row.rhs:
                if name not in self.parameters:
                    raise err(f"row {row.name!r}: right-hand side names unknown parameter {name!r}")
        unused = [a for a in self.alphas if a not in alphas_used]
        if unused:
            raise err(f"alpha(s) {', '.join(map(repr, unused))} appear in no row")
        multi = [a for a in self.alphas if len(self.alpha_tendons(a)) > 1]
        if len(multi) > 1:
            raise err(f"alphas {', '.join(map(repr, multi))} each multiply several tendons: at most one can be "
                      "searched (the search over alpha is one-dimensional)")
        for a in multi:
            for row in self.rows:
                if any(t.alpha == a and t.param is not None for t in row.terms):
                    raise err(f"row {row.name!r}: searched alpha {a!r} with a parameter")
        for k, v in self.parameters.items():
            if not np.all(np.isfinite(np.asarray(v, float))):
                raise err(f"parameter {k!r} must be finite")
        loose = [t for t in self.tendons if t not in crossing and not any(t == x.tendon for r in self.rows for x in r.terms)]
        if loose:
            raise err(f"tendon(s) {', '.join(map(repr, loose))} cross no joint and enter no row")


def finger_network(params: TendonParams, objective=("fdp", "fds", "lum", "ri", "ui", "eip"), *,
                   abduction_torque: bool = False) -> TendonNetwork:
    """Today's 11-tendon digit (``tendons.TENDONS``) with the numbers of ``params`` (leading axes kept).

    ``abduction_torque``: the MCP ab/adduction axis is a joint whose moment balances a given torque (the
    frames' fourth column, after mcp, pip, dip; N m, positive in the sense of positive ``abd`` moment arms:
    ulnar, since the radial interosseous has a negative arm), instead of the source's zero-moment axis.

    Moment arms (``tendons.moment_arms``): FDP at MCP, PIP, DIP and FDS at MCP, PIP follow the excursion
    model (d, y = ``flex_d``, ``flex_y``); TE (DIP), ES, UB, RB (PIP) have constant -r (``ext_r``); LUM, RI, UI,
    EDC, EIP constant MCP moment arms (``mcp_const``); FDP, FDS, LUM, RI, UI, EDC, EIP MCP ab/adduction arms
    (``abd``).  Network rows, eq. 2.12-2.15 as printed (the variant puts F11 into eq. 2.13)::

        te: F3 - chi_RB F6 - chi_UB F5                                      = 0
        es: F4 - (1 - a_UI) F9 - (1 - a_LUM) F7 - (1 - 2 a_LE) F10 [- (1 - 2 a_LE) F11]  = K eps_UB + K eps_RB
        ub: F5 - a_LE F10 - a_LE F11 - a_LUM F7                             = -K eps_UB
        rb: F6 - a_LE F10 - a_LE F11 - a_LUM F7                             = -K eps_RB

    The term order is the QP's column order within a row (``qp_layout.py``), kept as it was so the solutions
    are bit-identical.  ``objective``: the default objective set, eq. 2.16 (a ``cost_mask`` of the solver
    overrides it).
    """
    T = TENDONS
    fd, fy = np.asarray(params.flex_d, float), np.asarray(params.flex_y, float)
    r = np.asarray(params.ext_r, float)
    c = np.asarray(params.mcp_const, float)
    ab = np.asarray(params.abd, float)
    arms: list[MomentArm] = []
    # in the order of the moment-arm matrix's columns per row; the layout sorts by tendon anyway
    for j, joint in enumerate(ROWS[:3]):
        arms.append(MomentArm("fdp", joint, "excursion", d=fd[..., 0, j], y=fy[..., 0, j]))
        if joint != "dip":
            arms.append(MomentArm("fds", joint, "excursion", d=fd[..., 1, j], y=fy[..., 1, j]))
    # extensor bands: constant radius r, moment arm -r (extension)
    arms.append(MomentArm("te", "dip", "constant", value=-r[..., 0]))
    for k, band in enumerate(("es", "ub", "rb")):
        arms.append(MomentArm(band, "pip", "constant", value=-r[..., k + 1]))
    for k, mus in enumerate(("lum", "ri", "ui", "edc", "eip")):
        arms.append(MomentArm(mus, "mcp", "constant", value=c[..., k]))
    for mus in ("fdp", "fds", "lum", "ri", "ui", "edc", "eip"):
        arms.append(MomentArm(mus, "abd", "constant", value=ab[..., T.index(mus)]))
    rows = (
        NetworkRow("te", (Term("te"), Term("rb", -1.0, param="chi_rb"), Term("ub", -1.0, param="chi_ub"))),
        NetworkRow("es", (Term("es"), Term("ui", -1.0, "a_ui", 1.0), Term("lum", -1.0, "a_lum", 1.0),
                          Term("edc", -1.0, "a_le", 2.0), Term("eip", -1.0, "a_le", 2.0, variant_only=True)),
                   ((1.0, "keps_ub"), (1.0, "keps_rb"))),
        NetworkRow("ub", (Term("ub"), Term("edc", 0.0, "a_le", -1.0), Term("eip", 0.0, "a_le", -1.0),
                          Term("lum", 0.0, "a_lum", -1.0)), ((-1.0, "keps_ub"),)),
        NetworkRow("rb", (Term("rb"), Term("edc", 0.0, "a_le", -1.0), Term("eip", 0.0, "a_le", -1.0),
                          Term("lum", 0.0, "a_lum", -1.0)), ((-1.0, "keps_rb"),)),
    )
    params_ = {k: np.asarray(getattr(params, k), float) for k in ("chi_rb", "chi_ub", "keps_ub", "keps_rb")}
    joints, zero = (ROWS, ()) if abduction_torque else (ROWS[:3], (ROWS[3],))
    return TendonNetwork(tendons=T, joints=joints, zero_moment_axes=zero, arms=tuple(arms),
                         pcsa=np.asarray(params.pcsa, float), fmax=np.asarray(params.fmax, float),
                         objective=tuple(objective), rows=rows, alphas=("a_ui", "a_lum", "a_le"),
                         parameters=params_, balance_order=("dip", "pip", "mcp", "abd"))


__all__ = ["NetworkError", "ARM_MODELS", "MomentArm", "Term", "NetworkRow", "TendonNetwork", "finger_network", "EXTENSOR_TENDONS"]
