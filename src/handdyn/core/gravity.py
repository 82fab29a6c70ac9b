"""Gravity on the hand's chains (issue 26, item 1): the setting and the generalized gravity torques.

The seed model (and the source) computes joint torques of fingers that move on a fixed palm without
gravity.  With the hand held still in a known orientation, gravity adds to every joint the torque that
holds the segments distal to it against their weight: the generalized gravity force ``g(q) = dU/dq`` of
each chain (the ``g(q)`` of ``M q_dd + C q_d + g(q) = tau``, :func:`handdyn.core.chain.inverse_dynamics`),
computed on the chains placed in the hand frame (:func:`handdyn.model.export.placed_chains`), so that it
is the gravity of the exported MJCF/URDF/.osim models under the same vector.

A setting is ``none`` (the seed's and the source's case), a named orientation of the hand or a vector
``gx,gy,gz`` (m/s^2) in the hand frame of the model file (x distal, y radial, z dorsal for a right hand;
see ``data/whole_hand.toml``).  The names say which side of the hand faces up, so they keep their
anatomical meaning for a left hand mirrored into the right-hand model:

===============  ===================  =================================
name             gravity (hand frame)  the hand
===============  ===================  =================================
``palm-down``    (0, 0, -g)           dorsum up (pronated, on a table)
``palm-up``      (0, 0, +g)           palm up (supinated)
``thumb-up``     (0, -g, 0)           radial side up (mid-prone, a handshake)
``thumb-down``   (0, +g, 0)           ulnar side up
``fingers-up``   (-g, 0, 0)           fingers pointing up
``fingers-down`` (+g, 0, 0)           fingers hanging down
===============  ===================  =================================

with g = 9.80665 m/s^2 (standard gravity).  The orientation is constant over the trial; a per-frame
orientation (from markers or an IMU) is the rest of issue 26.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import InputError

STANDARD_GRAVITY = 9.80665  # m/s^2 (3rd CGPM, 1901)

ORIENTATIONS = {
    "palm-down": (0.0, 0.0, -STANDARD_GRAVITY),
    "palm-up": (0.0, 0.0, STANDARD_GRAVITY),
    "thumb-up": (0.0, -STANDARD_GRAVITY, 0.0),
    "thumb-down": (0.0, STANDARD_GRAVITY, 0.0),
    "fingers-up": (-STANDARD_GRAVITY, 0.0, 0.0),
    "fingers-down": (STANDARD_GRAVITY, 0.0, 0.0),
}


class Gravity(NamedTuple):
    """A gravity setting: ``name`` (an orientation of :data:`ORIENTATIONS`, ``"vector"`` or ``"none"``) and
    ``vector`` (3,) m/s^2 in the hand frame (None for none)."""

    name: str
    vector: np.ndarray | None

    def as_dict(self) -> dict:
        return {"setting": self.name, "vector_m_s2_hand_frame": None if self.vector is None else
                [float(v) for v in self.vector], "frame": "hand frame of the model file (x distal, y radial, "
                "z dorsal for a right hand)"}


NO_GRAVITY = Gravity("none", None)


def parse_gravity(text: str | None, option: str = "--gravity") -> Gravity:
    """The :class:`Gravity` of a command-line setting: None or ``none``, a name of :data:`ORIENTATIONS`, or
    three numbers ``gx,gy,gz`` (m/s^2, hand frame).  Anything else is an :class:`InputError` naming
    ``option``."""
    if text is None or text.strip().lower() == "none":
        return NO_GRAVITY
    key = text.strip().lower()
    if key in ORIENTATIONS:
        return Gravity(key, np.asarray(ORIENTATIONS[key], float))
    try:
        v = [float(x) for x in key.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(np.isfinite(v)):
        raise InputError(f"{option}: {text!r} is neither an orientation nor three numbers gx,gy,gz (m/s^2)",
                         hint="orientations: none, " + ", ".join(ORIENTATIONS))
    return Gravity("vector", np.asarray(v, float))


def as_gravity(value, option: str = "--gravity") -> Gravity:
    """A :class:`Gravity` from what a caller may hold: a Gravity, None, a command-line text
    (:func:`parse_gravity`) or three numbers (m/s^2, hand frame)."""
    if isinstance(value, Gravity):
        return value
    if value is None or isinstance(value, str):
        return parse_gravity(value, option)
    return parse_gravity(",".join(repr(float(v)) for v in np.ravel(value)), option)


def gravity_torques(model, theta: np.ndarray, chains, gravity: np.ndarray, hand_length_m: float,
                    hand_breadth_m: float | None = None) -> np.ndarray:
    """The generalized gravity torques g(q) (N m, (n, C, J); NaN where not computed) of ``model``'s chains
    ``chains`` (indices) at the angles ``theta`` (rad, (n, C, J) in the model's layout) under ``gravity``
    (3,) m/s^2 in the hand frame: the joint torques that hold the still chain against its weight (add them
    to the free-motion inverse dynamics for the torque of the movement under gravity)."""
    import jax.numpy as jnp

    from ..model.export import placed_chains
    from .chain import bias_forces

    out = np.full(np.shape(theta), np.nan)
    g = jnp.asarray(np.asarray(gravity, float))
    for i, (c, pc) in zip(chains, placed_chains(model, hand_length_m, hand_breadth_m, chains=list(chains))):
        J = c.n_joints
        q = jnp.asarray(np.asarray(theta)[:, i, :J])
        out[:, i, :J] = np.asarray(bias_forces(q, jnp.zeros_like(q), pc, g))
    return out
