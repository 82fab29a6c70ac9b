"""The ``[chains]`` tables of a model file: parsing and validation into a :class:`~handdyn.model.structure.Model`.

A model file is the parameter file of :mod:`handdyn.core.parameters` (``handdyn/data/model.toml``, deep-merged
with the user's ``--model`` file) with one table per chain, in the order the hand lists them::

    [chains.index]
    citation = "where the geometry comes from"          # every table with numbers cites its source
    joints   = ["mcp", "pip", "dip"]                     # proximal -> distal; joint k moves segment k
    segments = ["proximal", "middle", "distal"]
    columns  = ["index_mcp", "index_pip", "index_dip"]   # the trial column of each joint
    axis     = [[0, 0, -1], [0, 0, -1], [0, 0, -1]]     # in the parent segment's frame
    anthropometry = "index"          # segment rule: row of [anthropometry.segment_length_fraction] and
                                     # [anthropometry.radius_fraction] (J lengths, J + 1 radii)
    tendon_network = "finger"        # optional: the Stage II network of the chain

Optional keys, each a list with one entry per joint: ``sign`` (+1/-1, default +1), ``origin_m`` or
``origin_fraction`` (3-vectors in the parent frame; default: the parent segment's distal end),
``rotation_rpy_rad``, ``range_deg`` ([lower, upper]; default the ``[preprocessing]`` plausibility range) and
``actuator`` (default ``"two-component"``); an empty entry ``[]`` in ``origin_m``, ``origin_fraction`` or
``rotation_rpy_rad`` keeps that joint's default.  Per chain ``base_origin_m`` or ``base_origin_fraction``
(of the hand length) and ``base_rotation_rpy_rad``, ``massless_segments`` (names of zero-length, massless
links: the link between two axes of one joint; the anthropometry row then lists the other segments only),
and ``enabled = false`` to leave a chain of the defaults out.  Instead of ``anthropometry``, explicit
segments: ``mass_kg`` (J,), ``com_m`` (J, 3), ``inertia_kgm2`` (J, 3, 3) about the COM, ``length_m`` (J,).

The model's ``[hand]`` table: ``unmodelled_columns``, trial columns that are read but not modelled (a
glove's palm-arch and wrist channels): a trial may hold them, nothing uses them, and every other column the
model does not name stays an error.

Every error names the file and the key (``chains.index.axis[1]``) and says what was expected.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..core.parameters import ModelParameters, load_model
from ..errors import ModelFileError
from .structure import Chain, Joint, Model, Segment

ACTUATORS = ("two-component",)
TENDON_NETWORKS = ("finger", "finger-abduction")
#: the axes of each network, in the order of its frames' columns (Stage II), and its default chain mapping
NETWORK_AXES = {"finger": ("mcp", "pip", "dip"), "finger-abduction": ("mcp", "pip", "dip", "abd")}
_CHAIN_KEYS = {"citation", "joints", "segments", "columns", "axis", "anthropometry", "tendon_network", "sign",
               "origin_m", "origin_fraction", "rotation_rpy_rad", "range_deg", "actuator", "base_origin_m",
               "base_rotation_rpy_rad", "enabled", "mass_kg", "com_m", "inertia_kgm2", "length_m",
               "base_origin_fraction", "massless_segments", "network_joints", "network_signs"}
_HAND_KEYS = {"citation", "unmodelled_columns"}


def _file(params: ModelParameters) -> str:
    return params.sources[-1] if params.sources else "<default>"


class _Reader:
    """Typed access to one chain table with errors that name the file and the key."""

    def __init__(self, table: Mapping[str, Any], path: str, file: str):
        self.t, self.path, self.file = table, path, file

    def fail(self, key: str, msg: str, hint: str | None = None):
        raise ModelFileError(f"'{self.path}.{key}' {msg}", file=self.file, hint=hint)

    def names(self, key: str, n: int | None = None) -> tuple[str, ...]:
        v = self.t.get(key)
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x.strip() for x in v):
            self.fail(key, "must be a non-empty list of names")
        if n is not None and len(v) != n:
            self.fail(key, f"has {len(v)} entries; the chain has {n} joints")
        if len(set(v)) != len(v):
            self.fail(key, "has a repeated name")
        return tuple(v)

    def number(self, value, key: str, *, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, f"= {value!r} must be a finite number")
        if positive and value <= 0:
            self.fail(key, f"= {value!r} must be positive")
        if nonneg and value < 0:
            self.fail(key, f"= {value!r} must not be negative")
        return float(value)

    def vectors(self, key: str, n: int, dim: int, default=None, allow_empty: bool = False) -> list:
        """One ``dim``-vector per joint; with ``allow_empty`` an entry ``[]`` is None (the joint's default)."""
        v = self.t.get(key, default)
        if v is default and default is None:
            return [None] * n
        if not isinstance(v, list) or len(v) != n:
            self.fail(key, f"must be a list of {n} entries (one per joint), each [{', '.join(['x'] * dim)}]"
                      + (" or [] for the default" if allow_empty else ""))
        out = []
        for i, e in enumerate(v):
            if allow_empty and e == []:
                out.append(None)
                continue
            if not isinstance(e, list) or len(e) != dim:
                self.fail(f"{key}[{i}]", f"must be a list of {dim} numbers")
            out.append(tuple(self.number(x, f"{key}[{i}]") for x in e))
        return out

    def per_joint(self, key: str, n: int, default):
        v = self.t.get(key)
        if v is None:
            return [default] * n
        if not isinstance(v, list) or len(v) != n:
            self.fail(key, f"must be a list of {n} entries (one per joint)")
        return v


def _chain(name: str, t: Mapping[str, Any], params: ModelParameters, file: str) -> Chain:
    path = f"chains.{name}"
    r = _Reader(t, path, file)
    unknown = sorted(set(t) - _CHAIN_KEYS)
    if unknown:
        r.fail(unknown[0], "is not a chain key", hint="chain keys: " + ", ".join(sorted(_CHAIN_KEYS)))
    joints = r.names("joints")
    J = len(joints)
    segments = r.names("segments", J)
    columns = r.names("columns", J)
    axes = r.vectors("axis", J, 3, default=None)
    if axes[0] is None:
        r.fail("axis", "is required: one axis [x, y, z] per joint, in the parent segment's frame")
    for i, a in enumerate(axes):
        if np.linalg.norm(a) < 1e-9:
            r.fail(f"axis[{i}]", "is the zero vector; a joint axis needs a direction")
    signs = r.per_joint("sign", J, 1)
    for i, s in enumerate(signs):
        if s not in (1, -1) or isinstance(s, bool):
            r.fail(f"sign[{i}]", f"= {s!r} must be 1 or -1")
    origin_m = r.vectors("origin_m", J, 3, allow_empty=True)
    origin_f = r.vectors("origin_fraction", J, 3, allow_empty=True)
    if "origin_m" in t and "origin_fraction" in t:
        r.fail("origin_fraction", "and 'origin_m' both given; give one")
    rot = r.vectors("rotation_rpy_rad", J, 3, allow_empty=True)
    pp = params.raw.get("preprocessing", {})
    default_range = (float(pp.get("min_angle_deg", -90.0)), float(pp.get("max_angle_deg", 150.0)))
    ranges = r.per_joint("range_deg", J, list(default_range))
    rng = []
    for i, e in enumerate(ranges):
        if not isinstance(e, list) or len(e) != 2:
            r.fail(f"range_deg[{i}]", "must be [lower, upper] in degrees")
        lo, hi = (r.number(x, f"range_deg[{i}]") for x in e)
        if not lo < hi:
            r.fail(f"range_deg[{i}]", f"= [{lo:g}, {hi:g}]: lower must be below upper")
        rng.append((lo, hi))
    acts = r.per_joint("actuator", J, "two-component")
    for i, a in enumerate(acts):
        if a not in ACTUATORS:
            r.fail(f"actuator[{i}]", f"= {a!r} is not a known actuator", hint="known: " + ", ".join(ACTUATORS))
    network = t.get("tendon_network")
    if network is not None and network not in TENDON_NETWORKS:
        r.fail("tendon_network", f"= {network!r} is not a known tendon network",
               hint="known: " + ", ".join(TENDON_NETWORKS))
    if network == "finger" and J != 3:
        r.fail("tendon_network", f"'finger' crosses three flexion joints; the chain has {J}")
    net_joints, net_signs = None, None
    if network is not None:
        net_axes = NETWORK_AXES[network]
        net_joints = t.get("network_joints", list(net_axes) if J == len(net_axes) else None)
        if not isinstance(net_joints, list) or sorted(net_joints) != sorted(net_axes) or len(net_joints) != J:
            r.fail("network_joints", f"must name, per joint, the {network!r} network's axis it is "
                   f"({', '.join(net_axes)}), each once")
        net_signs = t.get("network_signs", [1] * J)
        if not isinstance(net_signs, list) or len(net_signs) != J or any(v not in (1, -1) for v in net_signs):
            r.fail("network_signs", "must be a list of +1/-1, one per joint (network angle = sign x joint angle)")
    elif "network_joints" in t or "network_signs" in t:
        r.fail("network_joints", "given without a tendon_network")

    # segments
    segs = []
    massless = t.get("massless_segments", [])
    if not isinstance(massless, list) or not all(isinstance(x, str) for x in massless):
        r.fail("massless_segments", "must be a list of segment names")
    for x in massless:
        if x not in segments:
            r.fail("massless_segments", f"names {x!r}, which is not one of the chain's segments "
                                        f"({', '.join(segments)})")
    if len(set(massless)) != len(massless):
        r.fail("massless_segments", "has a repeated name")
    if massless and segments[-1] in massless:
        r.fail("massless_segments", f"names the last segment {segments[-1]!r}; a massless link lies between two "
                                    "joint axes, so a segment with mass must follow it")
    anth = t.get("anthropometry")
    explicit = [k for k in ("mass_kg", "com_m", "inertia_kgm2", "length_m") if k in t]
    if anth is not None and explicit:
        r.fail(explicit[0], "given together with 'anthropometry'; a chain's segments follow one rule")
    if anth is not None:
        a = params.raw.get("anthropometry", {})
        lf = a.get("segment_length_fraction", {}).get(anth)
        rf = a.get("radius_fraction", {}).get(anth)
        if lf is None or rf is None:
            r.fail("anthropometry", f"= {anth!r} has no row in [anthropometry.segment_length_fraction] and "
                                    "[anthropometry.radius_fraction]")
        ar = _Reader({}, "anthropometry", file)
        # the row covers the segments with mass, in order (a massless link between two axes has no row entry)
        Jm = J - len(massless)
        extra = f" (the {Jm} segments of chain {name} with mass)" if massless else f" (one per segment of chain {name})"
        if not isinstance(lf, list) or len(lf) != Jm:
            ar.fail(f"segment_length_fraction.{anth}", f"must list {Jm} lengths{extra}")
        if not isinstance(rf, list) or len(rf) != Jm + 1:
            ar.fail(f"radius_fraction.{anth}", f"must list {Jm + 1} radii (joint ends and tip of chain {name})")
        k = 0
        for seg_name in segments:
            if seg_name in massless:
                segs.append(Segment(seg_name, "massless", length=0.0, mass=0.0, com=(0.0, 0.0, 0.0),
                                    inertia=((0.0, 0.0, 0.0),) * 3))
                continue
            segs.append(Segment(seg_name, "anthropometry",
                                length_fraction=ar.number(lf[k], f"segment_length_fraction.{anth}[{k}]", positive=True),
                                radius_fraction=(ar.number(rf[k], f"radius_fraction.{anth}[{k}]", positive=True),
                                                 ar.number(rf[k + 1], f"radius_fraction.{anth}[{k + 1}]",
                                                           positive=True))))
            k += 1
    else:
        if massless:
            r.fail("massless_segments", "needs an 'anthropometry' row; explicit segments give a massless link as "
                                        "mass_kg 0, com_m [0, 0, 0] and a zero inertia_kgm2")
        missing = [k for k in ("mass_kg", "com_m", "inertia_kgm2") if k not in t]
        if missing:
            r.fail(missing[0], "is required when the chain gives no 'anthropometry' row",
                   hint="segments follow either an anthropometry row or explicit mass_kg, com_m, inertia_kgm2")
        masses = r.per_joint("mass_kg", J, None)
        lengths = r.per_joint("length_m", J, 0.0)
        coms = r.vectors("com_m", J, 3)
        inertias = r.per_joint("inertia_kgm2", J, None)
        for k in range(J):
            m = r.number(masses[k], f"mass_kg[{k}]", nonneg=True)
            L = r.number(lengths[k], f"length_m[{k}]", nonneg=True)
            it = inertias[k]
            if not (isinstance(it, list) and len(it) == 3 and all(isinstance(row, list) and len(row) == 3 for row in it)):
                r.fail(f"inertia_kgm2[{k}]", "must be a 3 x 3 matrix (list of three rows)")
            I = np.array([[r.number(x, f"inertia_kgm2[{k}]") for x in row] for row in it])
            if not np.allclose(I, I.T, rtol=0, atol=1e-12 * max(1.0, np.abs(I).max())):
                r.fail(f"inertia_kgm2[{k}]", "must be symmetric")
            ev = np.linalg.eigvalsh(I)
            tol = 1e-12 * max(float(ev.max()), 1e-300)
            if ev.min() < -tol or any(ev[i] > ev[(i + 1) % 3] + ev[(i + 2) % 3] + tol for i in range(3)):
                r.fail(f"inertia_kgm2[{k}]", "is not a physical inertia (principal moments must be >= 0 and obey "
                                             "the triangle inequality)")
            segs.append(Segment(segments[k], "explicit", length=L, mass=m, com=coms[k],
                                inertia=tuple(tuple(float(x) for x in row) for row in I)))
    if "base_origin_m" in t and "base_origin_fraction" in t:
        r.fail("base_origin_fraction", "and 'base_origin_m' both given; give one")
    base_o = t.get("base_origin_m", [0.0, 0.0, 0.0])
    base_f = t.get("base_origin_fraction")
    base_r = t.get("base_rotation_rpy_rad", [0.0, 0.0, 0.0])
    for key, v in (("base_origin_m", base_o), ("base_rotation_rpy_rad", base_r), ("base_origin_fraction", base_f)):
        if v is not None and (not isinstance(v, list) or len(v) != 3):
            r.fail(key, "must be a list of 3 numbers")
    js = tuple(Joint(name=joints[k], column=columns[k], axis=axes[k], sign=int(signs[k]), origin=origin_m[k],
                     origin_fraction=origin_f[k], rotation_rpy=rot[k], range_deg=rng[k], actuator=acts[k])
               for k in range(J))
    return Chain(name=name, joints=js, segments=tuple(segs), tendon_network=network,
                 network_joints=None if net_joints is None else tuple(net_joints),
                 network_signs=None if net_signs is None else tuple(int(v) for v in net_signs),
                 base_origin=tuple(r.number(x, "base_origin_m") for x in base_o),
                 base_rotation_rpy=tuple(r.number(x, "base_rotation_rpy_rad") for x in base_r),
                 base_origin_fraction=None if base_f is None else tuple(r.number(x, "base_origin_fraction")
                                                                        for x in base_f),
                 citation=str(t.get("citation", "")))


def _unmodelled_columns(params: ModelParameters, file: str, joint_columns) -> tuple[str, ...]:
    """``[hand] unmodelled_columns``: trial columns read but not modelled (validated names)."""
    h = params.raw.get("hand", {})
    if not isinstance(h, Mapping):
        raise ModelFileError("'hand' must be a table", file=file)
    r = _Reader(h, "hand", file)
    unknown = sorted(set(h) - _HAND_KEYS)
    if unknown:
        r.fail(unknown[0], "is not a key of [hand]", hint="keys: " + ", ".join(sorted(_HAND_KEYS)))
    if "unmodelled_columns" not in h:
        return ()
    cols = r.names("unmodelled_columns")
    for c in cols:
        if c == "time" or c in joint_columns:
            r.fail("unmodelled_columns", f"names {c!r}, which a joint reads (or the time column)")
    return cols


def model_from_parameters(params: ModelParameters) -> Model:
    """The :class:`Model` of a loaded parameter file (its ``[chains]`` tables, enabled ones, in order)."""
    file = _file(params)
    tables = params.raw.get("chains")
    if not isinstance(tables, Mapping) or not tables:
        raise ModelFileError("the model has no [chains.<name>] table", file=file,
                             hint="the default model file declares the seed's four fingers")
    chains = []
    for name, t in tables.items():
        if name == "citation" and isinstance(t, str):
            continue
        if not isinstance(t, Mapping):
            raise ModelFileError(f"'chains.{name}' must be a table", file=file)
        if t.get("enabled", True) is False:
            continue
        chains.append(_chain(name, t, params, file))
    if not chains:
        raise ModelFileError("every chain of the model is disabled", file=file)
    cols = [c for ch in chains for c in ch.columns]
    dup = sorted({c for c in cols if cols.count(c) > 1})
    if dup:
        raise ModelFileError(f"trial column {dup[0]!r} is read by two joints", file=file)
    unmodelled = _unmodelled_columns(params, file, set(cols))
    meta = params.raw.get("meta", {})
    density = float(params.raw.get("anthropometry", {}).get("density_kg_m3", 1100.0))
    return Model(name=str(meta.get("name", "hand")), chains=tuple(chains), density=density, parameters=params,
                 unmodelled_columns=unmodelled)


def as_model(model: Model | ModelParameters | None = None) -> Model:
    """The :class:`Model` of ``model``: itself, the chains of loaded parameters (:func:`model_from_parameters`)
    or, for None, the default model file (the seed's hand)."""
    if isinstance(model, Model):
        return model
    return model_from_parameters(load_model() if model is None else model)


def load_hand_model(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Model:
    """Load and validate a model file (deep-merged over the default, as :func:`handdyn.core.parameters.load_model`)
    and return its :class:`Model`.  Raises :class:`~handdyn.errors.ModelFileError` naming file and key."""
    return model_from_parameters(load_model(path, overrides))
