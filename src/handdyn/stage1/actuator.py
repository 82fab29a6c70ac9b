"""The two-component agonist/antagonist torque actuator of Stage I (SPEC 5.1, source eq. 2.2-2.6).

For each joint j::

    tau_flex = -q(t)     [Kp_f (theta - theta_end) + Kd_f (dtheta - dtheta_end)]
    tau_ext  = -s(t / T) [Kp_e (theta - theta_end) + Kd_e (dtheta - dtheta_end)]
    tau      = tau_flex + tau_ext

``t`` is the time from the movement onset (s), ``T`` the movement time (s) and ``u = t / T`` the normalized
time, clipped to [0, 1].  Gains are per radian: Kp in N m/rad, Kd in N m s/rad (SPEC 5.1: the source states
no unit; per-radian gains inside the source's bounds reach free-flexion torques and keep the chain
non-stiff).  ``alpha`` is the rate of the flexor's rising function (1/s) and ``beta`` the shape of the
extensor's (dimensionless).

Parameters of one digit (a chain of J joints) are held as an array of shape (..., 6, J): rows
``PARAM_NAMES`` (Kp_f, Kp_e, Kd_f, Kd_e, alpha, beta), columns the joints (for the seed hand's digits J = 3:
MCP, PIP, DIP).  Flattened row-major that is the 6J-vector of a digit (the source's 18 parameters for J = 3;
:func:`n_params`).

The actuator pulls toward the measured end state, or, with sub-movements (:mod:`handdyn.stage1.strokes`),
toward a moving reference (:func:`reference`) defined here because the simulation evaluates it.

The rising time functions are pluggable (SPEC 5.1, source Ch. V): a :class:`TimeFamily` names a flexor
function ``q(t, T, alpha)`` and an extensor function ``s(t, T, beta)``; families are looked up by name so
that jit-compiled code can take the family as a static argument.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._jitcache import exclude_static, forget_traces
from ..core.parameters import DIGITS, JOINTS
from ..errors import InputError

PARAM_NAMES = ("kp_flex", "kp_ext", "kd_flex", "kd_ext", "alpha", "beta")
PARAM_UNITS = {"kp_flex": "N m/rad", "kp_ext": "N m/rad", "kd_flex": "N m s/rad", "kd_ext": "N m s/rad",
               "alpha": "1/s", "beta": "1"}
N_PARAMS = 18  # parameters of a digit of the seed hand (J = 3 joints); n_params(J) for any chain


def n_params(n_joints: int) -> int:
    """Actuator parameters of a digit with ``n_joints`` joints: 6 per joint."""
    return 6 * int(n_joints)

# log(u) is needed at u = 0 (the first stage of the first step); flooring u keeps u^(beta-1) and its
# derivatives finite (0 * log 0 would be NaN) while changing s(u) by less than 1e-300.
_U_FLOOR = 1e-300


class ActuatorOutput(NamedTuple):
    """Torque (N m) of the actuator: net and its flexor and extensor components, each (..., J)."""

    tau: jnp.ndarray
    tau_flex: jnp.ndarray
    tau_ext: jnp.ndarray


# ----------------------------------------------------------------------------------------- time functions
def q_gamma(t, T, alpha):
    """Gamma(shape 3, rate ``alpha``) cumulative distribution at time ``t`` (s): the monotone 0 -> 1 flexor
    activation SPEC 5.1 uses by default.  ``T`` is unused (kept for the common signature)."""
    x = alpha * jnp.maximum(t, 0.0)
    return 1.0 - (1.0 + x + 0.5 * x * x) * jnp.exp(-x)


def q_printed(t, T, alpha):
    """The source's printed eq. 2.5, ``1 - (1 - alpha t + alpha/2 t^2) exp(-alpha t)`` (overshoots 1; kept
    selectable to reproduce the source)."""
    t = jnp.maximum(t, 0.0)
    return 1.0 - (1.0 - alpha * t + 0.5 * alpha * t * t) * jnp.exp(-alpha * t)


def _u(t, T):
    return jnp.clip(t / T, 0.0, 1.0)


def s_beta(t, T, beta):
    """Beta(``beta``, 1) density ``beta u^(beta-1)`` on normalized time u = t/T clipped to [0, 1] (S0 = 1;
    source eq. 2.6 with B(beta, 1) = 1/beta)."""
    u = jnp.maximum(_u(t, T), _U_FLOOR)
    return beta * jnp.exp((beta - 1.0) * jnp.log(u))


# Plamondon's kinematic theory: the impulse response of a neuromuscular system is lognormal.  Spread of
# the lognormal (in log-time) is a fixed shape constant of this family, not a fitted parameter, so that
# the family keeps the source's six parameters per joint.
LOGNORMAL_SIGMA = 0.5
_GAMMA3_MEDIAN = 2.6740603137235753  # median of Gamma(3, 1): the lognormal flexor shares q_gamma's median


def q_lognormal(t, T, alpha):
    """Lognormal cumulative rise (Plamondon 1995 impulse response integrated) with median 2.674/alpha s
    (that of :func:`q_gamma`) and log-spread ``LOGNORMAL_SIGMA``."""
    tt = jnp.maximum(t, 1e-12)
    z = (jnp.log(tt * alpha / _GAMMA3_MEDIAN)) / LOGNORMAL_SIGMA
    return jnp.where(t > 0, 0.5 * (1.0 + jax.scipy.special.erf(z / jnp.sqrt(2.0))), 0.0)


def s_lognormal(t, T, beta):
    """Lognormal impulse response (Plamondon 1995) on normalized time u, mode-free parameterization: median
    at u = beta/(beta+1) (the mean of Beta(beta, 1)), log-spread ``LOGNORMAL_SIGMA``; unit area on u > 0."""
    u = jnp.maximum(_u(t, T), 1e-12)
    mu = jnp.log(beta / (beta + 1.0))
    z = (jnp.log(u) - mu) / LOGNORMAL_SIGMA
    dens = jnp.exp(-0.5 * z * z) / (u * LOGNORMAL_SIGMA * jnp.sqrt(2.0 * jnp.pi))
    return jnp.where(t > 0, dens, 0.0)


# Minimum-jerk ramps (Flash & Hogan 1985): the smoothest bounded-duration transition (zero velocity and
# acceleration at both ends, polynomial 10x^3 - 15x^4 + 6x^5).  Unlike the gamma and lognormal rises, which
# approach their plateau only asymptotically, these activations finish in finite time, as a centrally
# planned, time-limited command would.  Each keeps the source's one shape parameter per component.
def _minjerk(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def q_minjerk(t, T, alpha):
    """Minimum-jerk rise from 0 to 1 over 2 x 2.674/alpha s: its midpoint is the median of
    :func:`q_gamma`, so alpha keeps its meaning (1/s) across families."""
    return _minjerk(jnp.maximum(t, 0.0) * alpha / (2.0 * _GAMMA3_MEDIAN))


def s_minjerk(t, T, beta):
    """Minimum-jerk ramp on normalized time u from a delay u0 to 1, amplitude ``beta`` (s(1) = beta, as the
    Beta(beta, 1) density): u0 = 2 * 0.5^(1/beta) - 1 puts the ramp's midpoint at the median of
    Beta(beta, 1), so beta = 1 ramps over the whole movement and large beta is a late burst."""
    u = _u(t, T)
    u0 = 2.0 * jnp.exp(-jnp.log(2.0) / beta) - 1.0
    return beta * _minjerk((u - u0) / jnp.maximum(1.0 - u0, 1e-9))


class TimeFamily(NamedTuple):
    """A pair of rising time functions: ``flexor(t, T, alpha)`` and ``extensor(t, T, beta)`` (unitless)."""

    name: str
    flexor: Callable
    extensor: Callable
    description: str


FAMILIES: dict[str, TimeFamily] = {
    "gamma": TimeFamily("gamma", q_gamma, s_beta,
                        "q = Gamma(3, alpha) CDF, s = Beta(beta, 1) density on u (SPEC 5.1 default)"),
    "printed": TimeFamily("printed", q_printed, s_beta,
                          "q as printed in the source eq. 2.5 (overshoots 1), s = Beta(beta, 1) density"),
    "lognormal": TimeFamily("lognormal", q_lognormal, s_lognormal,
                            "Plamondon lognormal: q = lognormal CDF, s = lognormal impulse response on u"),
    "minjerk": TimeFamily("minjerk", q_minjerk, s_minjerk,
                          "Flash-Hogan minimum-jerk ramps: q rises 0 -> 1 in finite time, s a delayed ramp to beta"),
}


# The package's own families: their code is covered by the trace cache's source hash.  A family registered
# from outside is not, so calls naming it are never served a stored trace (traced afresh in every process).
BUILTIN_FAMILIES = frozenset(FAMILIES)
exclude_static("family", lambda name: name not in BUILTIN_FAMILIES)


def register_family(family: TimeFamily) -> None:
    """Make a new family of rising functions available by name to the simulation and identification.

    A built-in family cannot be replaced.  Registering a different family under a name already registered
    drops every trace this process holds, so no kernel traced with the old functions is used again; calls
    naming a family from outside the package never use the cross-process trace cache."""
    if family.name in BUILTIN_FAMILIES:
        raise ValueError(f"'{family.name}' is a built-in time-function family; register yours under another name")
    old = FAMILIES.get(family.name)
    FAMILIES[family.name] = family
    if old is not None and old != family:
        forget_traces()


def get_family(name: str) -> TimeFamily:
    try:
        return FAMILIES[name]
    except KeyError:
        raise InputError(f"unknown time-function family '{name}'",
                         hint=f"choose one of {', '.join(sorted(FAMILIES))}") from None


# ---------------------------------------------------------------------------------------------- actuator
def activations(t, T, params, family: str = "gamma"):
    """Flexor and extensor activations q(t), s(t/T) (unitless), each (..., J), for params (..., 6, J)."""
    fam = get_family(family)
    return fam.flexor(t, T, params[..., 4, :]), fam.extensor(t, T, params[..., 5, :])


def actuator_torque(t, T, theta, dtheta, theta_end, dtheta_end, params, family: str = "gamma") -> ActuatorOutput:
    """Actuator torque (N m) at time ``t`` (s from onset) for movement time ``T`` (s).

    ``theta``/``theta_end`` rad, ``dtheta``/``dtheta_end`` rad/s, each (..., J); ``params`` (..., 6, J) as
    in :data:`PARAM_NAMES` (per-radian gains).  Returns net torque and the flexor and extensor components.
    """
    q, s = activations(t, T, params, family)
    d = theta - theta_end
    dd = dtheta - dtheta_end
    tf = -q * (params[..., 0, :] * d + params[..., 2, :] * dd)
    te = -s * (params[..., 1, :] * d + params[..., 3, :] * dd)
    return ActuatorOutput(tf + te, tf, te)


def actuator_stiffness(t, T, params, family: str = "gamma"):
    """Diagonal partial derivatives of the net torque w.r.t. angle (N m/rad) and velocity (N m s/rad),
    each (..., J): ``-(q Kp_f + s Kp_e)`` and ``-(q Kd_f + s Kd_e)``.  Used as the implicit part of the
    Rosenbrock-W integrator."""
    q, s = activations(t, T, params, family)
    return (-(q * params[..., 0, :] + s * params[..., 1, :]),
            -(q * params[..., 2, :] + s * params[..., 3, :]))


def regressors(t, T, theta, dtheta, theta_end, dtheta_end, alpha, beta, family: str = "gamma"):
    """Columns of the linear map from the 4 gains of a joint to its torque for fixed ``alpha``/``beta``:
    ``tau = A @ [Kp_f, Kp_e, Kd_f, Kd_e]`` with A of shape (..., J joints, 4) (rad and rad/s times the
    unitless activations).  The basis of the equation-error initialization (SPEC 5.3)."""
    fam = get_family(family)
    q = fam.flexor(t, T, alpha)
    s = fam.extensor(t, T, beta)
    d = theta - theta_end
    dd = dtheta - dtheta_end
    return jnp.stack([-q * d, -s * d, -q * dd, -s * dd], axis=-1)


# ------------------------------------------------------------------------------------------- parameters
class ActuatorParams(NamedTuple):
    """The 6J control parameters of one digit (or a batch), each field (..., J) joints (MCP, PIP, DIP for
    the seed hand).

    kp_flex, kp_ext: N m/rad; kd_flex, kd_ext: N m s/rad; alpha: 1/s; beta: unitless."""

    kp_flex: jnp.ndarray
    kp_ext: jnp.ndarray
    kd_flex: jnp.ndarray
    kd_ext: jnp.ndarray
    alpha: jnp.ndarray
    beta: jnp.ndarray

    def as_array(self) -> jnp.ndarray:
        """(..., 6, J) array in :data:`PARAM_NAMES` order."""
        return jnp.stack(list(self), axis=-2)

    @classmethod
    def from_array(cls, a, n_joints: int = 3) -> "ActuatorParams":
        """From a (..., 6, J) array, or a flat (..., 6 J) one of ``n_joints`` joints (default the seed's 3)."""
        a = jnp.asarray(a)
        J = int(n_joints)
        if a.shape[-1] == n_params(J) and (a.ndim == 1 or a.shape[-2:] != (6, J)):
            a = a.reshape(a.shape[:-1] + (6, J))
        return cls(*[a[..., i, :] for i in range(6)])


def bounds_array(cfg: dict, n_joints: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (6, J) from the ``[stage1]`` model table (gains N m/rad, N m s/rad; alpha
    1/s; beta 1), the same for each of the ``n_joints`` joints."""
    lo = np.array([cfg["gain_min"]] * 4 + [cfg["alpha_min"], cfg["beta_min"]], float)
    hi = np.array([cfg["gain_max"]] * 4 + [cfg["alpha_max"], cfg["beta_max"]], float)
    J = int(n_joints)
    return np.repeat(lo[:, None], J, axis=1), np.repeat(hi[:, None], J, axis=1)


def joint_labels(n_joints: int, joint_names=None) -> tuple[str, ...]:
    """Names of the joints of a chain in result tables: ``joint_names`` when given, else the seed's
    MCP/PIP/DIP for 3 joints and ``joint0`` ... otherwise."""
    J = int(n_joints)
    if joint_names is not None:
        names = tuple(str(n) for n in joint_names)
        if len(names) != J:
            raise ValueError(f"{len(names)} joint names for a chain of {J} joints")
        return names
    return JOINTS if J == len(JOINTS) else tuple(f"joint{k}" for k in range(J))


def params_table(params, digit_names=None, joint_names=None) -> dict:
    """Parameters (…, D digits, 6, J) or (6, J) as a nested JSON-ready dict with units; joints named by
    ``joint_names`` (default :func:`joint_labels`), digits by ``digit_names`` (default the seed's)."""
    p = np.asarray(params)
    joints = joint_labels(p.shape[-1], joint_names)
    if p.ndim == 2:
        return {name: {"unit": PARAM_UNITS[name], **{j: float(p[i, k]) for k, j in enumerate(joints)}}
                for i, name in enumerate(PARAM_NAMES)}
    names = digit_names or DIGITS
    return {d: params_table(p[i], joint_names=joints) for i, d in enumerate(names)}


# ------------------------------------------------------------------------------ moving target (strokes)
def minimum_jerk(u):
    """Minimum-jerk position profile m(u) = 10u^3 - 15u^4 + 6u^5 and its derivative dm/du on u in [0, 1]
    (Flash & Hogan 1985); C2 at both ends, so the moving target keeps the integrator smooth."""
    u = jnp.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u), 30.0 * u * u * (1.0 - u) ** 2


def reference(t, theta_end, dtheta_end, strokes):
    """Target posture (rad, (..., J)) and velocity (rad/s) of the actuator at time ``t`` (s from the onset;
    scalar or (..., 1) to broadcast against joints) for sub-movement ``strokes`` (K, 2 + J): onset (s),
    duration (s) and the target shift of each joint (rad) (see :mod:`handdyn.stage1.strokes`)."""
    onset, dur, shift = strokes[:, 0:1], strokes[:, 1:2], strokes[:, 2:]          # (K,1), (K,1), (K,J)
    tt = jnp.expand_dims(jnp.asarray(t), -1)                                      # (..., 1, 1) or (1,)
    m, dm = minimum_jerk((tt - onset) / dur)                                      # (..., K, 1)
    th = theta_end + jnp.sum(shift * (1.0 - m), axis=-2)
    dth = dtheta_end - jnp.sum(shift * dm / dur, axis=-2)
    return th, dth
