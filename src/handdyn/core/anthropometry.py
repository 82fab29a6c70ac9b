"""Anthropometric segment model: phalanx lengths from hand length, truncated-cone mass, COM and inertia.

Segments are truncated cones of uniform density (Dempster 1955, 1.1 g/cm^3) with end radii R1 (proximal)
and R2 (distal).  Formulas (SPEC section 3)::

    m = pi rho L (R1^2 + R1 R2 + R2^2) / 3
    z = L (R1^2 + 2 R1 R2 + 3 R2^2) / (4 (R1^2 + R1 R2 + R2^2))             # COM from the proximal end
    I = pi rho L [L^2 (R1^4 + 4R1^3R2 + 10R1^2R2^2 + 4R1R2^3 + R2^4)
                  + 4 (R1^6 + 2R1^5R2 + 3R1^4R2^2 + 3R1^3R2^3 + 3R1^2R2^4 + 2R1R2^5 + R2^6)]
        / (80 (R1^2 + R1 R2 + R2^2))                                         # transverse, about the COM

Thickness scaling (a SPEC gap): radii are fractions of hand length held in the model file; when a trial
gives its hand breadth the radii are further scaled by ``breadth / (breadth_to_length_ratio * length)``.
All functions are pure and accept JAX arrays, so they vmap over Monte-Carlo samples.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .planar import ChainParams, array_namespace

from .parameters import ModelParameters


class Segments(NamedTuple):
    """Inertial properties of the 12 phalanges, each of shape (..., 4 digits, 3 segments), SI units.

    length: m; mass: kg; com: m from the proximal joint; inertia: kg m^2 about the COM (flexion axis);
    radius_proximal, radius_distal: m.
    """

    length: np.ndarray
    mass: np.ndarray
    com: np.ndarray
    inertia: np.ndarray
    radius_proximal: np.ndarray
    radius_distal: np.ndarray


def cone_properties(length, r1, r2, density):
    """Mass (kg), COM from the proximal end (m) and transverse inertia about the COM (kg m^2) of a truncated
    cone with length ``length`` (m), proximal radius ``r1`` and distal radius ``r2`` (m), density (kg/m^3)."""
    s2 = r1**2 + r1 * r2 + r2**2
    mass = np.pi * density * length * s2 / 3.0
    com = length * (r1**2 + 2 * r1 * r2 + 3 * r2**2) / (4.0 * s2)
    p4 = r1**4 + 4 * r1**3 * r2 + 10 * r1**2 * r2**2 + 4 * r1 * r2**3 + r2**4
    p6 = (r1**6 + 2 * r1**5 * r2 + 3 * r1**4 * r2**2 + 3 * r1**3 * r2**3 + 3 * r1**2 * r2**4
          + 2 * r1 * r2**5 + r2**6)
    inertia = np.pi * density * length * (length**2 * p4 + 4.0 * p6) / (80.0 * s2)
    return mass, com, inertia


def segments_from_fractions(hand_length_m, length_fractions, radius_fractions, density, thickness_scale=1.0):
    """Segments from hand length (m), length fractions (4, 3), radius fractions (4, 4) and density (kg/m^3).

    ``thickness_scale`` multiplies all radii (breadth correction or Monte-Carlo spread).
    """
    xp = array_namespace(hand_length_m, length_fractions, radius_fractions, density, thickness_scale)
    hl = xp.asarray(hand_length_m, dtype=float)[..., None, None]
    lf = xp.asarray(length_fractions, dtype=float)
    rf = xp.asarray(radius_fractions, dtype=float) * xp.asarray(thickness_scale, dtype=float)[..., None, None]
    length = hl * lf
    r1 = hl * rf[..., :3]
    r2 = hl * rf[..., 1:]
    mass, com, inertia = cone_properties(length, r1, r2, density)
    return Segments(length, mass, com, inertia, r1, r2)


def thickness_scale(model: ModelParameters, hand_length_m: float, hand_breadth_m: float | None = None) -> float:
    """The factor on every segment radius for a hand of breadth ``hand_breadth_m`` (m; None: 1.0):
    ``breadth / (breadth_to_length_ratio * length)`` (see the module docstring)."""
    scale = 1.0
    if hand_breadth_m is not None and np.isfinite(hand_breadth_m):
        ratio = float(model.raw["anthropometry"]["breadth_to_length_ratio"])
        scale = float(hand_breadth_m) / (ratio * float(hand_length_m))
    return scale


def hand_segments(model: ModelParameters, hand_length_m: float, hand_breadth_m: float | None = None) -> Segments:
    """Segments of digits 2-5 for one hand of length ``hand_length_m`` (m, wrist crease to middle fingertip)
    and optional breadth ``hand_breadth_m`` (m, across the MCP heads)."""
    return segments_from_fractions(float(hand_length_m), model.length_fractions(), model.radius_fractions(),
                                   model.density, thickness_scale(model, hand_length_m, hand_breadth_m))


def trial_chain(model: ModelParameters, trial) -> tuple[Segments, "ChainParams"]:
    """The seed hand's segments for ``trial`` (:func:`hand_segments` from its hand length and breadth) and the
    inertial chain parameters the dynamics take (:class:`handdyn.core.dynamics.ChainParams`).  The chains of
    any model file: :meth:`handdyn.model.Model.chain_groups`."""
    seg = hand_segments(model, trial.hand_length_m, trial.hand_breadth_m)
    return seg, ChainParams.from_segments(seg)
