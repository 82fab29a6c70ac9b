"""The planar 3-segment finger chain built in two independent rigid-body engines, Pinocchio and MuJoCo.

Used by ``tests/test_dynamics_crosscheck.py`` (which puts this folder on ``sys.path``) and by
``benchmarks/bench_inverse_dynamics.py``.  It lives here, not under ``tests/``, because the benchmark is a
plain script and must not depend on the test tree; the engines are test/benchmark-only dependencies
(``pin``, ``mujoco``), imported lazily so that importing this module never fails.

The chain (one digit) is the one of ``handdyn.core.dynamics``: segment ``k`` (proximal phalanx first) turns
about a revolute joint whose axis is the z axis; in the segment's own frame the extended finger lies along
+x, the COM is at ``(c_k, 0, 0)`` and the next joint at ``(l_k, 0, 0)``.  Flexion in handdyn turns the finger
towards -y while a positive rotation about +z turns it towards +y; the planar, gravity-free equations of motion
in joint coordinates are the same for a chain and its mirror image, so the joint-space quantities compared
(torques, accelerations, mass matrix) are identical.

Inertia tensor about the COM, in the segment frame: ``diag(I_long, I_k, I_k)`` with ``I_k`` the transverse
inertia of handdyn and ``I_long = longitudinal_fraction * I_k`` a small positive value about the long axis.
Only the z entry enters planar motion; y carries ``I_k`` (rather than something tiny) because MuJoCo rejects
inertias that violate the triangle inequality (``I_x + I_y >= I_z``), and a truncated cone's two transverse
inertias are equal anyway.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

LONGITUDINAL_FRACTION = 0.1  # I_long / I_transverse: only needs to be positive and physically consistent


def _digit_arrays(length, mass, com, inertia):
    out = [np.asarray(a, dtype=float).reshape(3) for a in (length, mass, com, inertia)]
    for name, a in zip(("length", "mass", "com", "inertia"), out):
        if not np.all(np.isfinite(a)) or np.any(a <= 0):
            raise ValueError(f"{name} must be three positive finite numbers, got {a}")
    return out


def pinocchio_chain(length: Sequence[float], mass: Sequence[float], com: Sequence[float],
                    inertia: Sequence[float], longitudinal_fraction: float = LONGITUDINAL_FRACTION):
    """Pinocchio ``(model, data)`` of one digit from its segment lengths (m), masses (kg), COM distances from
    the proximal joint (m) and transverse inertias about the COM (kg m^2), each of length 3.

    Gravity is set to zero.  Joint order in ``q`` is MCP, PIP, DIP.
    """
    import pinocchio as pin

    length, mass, com, inertia = _digit_arrays(length, mass, com, inertia)
    model = pin.Model()
    model.gravity.linear[:] = 0.0
    parent = 0
    placement = pin.SE3.Identity()
    for k, name in enumerate(("mcp", "pip", "dip")):
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, name)
        tensor = np.diag([longitudinal_fraction * inertia[k], inertia[k], inertia[k]])
        model.appendBodyToJoint(parent, pin.Inertia(mass[k], np.array([com[k], 0.0, 0.0]), tensor),
                                pin.SE3.Identity())
        placement = pin.SE3(np.eye(3), np.array([length[k], 0.0, 0.0]))
    return model, model.createData()


def _f(x) -> str:
    """Round-trip exact decimal text of a float for MJCF."""
    return repr(float(x))


def mujoco_mjcf(length: Sequence[float], mass: Sequence[float], com: Sequence[float],
                inertia: Sequence[float], *, timestep: float = 1e-3, integrator: str = "implicitfast",
                longitudinal_fraction: float = LONGITUDINAL_FRACTION) -> str:
    """MJCF text of one digit (arguments as :func:`pinocchio_chain`; ``timestep`` in s).

    No gravity, no joint damping, armature or friction loss, no geoms (hence no contacts).  The integrator
    matters only for ``mj_step``; ``mj_inverse``/``mj_forward`` give the continuous-time quantities.
    """
    length, mass, com, inertia = _digit_arrays(length, mass, com, inertia)
    if integrator not in ("Euler", "RK4", "implicit", "implicitfast"):
        raise ValueError(f"unknown MuJoCo integrator {integrator!r}")
    bodies_open, bodies_close = [], []
    pos = 0.0
    for k, name in enumerate(("mcp", "pip", "dip")):
        i_long = longitudinal_fraction * inertia[k]
        bodies_open.append(
            f'<body name="seg{k}" pos="{_f(pos)} 0 0">'
            f'<joint name="{name}" type="hinge" axis="0 0 1" damping="0" armature="0" frictionloss="0"/>'
            f'<inertial pos="{_f(com[k])} 0 0" mass="{_f(mass[k])}" '
            f'diaginertia="{_f(i_long)} {_f(inertia[k])} {_f(inertia[k])}"/>')
        bodies_close.append("</body>")
        pos = float(length[k])
    return (
        '<mujoco model="handdyn-digit">'
        '<compiler angle="radian" inertiafromgeom="false" balanceinertia="false" boundmass="0" '
        'boundinertia="0"/>'
        f'<option timestep="{_f(timestep)}" integrator="{integrator}" gravity="0 0 0">'
        '<flag contact="disable" gravity="disable"/></option>'
        "<worldbody>" + "".join(bodies_open) + "".join(reversed(bodies_close)) + "</worldbody></mujoco>")


def mujoco_chain(length, mass, com, inertia, **kwargs):
    """MuJoCo ``(model, data)`` of one digit; keyword arguments as :func:`mujoco_mjcf`."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(mujoco_mjcf(length, mass, com, inertia, **kwargs))
    return model, mujoco.MjData(model)


def digit_params(params, digit: int):
    """``(length, mass, com, inertia)`` numpy arrays of digit ``digit`` from a (4, 3) ``ChainParams``."""
    return tuple(np.asarray(getattr(params, f))[digit] for f in ("length", "mass", "com", "inertia"))


# --- one-state evaluations (the peers' own APIs, no vectorization available) ---------------------------

def pin_inverse(model, data, q, v, a) -> np.ndarray:
    """Joint torques (N m) by Pinocchio's RNEA."""
    import pinocchio as pin

    return np.array(pin.rnea(model, data, q, v, a))


def pin_forward(model, data, q, v, tau) -> np.ndarray:
    """Joint accelerations (rad/s^2) by Pinocchio's ABA."""
    import pinocchio as pin

    return np.array(pin.aba(model, data, q, v, tau))


def pin_mass_matrix(model, data, q) -> np.ndarray:
    """Mass matrix (kg m^2) by Pinocchio's CRBA (which fills only the upper triangle)."""
    import pinocchio as pin

    m = np.array(pin.crba(model, data, q))
    return np.triu(m) + np.triu(m, 1).T


def mj_inverse(model, data, q, v, a) -> np.ndarray:
    """Joint torques (N m) by MuJoCo's ``mj_inverse``."""
    import mujoco

    data.qpos[:] = q
    data.qvel[:] = v
    data.qacc[:] = a
    mujoco.mj_inverse(model, data)
    return data.qfrc_inverse.copy()


def mj_forward(model, data, q, v, tau) -> np.ndarray:
    """Joint accelerations (rad/s^2) by MuJoCo's ``mj_forward`` with ``tau`` applied as generalized force."""
    import mujoco

    data.qpos[:] = q
    data.qvel[:] = v
    data.qfrc_applied[:] = tau
    mujoco.mj_forward(model, data)
    return data.qacc.copy()
