"""Results folders: written atomically, never over an existing folder without ``force``, never with NaN.

``OutputDir`` writes everything into a hidden temporary sibling folder and renames it into place only when
the whole job succeeded, so an interrupted or failed run leaves no partial results folder behind.

An absent value (a failed frame, a missing fit) is an empty CSV cell (:func:`blank_missing`), a JSON null,
or the declared netCDF ``_FillValue`` (:data:`NETCDF_FILL_VALUE`); a writer handed a NaN its caller did not
declare raises :class:`~handdyn.errors.InternalError` (a bug, exit code 1), never a user-input error.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InternalError, OutputError

# netCDF ``_FillValue`` of every float variable that can hold absent values (failed frames): far outside any
# angle (rad), torque (N m) or force (N) handdyn writes, and exactly representable.
NETCDF_FILL_VALUE = -9999.0


def jsonable(obj: Any) -> Any:
    """Strict-JSON form: NaN/inf -> None, numpy scalars/arrays -> Python, recursively."""
    if isinstance(obj, dict) or (hasattr(obj, "items") and hasattr(obj, "keys")):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        if not math.isfinite(v):
            return None  # JSON has no NaN: an absent value is written as null, never as NaN
        return v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "_asdict"):
        return jsonable(obj._asdict())
    return obj


def provenance(**extra) -> dict:
    """Software versions and time stamp recorded in every summary.json.  The versions of scipy and JAX come
    from their installed metadata, so that a command that does not use JAX does not import it to say so."""
    from importlib.metadata import version

    from .. import __version__

    return {"handdyn_version": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": version("scipy"), "jax": version("jax"),
            "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **extra}


def blank_missing(df):
    """A copy of the DataFrame ``df`` whose NaN cells (a failed frame, a missing fit) are empty strings, the
    form :meth:`OutputDir.write_csv` accepts for absent values (it refuses NaN)."""
    out = df.copy()
    for c in out.columns:
        if out[c].isna().any():
            out[c] = out[c].astype(object).where(out[c].notna(), "")
    return out


def write_file(path: str | Path, content, *, force: bool = False, make_parents: bool = True) -> Path:
    """Write one output file of a command atomically (:func:`handdyn.core.atomic.atomic_write`): an existing
    file is replaced only with ``force``, and a failed write is an OutputError naming the file."""
    from .atomic import atomic_write

    p = Path(path)
    if p.exists() and not force:
        raise OutputError(f"{p}: exists; use --force to replace it")
    try:
        return atomic_write(p, content, make_parents=make_parents)
    except OSError as e:
        raise OutputError(f"{p}: cannot write: {e.strerror}") from None


def check_output(path: str | Path, force: bool = False) -> None:
    """Fail before the work, not after it: ``path`` exists and ``force`` is not given, or it cannot be a
    folder (a regular file stands at it or at one of its parents)."""
    p = Path(path)
    if p.exists() and not force:
        raise OutputError(f"{p}: exists; use --force to replace it")
    if p.exists() and not p.is_dir():
        raise OutputError(f"{p}: exists and is not a folder")
    for parent in p.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{p}: cannot create the results folder: {parent} is a file")
            break


def save_figure(fig, path: str | Path, *, tight: bool | None = None, **kw) -> None:
    """Write a matplotlib figure to ``path`` and close it: PNG at 120 dpi unless ``dpi`` is given, zlib level 1.
    ``tight``: crop to the drawn content (``bbox_inches="tight"``, one extra drawing of the figure); None
    (default): only when the figure has neither a layout engine nor the fixed margins of
    :func:`handdyn.plots.fixed_margins`.  The one way every command (and its drawing processes,
    :mod:`handdyn.figure_process`) writes a figure."""
    import matplotlib.pyplot as plt

    from ..plots import has_fixed_margins

    if tight is None:
        tight = fig.get_layout_engine() is None and not has_fixed_margins(fig)
    extra = {"bbox_inches": "tight"} if tight else {}
    # zlib level 1 for PNGs: the encoder's default (6) took 85 ms of the 0.2 s save of the 8-axes
    # inverse figure, level 1 30 ms, for a file 23 % larger (lossless either way)
    if str(path).lower().endswith(".png"):
        kw.setdefault("pil_kwargs", {"compress_level": 1})
    try:
        fig.savefig(path, dpi=kw.pop("dpi", 120), **extra, **kw)
    finally:
        plt.close(fig)


class OutputDir:
    """Atomic results folder.

    >>> with OutputDir("out", force=False) as out:       # doctest: +SKIP
    ...     out.write_csv("torques.csv", df)
    """

    def __init__(self, path: str | Path, force: bool = False):
        self.final = Path(path)
        self.force = force
        self.tmp: Path | None = None
        self._figures = 0       # figures sent to the drawing processes, not yet waited for

    def __enter__(self) -> "OutputDir":
        if self.final.exists() and not self.force:
            raise OutputError(f"{self.final}: exists; use --force to replace it")
        if self.final.exists() and not self.final.is_dir():
            raise OutputError(f"{self.final}: exists and is not a folder")
        parent = self.final.resolve().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.final.name}.partial-", dir=parent))
        except OSError as e:
            raise OutputError(f"{self.final}: cannot create the results folder: {e.strerror}") from None
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.tmp is not None
        try:
            self.wait_figures()     # the drawing processes finish with the folder before it is moved or goes
        except BaseException:
            if exc_type is None:
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        old = None
        try:
            if self.final.exists():
                old = self.final.with_name(f".{self.final.name}.old-{os.getpid()}")
                os.replace(self.final, old)
                os.replace(self.tmp, self.final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(self.tmp, self.final)
        except OSError as e:
            shutil.rmtree(self.tmp, ignore_errors=True)
            if old is not None and old.exists() and not self.final.exists():
                os.replace(old, self.final)  # the new results could not be put in place: keep the previous ones
            raise OutputError(f"{self.final}: cannot write results: {e.strerror}") from None
        return False

    def path(self, name: str) -> Path:
        """Path of a file inside the (temporary) folder; ``name`` may not escape it."""
        assert self.tmp is not None, "use OutputDir as a context manager"
        p = (self.tmp / name).resolve()
        if self.tmp.resolve() not in p.parents:
            raise OutputError(f"{name}: refusing to write outside the results folder")
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def _guard(self, name: str, fn):
        try:
            fn(self.path(name))
        except OSError as e:
            raise OutputError(f"{self.final / name}: cannot write: {e.strerror}") from None

    def write_csv(self, name: str, df) -> None:
        """Write a DataFrame; refuses NaN/inf in numeric columns (an output never carries a silent NaN:
        absent values must be blanked by the caller, :func:`blank_missing`)."""
        num = df.select_dtypes(include=[np.number])
        if num.size and not np.isfinite(num.to_numpy(dtype=float)).all():
            bad = num.columns[~np.isfinite(num.to_numpy(dtype=float)).all(axis=0)][0]
            raise InternalError(f"{name}: column '{bad}' has non-finite values; refusing to write them")
        self._guard(name, lambda p: df.to_csv(p, index=False, float_format="%.10g"))

    def write_json(self, name: str, obj: Any) -> None:
        self._guard(name, lambda p: p.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n",
                                                 encoding="utf-8"))

    def write_text(self, name: str, text: str) -> None:
        self._guard(name, lambda p: p.write_text(text, encoding="utf-8"))

    def savefig(self, name: str, fig, *, tight: bool | None = None, **kw) -> None:
        """Write a matplotlib figure (:func:`save_figure`: PNG at 120 dpi unless ``dpi`` is given) and close
        it."""
        self._guard(name, lambda p: save_figure(fig, p, tight=tight, **kw))

    def figure(self, name: str, draw, *args, **kwargs) -> None:
        """Write the figure ``draw(*args, **kwargs)`` (``draw`` a module-level function returning a matplotlib
        figure, or its ``"module:function"`` name; its arguments picklable) as ``name``, saved as
        :meth:`savefig` does: drawn by the command's drawing processes when they run
        (:mod:`handdyn.figure_process`; the folder is put in place once they have written it), else here
        and now."""
        from ..figure_process import draw_later, resolve

        if draw_later(self.path(name), draw, args, kwargs):
            self._figures += 1
        else:
            self.savefig(name, resolve(draw)(*args, **kwargs))

    def wait_figures(self) -> None:
        """Block until the figures sent to the drawing processes are written (raises if one failed)."""
        if self._figures:
            from ..figure_process import pool

            self._figures = 0
            p = pool()
            if p is not None:
                p.wait()

    def write_netcdf(self, name: str, data, fill_value: float | None = None) -> None:
        """Write a :class:`~handdyn.core.netcdf.LabelledData` as netCDF-4 (:func:`handdyn.core.netcdf.write_netcdf`,
        readable by ``xarray.open_dataset``).  Absent values must be NaN in memory; they are stored as the
        netCDF ``_FillValue`` (``fill_value``, normally :data:`NETCDF_FILL_VALUE`), so readers see them
        masked, not as numbers.  Infinite values, or NaN without a declared fill value, are a caller's bug."""
        from .netcdf import write_netcdf

        def write(p):
            try:
                write_netcdf(p, data, fill_value)
            except ValueError as e:
                raise InternalError(f"{name}: {e}") from None

        self._guard(name, write)
