"""The hand as data: chains of revolute joints and rigid segments (constants only, no trial).

A :class:`Model` is what a model file declares (:mod:`handdyn.model.file`): an ordered tuple of
:class:`Chain`, each an ordered tuple of :class:`Joint` (name, the trial column it reads and its sign, the
axis and origin in the parent segment's frame, an optional fixed rotation, the range, the actuator) and one
:class:`Segment` per joint (the body that joint moves).  Like MuJoCo's ``mjModel`` or Pinocchio's ``Model``
it knows nothing about a movement; sizes that depend on the subject (segment lengths and inertias from the
hand length) are produced on demand by :meth:`Model.serial_chains` and :meth:`Model.planar_params`.

Frames (those of :mod:`handdyn.core.chain`): each chain has its own base frame (the palm frame at the
chain's root; ``Chain.base_origin`` places it in the hand frame for export and drawing).  Joint ``k``
sits at ``origin_k`` in the frame of segment ``k - 1`` (the base for ``k = 0``) and turns segment ``k``
about ``axis_k`` (parent coordinates, right-hand rule, positive = the direction the trial's column counts
positive after ``sign``).  At ``q = 0`` segment ``k``'s frame is the parent frame moved to ``origin_k`` and
turned by ``rotation_k`` (roll-pitch-yaw, radians, URDF convention ``R = Rz(yaw) Ry(pitch) Rx(roll)``).
A segment lies along its +x axis: the default origin of the next joint is the segment's distal end
``(length, 0, 0)``.

Segment inertia comes from one of two rules:

* ``anthropometry`` -- a truncated cone of uniform density (SPEC section 3, :mod:`handdyn.core.anthropometry`)
  whose length and end radii are fractions of the hand length, along +x from the joint: COM at
  ``(z, 0, 0)``, transverse inertia ``I`` about y and z, axial inertia ``3 m (R2^5 - R1^5) / (10 (R2^3 -
  R1^3))`` about x (the solid frustum; ``m R^2 / 2`` for a cylinder).
* ``explicit`` -- mass (kg), COM (m, segment frame) and the inertia tensor about the COM (kg m^2) given in the
  file (generated chains, measured or imaged segments).
* ``massless`` -- a zero-length link without mass (the model file's ``massless_segments``): the link
  between two axes of one joint (a 2-axis MCP, the thumb's two carpometacarpal axes), whose own inertia the
  distal segments carry.

Units: SI (m, kg, kg m^2, rad) except where a name says otherwise (``range_deg``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Optional, Sequence

import numpy as np

from ..core.anthropometry import cone_properties, thickness_scale
from ..core.chain import SerialChain
from ..core.dynamics import ChainParams, take_chains
from ..core.io import ANGLE_RANGE_DEG
from ..core.layout import Layout

SegmentRule = Literal["anthropometry", "explicit", "massless"]


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation matrix of roll-pitch-yaw angles (rad), ``Rz(yaw) Ry(pitch) Rx(roll)`` (URDF's convention)."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class Joint:
    """One revolute joint.

    ``origin`` (3,) m in the parent segment's frame, or None: the parent segment's distal end
    ``(length, 0, 0)`` (the chain's base origin for the first joint).  ``origin_fraction`` instead gives it
    as a fraction of the hand length (scaled with the subject).  ``axis`` (3,) unit vector in the parent
    frame.  ``rotation_rpy`` (3,) rad or None (identity).  ``column``: the trial column holding the joint's
    angle, ``sign`` +1 or -1 (model angle = sign x column angle).  ``range_deg`` (lower, upper) of the
    model angle.  ``actuator``: the Stage I actuator on the joint.
    """

    name: str
    column: str
    axis: tuple[float, float, float]
    sign: int = 1
    origin: Optional[tuple[float, float, float]] = None
    origin_fraction: Optional[tuple[float, float, float]] = None
    rotation_rpy: Optional[tuple[float, float, float]] = None
    range_deg: tuple[float, float] = (-90.0, 150.0)
    actuator: str = "two-component"


@dataclass(frozen=True)
class Segment:
    """The rigid body a joint moves.

    ``rule = "anthropometry"``: ``length_fraction`` (segment length / hand length), ``radius_fraction``
    (proximal, distal end radius / hand length) and the model's density.  ``rule = "explicit"``: ``length``
    (m, the distance to the next joint's default origin), ``mass`` (kg), ``com`` (3,) m in the segment frame,
    ``inertia`` (3, 3) kg m^2 about the COM in the segment frame.
    """

    name: str
    rule: SegmentRule
    length_fraction: Optional[float] = None
    radius_fraction: Optional[tuple[float, float]] = None
    length: Optional[float] = None
    mass: Optional[float] = None
    com: Optional[tuple[float, float, float]] = None
    inertia: Optional[tuple[tuple[float, float, float], ...]] = None


@dataclass(frozen=True)
class Chain:
    """A serial chain: ``joints[k]`` moves ``segments[k]``; ``tendon_network`` names the Stage II network of
    the chain (None: no Stage II).  ``base_origin`` (3,) m and ``base_rotation_rpy`` (3,) rad place the
    chain's base frame in the hand frame (export, drawing); the chain's own dynamics do not depend on them
    while the palm is fixed and gravity is left out."""

    name: str
    joints: tuple[Joint, ...]
    segments: tuple[Segment, ...]
    tendon_network: Optional[str] = None
    base_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_rotation_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    citation: str = ""
    base_origin_fraction: Optional[tuple[float, float, float]] = None
    #: per joint, the axis of the tendon network it is (``tendon_network``'s axes, each once) and its sign
    network_joints: Optional[tuple[str, ...]] = None
    network_signs: Optional[tuple[int, ...]] = None

    def network_slots(self, axes) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """For the network axes ``axes`` (in the network's frame-column order): the chain's joint index that
        is each axis, and its sign (network angle and torque = sign x the joint's)."""
        names = self.network_joints or tuple(axes)
        signs = self.network_signs or (1,) * len(names)
        idx = tuple(names.index(a) for a in axes)
        return idx, tuple(int(signs[k]) for k in idx)

    def base_position(self, hand_length_m: float) -> np.ndarray:
        """The base origin (3,) m in the hand frame for a hand of ``hand_length_m`` (m): ``base_origin_fraction``
        x the hand length where the file gives it, else ``base_origin``."""
        if self.base_origin_fraction is not None:
            return float(hand_length_m) * np.asarray(self.base_origin_fraction, float)
        return np.asarray(self.base_origin, float)

    def base_rotation(self) -> np.ndarray:
        """The base frame's rotation (3, 3) in the hand frame (columns: the base axes in hand coordinates)."""
        return rpy_matrix(self.base_rotation_rpy)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(j.column for j in self.joints)

    def is_planar_three_link(self) -> bool:
        """True when the closed-form planar kernel of :mod:`handdyn.core.dynamics` describes this chain
        exactly: three joints about one common axis (0, 0, -1), no fixed rotations, each joint at the parent
        segment's distal end, COMs on the segments' long axes."""
        if self.n_joints != 3:
            return False
        for k, j in enumerate(self.joints):
            if tuple(np.round(np.asarray(j.axis, float) / np.linalg.norm(j.axis), 15)) != (0.0, 0.0, -1.0):
                return False
            if j.rotation_rpy is not None and any(a != 0.0 for a in j.rotation_rpy):
                return False
            if j.origin is not None or j.origin_fraction is not None:
                return False
        for s in self.segments:
            if s.rule == "massless":
                return False
            if s.rule == "explicit" and (s.com is None or s.com[1] != 0.0 or s.com[2] != 0.0):
                return False
        return True


class ChainGroup(NamedTuple):
    """Chains of a model that are computed together (:meth:`Model.chain_groups`): the same number of joints
    with the same names, and one kind of chain.

    ``index`` -- the chains (indices into ``Model.chains``, i.e. the chain axis of the model's layout);
    ``joint_names`` (J,); ``chain`` -- their dynamics stacked on a leading axis ``len(index)``: a
    :class:`~handdyn.core.dynamics.ChainParams` (the closed-form planar digit: every chain of the group
    :meth:`Chain.is_planar_three_link`) or a :class:`~handdyn.core.chain.SerialChain` (any other chain);
    ``length`` (len(index), J) m the segment lengths (for drawing)."""

    index: tuple[int, ...]
    joint_names: tuple[str, ...]
    chain: object
    length: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def take(self, digits) -> tuple[list[int], object]:
        """The group's chains among ``digits`` (layout indices): (those indices in the group's order, their
        dynamics stacked in that order, numpy fields)."""
        want = set(int(i) for i in digits)
        pos = [k for k, i in enumerate(self.index) if i in want]
        return [self.index[k] for k in pos], take_chains(self.chain, pos)


@dataclass(frozen=True)
class Model:
    """A hand model: its chains (in file order) and the density of the anthropometry rule (kg/m^3).

    Build with :func:`handdyn.model.file.load_hand_model`.  ``parameters`` is the whole validated parameter
    file (:class:`handdyn.core.parameters.ModelParameters`) the chains came from, for the stages' tables."""

    name: str
    chains: tuple[Chain, ...]
    density: float
    parameters: object = field(default=None, repr=False, compare=False)
    unmodelled_columns: tuple[str, ...] = ()

    # --- structure ------------------------------------------------------------------------------
    @property
    def chain_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.chains)

    @property
    def n_chains(self) -> int:
        return len(self.chains)

    @property
    def joints_per_chain(self) -> tuple[int, ...]:
        return tuple(c.n_joints for c in self.chains)

    @property
    def columns(self) -> tuple[str, ...]:
        """Every joint's trial column, chain-major."""
        return tuple(col for c in self.chains for col in c.columns)

    @property
    def layout(self) -> Layout:
        """The (chain, joint) layout of the model's arrays and trial columns (:mod:`handdyn.core.layout`), with
        the columns read but not modelled and the joints' plausibility ranges (None where every joint has
        the reader's default range, as the seed's: its reading is then the same as without a model)."""
        signs = tuple(tuple(j.sign for j in c.joints) for c in self.chains)
        ranges = tuple(tuple((float(j.range_deg[0]), float(j.range_deg[1])) for j in c.joints) for c in self.chains)
        default = tuple(float(v) for v in ANGLE_RANGE_DEG)
        return Layout(chains=self.chain_names, joints=tuple(c.joint_names for c in self.chains),
                      columns=tuple(c.columns for c in self.chains),
                      signs=None if all(s == 1 for ss in signs for s in ss) else signs,
                      unmodelled=tuple(self.unmodelled_columns),
                      ranges_deg=None if all(r == default for rr in ranges for r in rr) else ranges)

    def chain(self, name: str) -> Chain:
        for c in self.chains:
            if c.name == name:
                return c
        raise KeyError(f"model {self.name!r} has no chain {name!r} (chains: {', '.join(self.chain_names)})")

    def is_planar(self) -> bool:
        """Every chain is the planar three-link case (the closed-form fast path applies to the whole hand)."""
        return all(c.is_planar_three_link() for c in self.chains)

    # --- subject-scaled numbers -----------------------------------------------------------------
    def segment_arrays(self, chain: Chain, hand_length_m: float, thickness_scale: float = 1.0) -> dict:
        """Numeric segments of one chain for a hand of ``hand_length_m`` (m): ``length`` (J,) m, ``mass`` (J,)
        kg, ``com`` (J, 3) m, ``inertia`` (J, 3, 3) kg m^2 about the COM, ``com_distance`` (J,) m (COM from
        the proximal joint along x) and ``transverse_inertia`` (J,) kg m^2 (about the flexion axis).
        ``thickness_scale`` multiplies every cone radius (breadth correction).  ``radius`` (J, 2) m: the
        cone's proximal and distal radius (NaN for explicit segments)."""
        J = chain.n_joints
        out = {k: np.zeros(J) for k in ("length", "mass", "com_distance", "transverse_inertia")}
        out["radius"] = np.full((J, 2), np.nan)
        out["com"] = np.zeros((J, 3))
        out["inertia"] = np.zeros((J, 3, 3))
        hl = float(hand_length_m)
        for k, s in enumerate(chain.segments):
            if s.rule == "anthropometry":
                L = hl * float(s.length_fraction)
                # same operation order as core.anthropometry.segments_from_fractions (bit-identical numbers)
                r1 = hl * (float(s.radius_fraction[0]) * thickness_scale)
                r2 = hl * (float(s.radius_fraction[1]) * thickness_scale)
                m, z, it = (float(v) for v in cone_properties(L, r1, r2, self.density))
                # axial inertia of the solid frustum (limit r1 = r2: m r^2 / 2)
                ia = (0.3 * m * (r2**5 - r1**5) / (r2**3 - r1**3)) if abs(r2 - r1) > 1e-15 * max(r1, r2) \
                    else 0.5 * m * r1**2
                out["length"][k], out["mass"][k], out["com_distance"][k] = L, m, z
                out["transverse_inertia"][k] = it
                out["com"][k] = (z, 0.0, 0.0)
                out["inertia"][k] = np.diag([ia, it, it])
                out["radius"][k] = (r1, r2)
            elif s.rule == "massless":
                pass                                # zero length, mass, COM and inertia (the arrays' zeros)
            else:
                out["length"][k] = float(s.length or 0.0)
                out["mass"][k] = float(s.mass)
                out["com"][k] = np.asarray(s.com, float)
                out["inertia"][k] = np.asarray(s.inertia, float)
                out["com_distance"][k] = float(s.com[0])
                out["transverse_inertia"][k] = float(np.asarray(s.inertia, float)[2, 2])
        return out

    def serial_chain(self, name_or_index, hand_length_m: float, thickness_scale: float = 1.0) -> SerialChain:
        """The :class:`~handdyn.core.chain.SerialChain` of one chain (arrays (J, ...), SI units)."""
        chain = self.chains[name_or_index] if isinstance(name_or_index, int) else self.chain(name_or_index)
        seg = self.segment_arrays(chain, hand_length_m, thickness_scale)
        hl = float(hand_length_m)
        J = chain.n_joints
        origin = np.zeros((J, 3))
        axis = np.zeros((J, 3))
        rotation = np.tile(np.eye(3), (J, 1, 1))
        any_rotation = False
        for k, j in enumerate(chain.joints):
            if j.origin is not None:
                origin[k] = np.asarray(j.origin, float)
            elif j.origin_fraction is not None:
                origin[k] = hl * np.asarray(j.origin_fraction, float)
            elif k > 0:
                origin[k] = (seg["length"][k - 1], 0.0, 0.0)
            a = np.asarray(j.axis, float)
            axis[k] = a / np.linalg.norm(a)
            if j.rotation_rpy is not None and any(v != 0.0 for v in j.rotation_rpy):
                rotation[k] = rpy_matrix(j.rotation_rpy)
                any_rotation = True
        return SerialChain(origin=origin, axis=axis, mass=seg["mass"], com=seg["com"], inertia=seg["inertia"],
                           rotation=rotation if any_rotation else None)

    def serial_chains(self, hand_length_m: float, thickness_scale: float = 1.0,
                      chains: Sequence[int] | None = None) -> SerialChain:
        """The chains ``chains`` (indices; default all) stacked on a leading chain axis (C, J, ...); they must
        have the same number of joints J (group them with :meth:`chain_groups` otherwise).  Where some have a
        fixed rotation and others not, the others get the identity."""
        idx = range(self.n_chains) if chains is None else list(chains)
        sizes = {self.chains[i].n_joints for i in idx}
        if len(sizes) != 1:
            raise ValueError(f"model {self.name!r}: chains have {self.joints_per_chain} joints; stack them by size")
        parts = [self.serial_chain(i, hand_length_m, thickness_scale) for i in idx]
        rots = [p.rotation for p in parts]
        if any(r is None for r in rots) and not all(r is None for r in rots):
            rots = [np.tile(np.eye(3), (p.axis.shape[0], 1, 1)) if r is None else r for p, r in zip(parts, rots)]
        rotation = None if all(r is None for r in rots) else np.stack(rots)
        return SerialChain(*(np.stack([getattr(p, f) for p in parts]) for f in ("origin", "axis", "mass", "com",
                                                                                "inertia")), rotation=rotation)

    def planar_params(self, hand_length_m: float, thickness_scale: float = 1.0,
                      chains: Sequence[int] | None = None) -> ChainParams:
        """:class:`~handdyn.core.dynamics.ChainParams` (C, 3) of the closed-form planar kernel for the chains
        ``chains`` (indices; default all), each of which must be :meth:`Chain.is_planar_three_link`."""
        idx = range(self.n_chains) if chains is None else list(chains)
        bad = [self.chains[i].name for i in idx if not self.chains[i].is_planar_three_link()]
        if bad:
            raise ValueError(f"model {self.name!r}: chains {bad} are not planar three-link chains")
        segs = [self.segment_arrays(self.chains[i], hand_length_m, thickness_scale) for i in idx]
        return ChainParams(*(np.stack([s[k] for s in segs]) for k in ("length", "mass", "com_distance",
                                                                       "transverse_inertia")))

    # --- one subject's hand ---------------------------------------------------------------------
    def thickness_scale(self, hand_length_m: float, hand_breadth_m: float | None = None) -> float:
        """The factor on the anthropometry rule's radii for a hand of this length and breadth (m; None: 1)
        (:func:`handdyn.core.anthropometry.thickness_scale`)."""
        if self.parameters is None:
            return 1.0
        return thickness_scale(self.parameters, hand_length_m, hand_breadth_m)

    def group_index(self, generic: bool = False, by_size: bool = False) -> tuple[tuple[int, ...], ...]:
        """The chains (indices) of each of :meth:`chain_groups`' groups, without building their dynamics:
        chains with the same joint names and the same kind (planar three-link or generic; all generic when
        ``generic``, as under gravity or with passive moments), in the order of each group's first chain.
        ``by_size``: chains with the same number of joints and the same kind, whatever their joints' names
        (the whole hand's thumb beside its fingers: a controller that couples every chain of a hand)."""
        keys: dict = {}
        for i, c in enumerate(self.chains):
            keys.setdefault((not generic and c.is_planar_three_link(), c.n_joints if by_size else c.joint_names),
                            []).append(i)
        return tuple(tuple(idx) for idx in keys.values())

    def chain_groups(self, hand_length_m: float, hand_breadth_m: float | None = None,
                     gravity=None, passive=None, by_size: bool = False) -> tuple[ChainGroup, ...]:
        """The model's chains for a hand of length ``hand_length_m`` and breadth ``hand_breadth_m`` (m), in
        :class:`ChainGroup` s: chains with the same joint names and the same kind are stacked together, in
        the order of their first chain.  Planar three-link chains take the closed form (the seed's four
        fingers are one group, bit for bit the chain parameters of
        :func:`handdyn.core.anthropometry.trial_chain`), every other chain the generic serial chain.

        ``gravity``: None (the seed's and the source's free motion) or the gravitational acceleration (3,)
        m/s^2 in the hand frame.  With it every chain takes the generic serial chain carrying the hand's
        gravity in its own base frame (``base_rotation^T g``, :attr:`~handdyn.core.chain.SerialChain.gravity`),
        so that its inverse dynamics and its Stage I simulation fall under the same gravity as the exported
        models (:func:`handdyn.model.export.placed_chain`).

        ``passive``: None (the source's Stage I: no passive tissue) or {chain index: (J, 4) cubic coefficients
        per joint} (:attr:`~handdyn.core.chain.SerialChain.passive`; a chain not named gets zeros); with it,
        too, every chain takes the generic serial chain, carrying its passive joint moments.

        ``by_size``: chains are grouped by their number of joints and kind only (:meth:`group_index`); a
        group's ``joint_names`` are then its first chain's, and each chain's own are its :class:`Chain`'s."""
        scale = self.thickness_scale(hand_length_m, hand_breadth_m)
        g = None if gravity is None else np.asarray(gravity, float).reshape(3)
        generic = g is not None or passive is not None
        groups = []
        for idx in self.group_index(generic=generic, by_size=by_size):
            planar = not generic and self.chains[idx[0]].is_planar_three_link()
            names = self.chains[idx[0]].joint_names
            chain = (self.planar_params if planar else self.serial_chains)(hand_length_m, scale, list(idx))
            if g is not None:
                chain = chain._replace(gravity=np.stack([self.chains[i].base_rotation().T @ g for i in idx]))
            if passive is not None:
                chain = chain._replace(passive=np.stack([
                    np.asarray(passive.get(i, np.zeros((self.chains[i].n_joints, 4))), float) for i in idx]))
            length = np.stack([self.segment_arrays(self.chains[i], hand_length_m, scale)["length"] for i in idx])
            groups.append(ChainGroup(tuple(idx), names, chain, length))
        return tuple(groups)

    def segments_table(self, hand_length_m: float, hand_breadth_m: float | None = None) -> dict:
        """JSON-ready segments of every chain for ``summary.json`` (SI units): per chain and segment
        ``length_m``, ``mass_kg``, and for the anthropometry rule ``com_m`` (from the proximal joint along
        the segment), ``inertia_kgm2`` (transverse, about the COM) and the cone's ``radius_proximal_m`` and
        ``radius_distal_m``; for explicit segments ``com_m`` (3,) in the segment frame and ``inertia_kgm2``
        (3, 3) about the COM."""
        scale = self.thickness_scale(hand_length_m, hand_breadth_m)
        out: dict = {}
        for c in self.chains:
            a = self.segment_arrays(c, hand_length_m, scale)
            out[c.name] = {}
            for k, s in enumerate(c.segments):
                if s.rule == "anthropometry":
                    rec = {"length_m": float(a["length"][k]), "mass_kg": float(a["mass"][k]),
                           "com_m": float(a["com_distance"][k]), "inertia_kgm2": float(a["transverse_inertia"][k]),
                           "radius_proximal_m": float(a["radius"][k, 0]), "radius_distal_m": float(a["radius"][k, 1])}
                else:                       # explicit and massless segments
                    rec = {"length_m": float(a["length"][k]), "mass_kg": float(a["mass"][k]),
                           "com_m": [float(v) for v in a["com"][k]],
                           "inertia_kgm2": [[float(v) for v in row] for row in a["inertia"][k]]}
                out[c.name][s.name] = rec
        return out
