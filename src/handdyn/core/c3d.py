"""The ``.c3d`` motion-capture file format: 3-D marker trajectories in, and out (for peers and tests).

A ``.c3d`` file (the binary format of most motion-capture systems: Vicon, Qualisys, Motion Analysis, ...;
C3D.ORG, *The C3D File Format User Guide*, 2008) is a sequence of 512-byte blocks:

* block 1, the **header**: 16-bit words giving the first parameter block, the number of 3-D points, the
  analog values per 3-D frame, the first and last frame numbers, the point scale factor (a 32-bit float:
  negative means the data are 32-bit floats, positive 16-bit integers to be multiplied by it), the first
  data block and the frame rate;
* the **parameter section**: its first 4 bytes give the number of parameter blocks and the processor
  type that wrote the file (84 Intel: little-endian IEEE; 85 DEC: little-endian integers, VAX F floats;
  86 MIPS/SGI: big-endian IEEE), then records of groups (``POINT``, ``ANALOG``, ...) and their
  parameters (``POINT:LABELS``, ``POINT:UNITS``, ``POINT:RATE``, ...), each a name, a signed group id (a
  group's is negative), the offset to the next record, a type (-1 text, 1 byte, 2 int16, 4 float), the
  dimensions and the data;
* the **data section**: per frame, X, Y, Z and a residual word per point (a negative residual is a point
  not seen in that frame), then the frame's analog samples (skipped here).

Only what marker input needs is read: the labelled points, their unit, the rate and the frames; a point not
seen in a frame becomes NaN, as an empty ``.trc`` cell does.  Positions come back in m.  Every defect of the
file (not a c3d, truncated, an unknown processor or unit, a duplicate label) is an
:class:`~handdyn.errors.InputError` that names the file and, for the data, the frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .markers import UNITS_TO_M, MarkerData

BLOCK = 512
PARAMETER_KEY = 0x50       # second byte of the header and of the parameter section
PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_PROCESSOR_CODE = {v: k for k, v in PROCESSORS.items()}


# ------------------------------------------------------------------------------------------- numbers
def _i8(byte: int) -> int:
    """A byte read as a signed 8-bit integer."""
    return byte - 256 if byte > 127 else byte


def _dtype(kind: str, processor: str) -> np.dtype:
    return np.dtype(kind).newbyteorder(">" if processor == "mips" else "<")


def _floats(raw: bytes, processor: str) -> np.ndarray:
    """32-bit floats of a file written by ``processor``.  DEC files hold VAX F floats: the two 16-bit halves
    swapped against IEEE little-endian, and an exponent bias two larger (so the IEEE reading is 4x)."""
    if processor != "dec":
        return np.frombuffer(raw, _dtype("f4", processor)).astype(float)
    b = np.frombuffer(raw, np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]].copy()
    return np.frombuffer(b.tobytes(), "<f4").astype(float) / 4.0


def _float_bytes(values: np.ndarray, processor: str) -> bytes:
    """Inverse of :func:`_floats`."""
    v = np.asarray(values, float)
    if processor != "dec":
        return v.astype(_dtype("f4", processor)).tobytes()
    b = np.frombuffer((v * 4.0).astype("<f4").tobytes(), np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
    return b.tobytes()


# ----------------------------------------------------------------------------------------- parameters
def _parameters(buf: bytes, start: int, n_blocks: int, processor: str, p: Path) -> dict:
    """``{"GROUP:NAME": (type, dims, raw bytes)}`` of the parameter section at byte ``start``."""
    i16 = _dtype("i2", processor)
    end = min(len(buf), start + n_blocks * BLOCK)
    pos = start + 4
    groups: dict[int, str] = {}
    raw: list[tuple[int, str, int, tuple, bytes]] = []
    while pos + 2 <= end:
        nchar = _i8(buf[pos]); gid = _i8(buf[pos + 1])
        if nchar == 0 or gid == 0:
            break
        q = pos + 2 + abs(nchar)
        if q + 2 > end:
            raise InputError("the parameter section ends inside a record (truncated file?)", file=p)
        name = buf[pos + 2:q].decode("ascii", "replace").strip().upper()
        offset = int(np.frombuffer(buf[q:q + 2], i16)[0])
        if gid < 0:
            groups[-gid] = name
        else:
            if q + 4 > end:
                raise InputError(f"parameter {name}: the record is cut off (truncated file?)", file=p)
            typ = _i8(buf[q + 2]); nd = buf[q + 3]
            dims = tuple(int(d) for d in buf[q + 4:q + 4 + nd])
            d0 = q + 4 + nd
            size = abs(typ) * int(np.prod(dims)) if dims else abs(typ)
            if typ not in (-1, 1, 2, 4) or d0 + size > end:
                raise InputError(f"parameter {name}: type {typ} or size {size} is not valid", file=p)
            raw.append((gid, name, typ, dims, buf[d0:d0 + size]))
        if offset <= 0:
            break
        pos = q + offset
    return {f"{groups.get(g, str(g))}:{n}": (t, d, r) for g, n, t, d, r in raw}


def _value(par, processor: str):
    """A parameter's value: a list of strings (text), else a numpy array (ints or floats)."""
    typ, dims, raw = par
    if typ == -1:
        if not dims:
            return [raw.decode("latin-1").strip()]
        width = dims[0]
        n = int(np.prod(dims[1:])) if len(dims) > 1 else 1
        return [raw[k * width:(k + 1) * width].decode("latin-1").strip() for k in range(n)]
    if typ == 1:
        return np.frombuffer(raw, np.uint8).astype(int)
    if typ == 2:
        return np.frombuffer(raw, _dtype("i2", processor)).astype(int)
    return _floats(raw, processor)


def _number(params, key, processor, unsigned16: bool = False):
    if key not in params:
        return None
    v = _value(params[key], processor)
    if isinstance(v, list) or not np.size(v):
        return None
    x = float(np.ravel(v)[0])
    # counts above 32767 are stored in the signed int16 of the format (POINT:USED, POINT:FRAMES)
    return x + 65536 if unsigned16 and params[key][0] == 2 and x < 0 else x


# ------------------------------------------------------------------------------------------------ read
def read_c3d(path: str | Path):
    """Read the 3-D points of a ``.c3d`` file as :class:`handdyn.core.markers.MarkerData` (positions in m,
    NaN where a point is not seen, time (s) from the file's first frame)."""
    p = Path(path)
    try:
        buf = p.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read: {e}", file=p) from None
    if len(buf) < BLOCK or buf[1] != PARAMETER_KEY or buf[0] < 2:
        raise InputError("not a .c3d file (its header block does not point to a parameter section)", file=p)
    ps = (buf[0] - 1) * BLOCK
    if len(buf) < ps + 4:
        raise InputError("the file ends before its parameter section (truncated?)", file=p)
    proc = PROCESSORS.get(buf[ps + 3])
    if proc is None:
        raise InputError(f"unknown processor type {buf[ps + 3]} in the parameter section "
                         "(known: 84 Intel, 85 DEC, 86 MIPS)", file=p)
    u16 = _dtype("u2", proc)
    words = np.frombuffer(buf[:24], u16)
    n_points, n_analog, first, last = (int(words[k]) for k in (1, 2, 3, 4))
    scale = float(_floats(buf[12:16], proc)[0])
    data_block = int(words[8])
    rate = float(_floats(buf[20:24], proc)[0])
    params = _parameters(buf, ps, buf[ps + 2], proc, p)

    used = _number(params, "POINT:USED", proc, unsigned16=True)
    n_points = int(used) if used is not None else n_points
    rate = _number(params, "POINT:RATE", proc) or rate
    if not np.isfinite(rate) or rate <= 0:
        raise InputError(f"the frame rate {rate} Hz is not positive (header and POINT:RATE)", file=p)
    s = _number(params, "POINT:SCALE", proc)
    scale = s if s is not None else scale
    ds = _number(params, "POINT:DATA_START", proc, unsigned16=True)
    data_block = int(ds) if ds else data_block
    n_frames = last - first + 1
    nf = _number(params, "POINT:FRAMES", proc, unsigned16=True)
    if nf is not None and nf > n_frames:      # the header's 16-bit last frame cannot count past 65535
        n_frames = int(nf)
    # the format's default unit is mm (an absent or empty POINT:UNITS)
    units = ([u for u in _value(params["POINT:UNITS"], proc) if u] if "POINT:UNITS" in params else []) or ["mm"]
    units = units[0].lower()
    if units not in UNITS_TO_M:
        raise InputError(f"POINT:UNITS {units!r} is not one of {', '.join(UNITS_TO_M)}", file=p)
    labels: list[str] = []
    for key in ["POINT:LABELS"] + [f"POINT:LABELS{k}" for k in range(2, 10)]:
        if key in params:
            labels += _value(params[key], proc)
    if n_points <= 0:
        raise InputError("the file holds no 3-D points (POINT:USED is 0)", file=p)
    if len(labels) < n_points:
        raise InputError(f"POINT:LABELS names {len(labels)} of the {n_points} points", file=p)
    names = labels[:n_points]
    blank = [k for k, n in enumerate(names) if not n]
    if blank:
        raise InputError(f"point {blank[0] + 1} has an empty label in POINT:LABELS", file=p)
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"marker {dup[0]!r} is labelled twice in POINT:LABELS", file=p)
    if n_frames < 2:
        raise InputError(f"fewer than two frames of data (frames {first} to {last})", file=p)

    is_float = scale < 0
    width = 4 if is_float else 2
    per_frame = 4 * n_points + n_analog
    start = (data_block - 1) * BLOCK
    have = max(0, (len(buf) - start) // (width * per_frame))
    if have < n_frames:
        raise InputError(f"the data section ends in frame {first + have} of {first}..{first + n_frames - 1} "
                         "(truncated file?)", file=p)
    raw = buf[start:start + n_frames * per_frame * width]
    vals = (_floats(raw, proc) if is_float else np.frombuffer(raw, _dtype("i2", proc)).astype(float))
    vals = vals.reshape(n_frames, per_frame)[:, :4 * n_points].reshape(n_frames, n_points, 4)
    xyz = vals[..., :3] * (1.0 if is_float else abs(scale))
    # the residual word: negative for a point not seen (for float data the int16 word stored as a float);
    # writers that mark it by NaN coordinates instead (ezc3d) are read the same way
    xyz[(vals[..., 3] < 0) | ~np.isfinite(xyz).all(axis=-1)] = np.nan
    t = (first - 1 + np.arange(n_frames)) / rate
    return MarkerData(t, tuple(names), xyz * UNITS_TO_M[units], float(rate), str(p))


# ----------------------------------------------------------------------------------------------- write
def _record(name: str, gid: int, body: bytes, processor: str) -> bytes:
    i16 = _dtype("i2", processor)
    nb = name.encode("ascii")
    return bytes([len(nb), gid & 0xFF]) + nb + np.array([len(body) + 2], i16).tobytes() + body


def _param(name: str, gid: int, typ: int, dims: tuple, data: bytes, processor: str) -> bytes:
    body = bytes([typ & 0xFF, len(dims)]) + bytes(dims) + data + bytes([0])
    return _record(name, gid, body, processor)


def write_c3d(path: str | Path, data, *, units: str = "mm", processor: str = "intel",
              integer: bool = False) -> Path:
    """Write :class:`~handdyn.core.markers.MarkerData` as a ``.c3d`` file (no analog data): ``units`` of
    the file, the ``processor`` layout ("intel", "dec" or "mips"), 32-bit floats or, with ``integer``,
    16-bit integers scaled to the largest coordinate (the format's older, lossy form).  NaN positions are
    written as points not seen (residual -1)."""
    from .atomic import atomic_write

    if processor not in _PROCESSOR_CODE:
        raise ValueError(f"processor must be one of {sorted(_PROCESSOR_CODE)}")
    f = 1.0 / UNITS_TO_M[units]
    xyz = np.asarray(data.xyz, float) * f
    n, M = xyz.shape[:2]
    if M > 255 or n > 65535:
        raise ValueError("this writer keeps to 255 markers and 65535 frames (one POINT:LABELS, 16-bit frames)")
    seen = np.isfinite(xyz).all(axis=-1)
    amax = float(np.nanmax(np.abs(xyz))) if seen.any() else 1.0
    scale = -1.0 if not integer else max(amax, 1e-9) / 32000.0
    i16, u16 = _dtype("i2", processor), _dtype("u2", processor)
    flt = lambda v: _float_bytes(np.atleast_1d(v), processor)
    width = max([len(m) for m in data.names] + [1])
    labels = b"".join(m.encode("ascii").ljust(width) for m in data.names)
    P, A = 1, 2
    recs = [_record("POINT", -P, bytes([0]), processor),
            _param("USED", P, 2, (), np.array([M], i16).tobytes(), processor),
            _param("FRAMES", P, 2, (), np.array([n], u16).tobytes(), processor),
            _param("SCALE", P, 4, (), flt(scale), processor),
            _param("RATE", P, 4, (), flt(data.rate_hz), processor),
            _param("UNITS", P, -1, (len(units),), units.encode("ascii"), processor),
            _param("LABELS", P, -1, (width, M), labels, processor),
            _record("ANALOG", -A, bytes([0]), processor),
            _param("USED", A, 2, (), np.array([0], i16).tobytes(), processor),
            _param("RATE", A, 4, (), flt(data.rate_hz), processor)]
    # DATA_START is known once the section's length is: one more record of fixed size
    body_len = sum(map(len, recs)) + len(_param("DATA_START", P, 2, (), b"\0\0", processor))
    n_blocks = (4 + body_len + 2 + BLOCK - 1) // BLOCK
    data_block = 2 + n_blocks
    recs.insert(1, _param("DATA_START", P, 2, (), np.array([data_block], i16).tobytes(), processor))
    last = bytearray(recs[-1])
    nl = last[0]
    last[2 + nl:4 + nl] = np.array([0], i16).tobytes()       # offset 0: the last record
    recs[-1] = bytes(last)
    section = bytes([1, PARAMETER_KEY, n_blocks, _PROCESSOR_CODE[processor]]) + b"".join(recs)
    section = section.ljust(n_blocks * BLOCK, b"\0")

    header = bytearray(BLOCK)
    header[0], header[1] = 2, PARAMETER_KEY
    for word, v in ((1, M), (2, 0), (3, 1), (4, n), (5, 0), (8, data_block), (9, 0)):
        header[2 * word:2 * word + 2] = np.array([v], u16).tobytes()
    header[12:16] = flt(scale)
    header[20:24] = flt(data.rate_hz)

    frames = np.zeros((n, M, 4))
    frames[..., :3] = np.where(seen[..., None], xyz, 0.0)
    frames[..., 3] = np.where(seen, 0.0, -1.0)
    if integer:
        frames[..., :3] = np.round(frames[..., :3] / scale)
        payload = frames.astype(i16).tobytes()
    else:
        payload = _float_bytes(frames.ravel(), processor)
    payload = payload.ljust(-(-len(payload) // BLOCK) * BLOCK, b"\0")
    return atomic_write(path, bytes(header) + section + payload)
