"""Tendon set, moment arms and passive MCP torque of digits 2-5 (source Table 2.1, eq. 2.10-2.11, 4.3, 4.10-4.13).

Each digit has 11 tendons/muscles F1..F11 (``TENDONS``).  Their moment arms about the MCP, PIP and DIP
flexion axes and the MCP ab/adduction axis form a (4, 11) matrix with the source's sparsity:

* DIP: FDP, TE;  PIP: FDP, FDS, ES, UB, RB;  MCP: FDP, FDS, LUM, RI, UI, EDC, EIP;
* ab/adduction (MCP): FDP, FDS, LUM, RI, UI, EDC, EIP.

Flexors follow the tendon-excursion model m = d + y g(theta), g = theta / (2 sin^2(theta/2)) - cot(theta/2)
(source eq. 4.13, after An et al. 1983); extensor tendons have constant m = -r (eq. 4.12); the intrinsic
muscles and the extrinsic extensors at the MCP take constant moment arms.  Digits 3-5 scale the index
values by finger-length ratios.  Units: metres, radians, newtons, N m.

Everything is a NamedTuple of arrays whose leading axes broadcast: a :class:`TendonParams` for the four
digits has leading shape (4,); the Monte-Carlo stage builds one with a sample axis, e.g. (S, 1) for the
index finger, and passes it to the solver together with angles of shape (1, T, 3) — no globals.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..core.chain import cubic_moment
from ..core.parameters import DIGITS, JOINTS, ModelParameters
from ..errors import ModelFileError
from ..model.file import NETWORK_AXES

if TYPE_CHECKING:
    import jax.numpy as jnp

# JAX is imported by the three functions that compute with it (excursion_g, moment_arms, passive_torque),
# not by this module: the tendon set, its names and parameters load without it (the figures' drawing
# processes, handdyn.figure_process, name the tendons and never import JAX).

TENDONS: tuple[str, ...] = ("fdp", "fds", "te", "es", "ub", "rb", "lum", "ri", "ui", "edc", "eip")
N_TENDONS = 11
#: rows of the moment-arm matrix: the three flexion joints in project order, then MCP ab/adduction
ROWS: tuple[str, ...] = ("mcp", "pip", "dip", "abd")
MUSCLES = ("fdp", "fds", "lum", "ri", "ui", "edc", "eip")     # the units that have a PCSA and an F_max
EXTENSOR_TENDONS = ("te", "es", "ub", "rb")


def tendon_names(digit: str) -> tuple[str, ...]:
    """Names of F1..F11 for ``digit`` (lower case): the little finger's 9th is ADQ and 11th EDQ; the 11th
    of the middle and ring fingers is the source's virtual muscle."""
    names = list(TENDONS)
    if digit == "little":
        names[8], names[10] = "adq", "edq"
    elif digit in ("middle", "ring"):
        names[10] = "virtual"
    return tuple(names)


# sparsity of the moment-arm matrix (rows ROWS, columns TENDONS), the source's eq. 2.10 / 2.11
_MASK = np.zeros((4, N_TENDONS), dtype=bool)
_MASK[2, [0, 2]] = True                        # DIP: FDP, TE
_MASK[1, [0, 1, 3, 4, 5]] = True               # PIP: FDP, FDS, ES, UB, RB
_MASK[0, [0, 1, 6, 7, 8, 9, 10]] = True        # MCP: FDP, FDS, LUM, RI, UI, EDC, EIP
_MASK[3, [0, 1, 6, 7, 8, 9, 10]] = True        # ab/ad
MOMENT_MASK = _MASK


class TendonParams(NamedTuple):
    """Musculoskeletal parameters; every field has leading axes (...) that broadcast against the frames.

    flex_d, flex_y: (..., 2, 3) FDP/FDS excursion parameters d, y per joint (mcp, pip, dip), m;
    ext_r: (..., 4) TE (DIP), ES, UB, RB (PIP) radii r, m (moment arm -r);
    mcp_const: (..., 5) LUM, RI, UI, EDC, EIP flexion moment arms at the MCP, m (signed);
    abd: (..., 11) MCP ab/adduction moment arms, m;
    pcsa: (..., 11) m^2 (tendon slots TE..RB: NaN);  fmax: (..., 11) N (tendon slots: inf);
    chi_rb, chi_ub: (...);  keps_ub, keps_rb: (...) K*eps terms of eq. 2.13-2.15, N;
    passive: (..., 4) MCP passive-torque cubic a, b, c, d (N m, theta in rad; eq. 4.3).
    """

    flex_d: jnp.ndarray
    flex_y: jnp.ndarray
    ext_r: jnp.ndarray
    mcp_const: jnp.ndarray
    abd: jnp.ndarray
    pcsa: jnp.ndarray
    fmax: jnp.ndarray
    chi_rb: jnp.ndarray
    chi_ub: jnp.ndarray
    keps_ub: jnp.ndarray
    keps_rb: jnp.ndarray
    passive: jnp.ndarray

    def digit(self, i: int) -> "TendonParams":
        """The parameters of digit ``i`` (0 = index) of a four-digit set, keeping a length-1 digit axis."""
        return TendonParams(*[np.asarray(f)[i:i + 1] for f in self])


def _get(table: dict, key: str, path: str) -> float:
    v = table.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ModelFileError(f"'{path}.{key}' must be a finite number", file="model")
    return float(v)


def finger_length_ratios(model: ModelParameters) -> np.ndarray:
    """Finger length / index finger length for the four digits (sum of the phalanx length fractions)."""
    fr = np.asarray(model.length_fractions()).sum(axis=1)
    return fr / fr[0]


def objective_mask(model: ModelParameters) -> np.ndarray:
    """(11,) bool: which of F1..F11 enter the stress objective (``[tendons].objective_set``)."""
    names = model.raw.get("tendons", {}).get("objective_set", ["fdp", "fds", "lum", "ri", "ui", "eip"])
    aliases = {"adq": "ui", "edq": "eip", "virtual": "eip"}
    mask = np.zeros(N_TENDONS, dtype=bool)
    for nm in names:
        key = aliases.get(str(nm).lower(), str(nm).lower())
        if key not in TENDONS:
            raise ModelFileError(f"'tendons.objective_set' names unknown tendon {nm!r}", file="model",
                                 hint=f"choose from {', '.join(TENDONS)}")
        if key in EXTENSOR_TENDONS:
            raise ModelFileError(f"'tendons.objective_set': {nm!r} is a tendon band without a PCSA", file="model")
        mask[TENDONS.index(key)] = True
    if not mask.any():
        raise ModelFileError("'tendons.objective_set' is empty", file="model")
    return mask


def tendon_params(model: ModelParameters) -> TendonParams:
    """Default parameters of the four digits (leading shape (4,)) from ``model``'s ``[tendons]`` tables."""
    t = model.raw.get("tendons")
    if not isinstance(t, dict):
        raise ModelFileError("missing table 'tendons'", file="model")
    fx, er, mc, ab, pc, nw, pm = (t.get(k, {}) for k in ("flexor_excursion", "extensor_radius", "mcp_constant",
                                                         "abduction", "pcsa", "network", "passive_mcp"))
    mm = 1e-3

    def lst(table, key, path):
        v = table.get(key)
        if not isinstance(v, list) or len(v) != 3 or not all(isinstance(e, (int, float)) for e in v):
            raise ModelFileError(f"'{path}.{key}' must be a list of 3 numbers (mcp, pip, dip)", file="model")
        return [float(e) for e in v]

    p = "tendons.flexor_excursion"
    d = np.array([lst(fx, "fdp_d_mm", p), lst(fx, "fds_d_mm", p)]) * mm
    y = np.array([lst(fx, "fdp_y_mm", p), lst(fx, "fds_y_mm", p)]) * mm
    if (d < 0).any() or (y < 0).any():
        raise ModelFileError(f"'{p}': d and y must be >= 0", file="model")
    r = np.array([_get(er, k, "tendons.extensor_radius") for k in ("te_mm", "es_mm", "ub_mm", "rb_mm")]) * mm
    if (r <= 0).any():
        raise ModelFileError("'tendons.extensor_radius': radii must be > 0", file="model")
    const = np.array([_get(mc, f"{k}_mm", "tendons.mcp_constant") for k in ("lum", "ri", "ui", "edc", "eip")]) * mm
    abd = np.zeros(N_TENDONS)
    for k in MUSCLES:
        abd[TENDONS.index(k)] = _get(ab, f"{k}_mm", "tendons.abduction") * mm
    cm2 = 1e-4
    tension = _get(pc, "specific_tension_n_cm2", "tendons.pcsa") / cm2     # N/m^2
    base = {k: _get(pc, f"{k}_cm2", "tendons.pcsa") * cm2 for k in MUSCLES}
    if min(base.values()) <= 0 or tension <= 0:
        raise ModelFileError("'tendons.pcsa': PCSA and specific tension must be > 0", file="model")
    edq = _get(pc, "edq_cm2", "tendons.pcsa") * cm2
    virt = _get(pc, "virtual_cm2", "tendons.pcsa") * cm2
    chi_rb, chi_ub = _get(nw, "chi_rb", "tendons.network"), _get(nw, "chi_ub", "tendons.network")
    k_n = _get(nw, "k_n", "tendons.network")
    eps_ub, eps_rb = _get(nw, "eps_ub", "tendons.network"), _get(nw, "eps_rb", "tendons.network")
    passive = np.array([_get(pm, k, "tendons.passive_mcp") for k in ("a", "b", "c", "d")])

    scale = finger_length_ratios(model) if t.get("scale_by_finger_length", True) else np.ones(4)
    pcsa = np.full((4, N_TENDONS), np.nan)
    for i, dg in enumerate(DIGITS):
        for k in MUSCLES:
            pcsa[i, TENDONS.index(k)] = base[k]
        if dg in ("middle", "ring"):
            pcsa[i, 10] = virt
        elif dg == "little":
            pcsa[i, 10] = edq
    fmax = np.where(np.isnan(pcsa), np.inf, tension * np.nan_to_num(pcsa))
    s = scale[:, None]
    return TendonParams(
        flex_d=np.asarray(d[None] * scale[:, None, None]), flex_y=np.asarray(y[None] * scale[:, None, None]),
        ext_r=r[None] * s, mcp_const=const[None] * s, abd=abd[None] * s, pcsa=pcsa, fmax=fmax,
        chi_rb=np.full(4, chi_rb), chi_ub=np.full(4, chi_ub), keps_ub=np.full(4, k_n * eps_ub),
        keps_rb=np.full(4, k_n * eps_rb), passive=np.tile(passive, (4, 1)))


def network_chains(model, digits) -> tuple[list[int], dict[int, str]]:
    """Which chains of ``model`` (a :class:`handdyn.model.Model`) Stage II solves, among the chains ``digits``
    (layout indices of the chains whose joints were all recorded): those whose model file gives them a
    tendon network (``finger``, or ``finger-abduction``: the same network with the MCP ab/adduction moment
    balancing the chain's ab/adduction torque) and whose name is one of the seed's digits (the ``[tendons]``
    tables hold the parameters of those four fingers).  One solve takes one network kind: the first
    network chain's; a chain of another kind is reported.  Returns (their indices, {index: why not} for
    every other chain)."""
    solve, why = [], {}
    have = set(int(i) for i in digits)
    kinds = [c.tendon_network for c in model.chains if c.tendon_network is not None]
    kind = kinds[0] if kinds else None
    for i, c in enumerate(model.chains):
        if c.tendon_network is None:
            why[i] = "the model gives the chain no tendon network"
        elif c.name not in DIGITS:
            why[i] = (f"the {c.tendon_network!r} network's parameters ([tendons]) are tabled for the chains "
                      f"{', '.join(DIGITS)} only")
        elif c.tendon_network != kind:
            why[i] = (f"one Stage II solve takes one network kind: the hand's is {kind!r}, this chain's "
                      f"{c.tendon_network!r}")
        elif i not in have:
            why[i] = "a joint was not recorded"
        else:
            solve.append(i)
    return solve, why


def network_inputs(model, chains, theta, tau) -> tuple[np.ndarray, np.ndarray, bool]:
    """The Stage II inputs of the chains ``chains`` (layout indices, one network kind: :func:`network_chains`)
    from per-joint arrays theta (rad) and tau (N m) (..., C, J) on the model's layout: (theta, tau)
    (..., len(chains), A) in the network's axes order (mcp, pip, dip[, abd]) with the chain's
    ``network_signs`` applied, and whether the network balances an ab/adduction torque (``finger-abduction``).
    The seed's fingers are their first three slots (values unchanged: the identity mapping, signs +1)."""
    th, tq = np.asarray(theta), np.asarray(tau)
    sel = np.asarray(chains, int)
    kind = model.chains[int(sel[0])].tendon_network if sel.size else "finger"
    axes = NETWORK_AXES[kind]
    slots = [model.chains[int(i)].network_slots(axes) for i in sel]
    idx = np.array([i for i, _ in slots], int).reshape(len(slots), len(axes))      # (chains, A)
    sg = np.array([g for _, g in slots], float).reshape(idx.shape)
    take = lambda x: np.take_along_axis(x[..., sel, :], np.broadcast_to(idx, x.shape[:-2] + idx.shape), -1) * sg
    return take(th), take(tq), kind == "finger-abduction"


def chain_passive_coefficients(model, chains, params: TendonParams | None = None) -> dict[int, np.ndarray]:
    """The passive joint moments Stage II subtracts (:func:`passive_torque`: the MCP cubic of eq. 4.3,
    ``[tendons.passive_mcp]``), as per-joint cubic coefficients on the model's chains, for Stage I's chains
    (:attr:`handdyn.core.chain.SerialChain.passive`): {chain index: (J, 4) a, b, c, d}, for the chains among
    ``chains`` (layout indices) that Stage II solves (:func:`network_chains`; the others get none).  The
    MCP flexion joint takes the cubic in the chain's own sign convention (network angle and torque = sign x
    the joint's, :meth:`handdyn.model.structure.ModelChain.network_slots`), every other joint zero, so the
    two stages evaluate one passive model.  ``params``: the model's :func:`tendon_params` (None: read)."""
    params = tendon_params(model.parameters) if params is None else params
    solve, _ = network_chains(model, chains)
    out = {}
    for i in solve:
        c = model.chains[i]
        (j, *_), (sg, *_) = c.network_slots(NETWORK_AXES[c.tendon_network])
        a, b, cc, d = np.asarray(params.passive, float)[DIGITS.index(c.name)]
        # tau_joint(q) = sg * cubic(sg * q): the odd powers keep their coefficients, the even ones take sg
        coef = np.zeros((c.n_joints, 4))
        coef[j] = (a, sg * b, cc, sg * d)
        out[int(i)] = coef
    return out


def chain_tendon_params(params: TendonParams, names) -> TendonParams:
    """The rows of a four-digit :func:`tendon_params` set for the chains ``names`` (seed digit names), in order."""
    rows = [DIGITS.index(n) for n in names]
    return TendonParams(*[np.asarray(f)[rows] for f in params])


def excursion_g(theta):
    """g(theta) of the flexor tendon-excursion model (dimensionless; theta in rad): m = d + y g(theta).

    g(theta) = theta / (2 sin^2(theta/2)) - cot(theta/2); g(0) = 0, g(pi/2) = pi/2 - 1.  Near 0 the
    closed form cancels catastrophically, so its Taylor series theta/3 + theta^3/90 + theta^5/2520 is used.
    """
    import jax.numpy as jnp

    th = jnp.asarray(theta)
    small = jnp.abs(th) < 1e-2
    ts = jnp.where(small, 1.0, th)
    h = 0.5 * ts
    closed = ts / (2.0 * jnp.sin(h) ** 2) - jnp.cos(h) / jnp.sin(h)
    series = th / 3.0 + th ** 3 / 90.0 + th ** 5 / 2520.0
    return jnp.where(small, series, closed)


def moment_arms(theta, p: TendonParams):
    """Moment-arm matrix (..., 4, 11) in m: rows (mcp, pip, dip, abd), columns F1..F11 (``TENDONS``).

    theta: (..., 3) flexion angles (mcp, pip, dip) in rad; ``p`` broadcasts against theta's leading axes.
    """
    import jax.numpy as jnp

    th = jnp.asarray(theta)
    g = excursion_g(th)                                        # (..., 3)
    fd = jnp.asarray(p.flex_d) + jnp.asarray(p.flex_y) * g[..., None, :]   # (..., 2, 3)
    r = jnp.asarray(p.ext_r)
    c = jnp.asarray(p.mcp_const)
    shape = jnp.broadcast_shapes(th.shape[:-1], fd.shape[:-2], r.shape[:-1], c.shape[:-1],
                                 jnp.shape(p.abd)[:-1])
    z = jnp.zeros(shape)
    fd = jnp.broadcast_to(fd, shape + (2, 3))
    r = jnp.broadcast_to(r, shape + (4,))
    c = jnp.broadcast_to(c, shape + (5,))
    mcp = jnp.stack([fd[..., 0, 0], fd[..., 1, 0], z, z, z, z, c[..., 0], c[..., 1], c[..., 2], c[..., 3], c[..., 4]], -1)
    pip = jnp.stack([fd[..., 0, 1], fd[..., 1, 1], z, -r[..., 1], -r[..., 2], -r[..., 3], z, z, z, z, z], -1)
    dip = jnp.stack([fd[..., 0, 2], z, -r[..., 0], z, z, z, z, z, z, z, z], -1)
    abd = jnp.broadcast_to(jnp.asarray(p.abd), shape + (N_TENDONS,)) * jnp.asarray(_MASK[3], dtype=float)
    return jnp.stack([mcp, pip, dip, abd], axis=-2)


def passive_torque(theta, p: TendonParams):
    """Passive joint torque (..., 3) in N m (mcp, pip, dip): the cubic of eq. 4.3 at the MCP, 0 elsewhere."""
    import jax.numpy as jnp

    th = jnp.asarray(theta)
    mcp = cubic_moment(th[..., 0], jnp.asarray(p.passive), jnp)
    z = jnp.zeros_like(mcp)
    return jnp.stack([mcp, z, z], axis=-1)


def moment_arm_columns() -> list[str]:
    """Column names ``<digit>_<tendon>_<joint>`` of moment_arms.csv (nonzero entries, joint incl. 'abd')."""
    cols = []
    for dg in DIGITS:
        names = tendon_names(dg)
        for k in range(N_TENDONS):
            for r, row in enumerate(ROWS):
                if _MASK[r, k]:
                    cols.append(f"{dg}_{names[k]}_{row}")
    return cols


__all__ = ["TENDONS", "ROWS", "MUSCLES", "MOMENT_MASK", "TendonParams", "tendon_names", "tendon_params",
           "finger_length_ratios", "objective_mask", "excursion_g", "moment_arms", "passive_torque",
           "moment_arm_columns", "network_chains", "chain_tendon_params", "chain_passive_coefficients", "JOINTS"]
