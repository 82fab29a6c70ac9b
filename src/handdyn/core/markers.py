"""Motion-capture markers: the ``.trc`` file format, :func:`read_markers` for any marker file (``.trc`` here,
``.c3d`` in :mod:`handdyn.core.c3d`) and the marker map of a model.

A ``.trc`` file (OpenSim's and most motion-capture systems' text export) holds 3-D marker trajectories: a
header with the data rate and the units (mm or m), a row of marker names, then one row per frame with the
frame number, the time (s) and X, Y, Z of every marker; an empty cell is an occluded marker (NaN here).

A marker map (TOML) says which marker sits on which segment of the model and where::

    [marker_map]
    units = "mm"                 # of the positions below ("mm" or "m")
    [markers]
    MCP2 = {segment = "palm", position = [84.0, 20.0, 8.0]}
    PP2 = {segment = "index.proximal", position = [20.0, 0.0, 9.0]}

``segment`` is ``palm`` (the hand frame of the model: the fixed base every chain hangs from) or
``<chain>.<segment>``; ``position`` is the marker in that segment's frame (origin at the segment's joint, x
along the segment; for the whole-hand and seed models y dorsal in the chain frame, see the model file).
Markers of the data that the map does not name are ignored (and listed); a mapped marker missing from the
data is an error.

A calibration posture (TOML, :func:`read_pose`) gives the joint angles a static calibration trial was held
in, when that is not the model's neutral posture (every joint at 0)::

    [pose]
    units = "deg"                # "deg" (default) or "rad"
    index_mcp = 30.0             # trial column names, as in the trial files (the model's sign convention)
    index_pip = 45.0

Joints the table does not name are at 0.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

UNITS_TO_M = {"mm": 1e-3, "m": 1.0, "cm": 1e-2}


@dataclass(frozen=True)
class MarkerData:
    """Marker trajectories: ``time`` (n,) s, ``names`` (M,), ``xyz`` (n, M, 3) m (NaN where occluded),
    ``rate_hz``, ``file``."""

    time: np.ndarray
    names: tuple[str, ...]
    xyz: np.ndarray
    rate_hz: float
    file: str = ""


def read_trc(path: str | Path) -> MarkerData:
    """Read a ``.trc`` file (tab-separated, OpenSim's layout); positions in m."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8", errors="strict").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read: {e}", file=p) from None
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise InputError("not a .trc file (the first line must start with 'PathFileType')", file=p)
    keys, vals = lines[1].split("\t"), lines[2].split("\t")
    head = dict(zip((k.strip() for k in keys), (v.strip() for v in vals)))
    units = head.get("Units", "mm")
    if units not in UNITS_TO_M:
        raise InputError(f"line 3: unknown Units {units!r} (known: {', '.join(UNITS_TO_M)})", file=p)
    try:
        rate = float(head.get("DataRate", "nan"))
    except ValueError:
        raise InputError(f"line 3: DataRate {head.get('DataRate')!r} is not a number", file=p) from None
    cells = lines[3].split("\t")
    if len(cells) < 3 or cells[0].strip() != "Frame#" or cells[1].strip() != "Time":
        raise InputError("line 4: expected 'Frame#', 'Time' and the marker names", file=p)
    names = [c.strip() for c in cells[2::3] if c.strip()]
    if not names:
        raise InputError("line 4: no marker names", file=p)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"line 4: marker {dup[0]!r} named twice", file=p)
    M = len(names)
    rows, times, line_no = [], [], []
    for ln, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        c = line.split("\t")
        if len(c) < 2 + 3 * M:
            c = c + [""] * (2 + 3 * M - len(c))
        try:
            times.append(float(c[1]))
        except ValueError:
            raise InputError(f"row {ln}: time {c[1]!r} is not a number", file=p) from None
        vals_ = []
        for k in range(3 * M):
            s = c[2 + k].strip()
            if s == "" or s.lower() == "nan":
                vals_.append(math.nan)
                continue
            try:
                v = float(s)
            except ValueError:
                raise InputError(f"row {ln}, marker {names[k // 3]} ({'XYZ'[k % 3]}): {s!r} is not a number",
                                 file=p) from None
            if not math.isfinite(v):
                raise InputError(f"row {ln}, marker {names[k // 3]}: {s!r} is not finite", file=p)
            vals_.append(v)
        rows.append(vals_)
        line_no.append(ln)
    if len(rows) < 2:
        raise InputError("fewer than two frames of data", file=p)
    t = np.asarray(times)
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError(f"row {line_no[bad[0] + 1]}: time {t[bad[0] + 1]} s does not increase", file=p)
    xyz = np.asarray(rows, float).reshape(len(rows), M, 3) * UNITS_TO_M[units]
    return MarkerData(t, tuple(names), xyz, rate if math.isfinite(rate) else float(1.0 / np.median(np.diff(t))),
                      str(p))


MARKER_SUFFIXES = (".trc", ".c3d")


def read_markers(path: str | Path) -> MarkerData:
    """Marker trajectories from a ``.trc`` (:func:`read_trc`) or ``.c3d`` file
    (:func:`handdyn.core.c3d.read_c3d`), chosen by the file's suffix; positions in m."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".trc":
        return read_trc(p)
    if suffix == ".c3d":
        from .c3d import read_c3d

        return read_c3d(p)
    raise InputError(f"marker files are read as {' or '.join(MARKER_SUFFIXES)}, not {suffix or 'a file without a suffix'}",
                     file=p)


def write_trc(path: str | Path, data: MarkerData, units: str = "mm") -> Path:
    """Write ``data`` as a ``.trc`` file (OpenSim's layout; NaN as empty cells); ``units`` of the file."""
    from .atomic import atomic_write

    f = 1.0 / UNITS_TO_M[units]
    n, M = data.xyz.shape[:2]
    out = [f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{data.rate_hz:g}\t{data.rate_hz:g}\t{n}\t{M}\t{units}\t{data.rate_hz:g}\t1\t{n}",
           "Frame#\tTime\t" + "\t".join(f"{m}\t\t" for m in data.names).rstrip("\t"),
           "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(M)), ""]
    for i in range(n):
        v = ["" if not np.isfinite(x) else repr(float(x) * f) for x in data.xyz[i].ravel()]
        out.append(f"{i + 1}\t{float(data.time[i])!r}\t" + "\t".join(v))
    return atomic_write(path, "\n".join(out) + "\n")


@dataclass(frozen=True)
class MarkerMap:
    """Which marker sits where: ``names`` (M,), ``segment`` (M,) ("palm" or "<chain>.<segment>"),
    ``position`` (M, 3) m in that segment's frame; ``file``."""

    names: tuple[str, ...]
    segment: tuple[str, ...]
    position: np.ndarray
    file: str = ""

    def on(self, segment: str) -> list[int]:
        """Indices of the markers on ``segment``."""
        return [k for k, s in enumerate(self.segment) if s == segment]


def _read_toml(p: Path) -> dict:
    """The TOML file ``p`` (a marker map, a calibration posture) as a dict; an unreadable or invalid file is an
    :class:`~handdyn.errors.InputError` that names it."""
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read: {e}", file=p) from None
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not valid TOML: {e}", file=p) from None


def read_marker_map(path: str | Path, model=None) -> MarkerMap:
    """Read a marker map (see the module docstring); with ``model`` (a :class:`handdyn.model.Model`) every
    segment name is checked against its chains and segments."""
    p = Path(path)
    raw = _read_toml(p)
    units = raw.get("marker_map", {}).get("units", "mm")
    if units not in UNITS_TO_M:
        raise InputError(f"marker_map.units: {units!r} is not one of {', '.join(UNITS_TO_M)}", file=p)
    table = raw.get("markers")
    if not isinstance(table, dict) or not table:
        raise InputError("no [markers] table", file=p)
    valid = None
    if model is not None:
        valid = {"palm"} | {f"{c.name}.{s.name}" for c in model.chains for s in c.segments}
    names, segs, pos = [], [], []
    for name, spec in table.items():
        where = f"markers.{name}"
        if not isinstance(spec, dict) or "segment" not in spec or "position" not in spec:
            raise InputError(f"{where}: needs segment and position", file=p)
        seg = spec["segment"]
        if not isinstance(seg, str) or (valid is not None and seg not in valid):
            raise InputError(f"{where}.segment: {seg!r} is not 'palm' or a <chain>.<segment> of the model",
                             file=p, hint=None if valid is None else "known: " + ", ".join(sorted(valid)))
        x = spec["position"]
        if (not isinstance(x, list) or len(x) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in x)):
            raise InputError(f"{where}.position: three finite numbers ({units}) are needed, got {x!r}", file=p)
        names.append(str(name)); segs.append(seg); pos.append([float(v) * UNITS_TO_M[units] for v in x])
    return MarkerMap(tuple(names), tuple(segs), np.asarray(pos, float), str(p))


#: angle units of a calibration posture file
ANGLE_UNITS_TO_RAD = {"deg": math.pi / 180.0, "rad": 1.0}


def read_pose(path: str | Path, model) -> dict[str, np.ndarray]:
    """Read a calibration posture (see the module docstring) for ``model`` (a :class:`handdyn.model.Model`):
    {chain name: model angles (J,) rad}, every chain of the model, 0 where the file names no angle.  Keys are
    the trial columns of the model's joints, values in the file's ``units``, read as a trial column is (model
    angle = the joint's sign x column angle) and checked against the joint's range as a trial column is."""
    from .io import layout_angle_ranges

    p = Path(path)
    raw = _read_toml(p)
    table = raw.get("pose")
    if not isinstance(table, dict):
        raise InputError("no [pose] table", file=p)
    table = dict(table)
    units = table.pop("units", "deg")
    if units not in ANGLE_UNITS_TO_RAD:
        raise InputError(f"pose.units: {units!r} is not one of {', '.join(ANGLE_UNITS_TO_RAD)}", file=p)
    where = {j.column: (c.name, k, j.sign) for c in model.chains for k, j in enumerate(c.joints)}
    # the same plausibility ranges a trial's columns are checked against (as recorded, deg)
    ranges = layout_angle_ranges(model.layout, list(where))
    pose = {c.name: np.zeros(c.n_joints) for c in model.chains}
    for key, v in table.items():
        if key not in where:
            raise InputError(f"pose.{key}: not a joint column of the model", file=p,
                             hint="known: " + ", ".join(where))
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise InputError(f"pose.{key}: a finite number ({units}) is needed, got {v!r}", file=p)
        rng = ranges[key] if isinstance(ranges, dict) else ranges
        rad = float(v) * ANGLE_UNITS_TO_RAD[units]
        if not rng[0] <= math.degrees(rad) <= rng[1]:
            raise InputError(f"pose.{key}: {v!r} {units} is outside the joint's range {rng[0]:g}..{rng[1]:g} deg "
                             "(as recorded)", file=p)
        chain, k, sign = where[key]
        pose[chain][k] = sign * rad
    return pose
