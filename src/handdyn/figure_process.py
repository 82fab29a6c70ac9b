"""Figures drawn by forked child processes while the command computes (issue 22: latency).

A command that writes figures spends a third to a half of its time in matplotlib: importing it (0.2-0.3 s)
and drawing (0.1-0.5 s a figure).  Neither needs the command's computation to start, and neither can use
the second core from the parent (matplotlib holds the GIL).  So a command that will draw calls
:func:`start` first thing, before JAX is imported: it forks ``n`` children that import matplotlib at once
(beside the parent importing JAX), then wait for jobs.  :meth:`handdyn.core.results.OutputDir.figure`
sends each figure to them (a module-level drawing function and its arguments, pickled), and the folder is
put in place only when every child has written its file into it.

Fork, not spawn: a spawned child would import Python and handdyn again (0.3 s).  The fork happens only
while it is safe: on Linux, before JAX (whose threads a fork does not carry) and outside a worker process;
otherwise :func:`start` does nothing and figures are drawn in the parent as before.  A child writes files
only inside the results folder's temporary directory, and exits with ``os._exit`` (never the parent's
``atexit`` handlers or buffered output).  A child that fails reports its traceback, which the parent raises
as an :class:`~handdyn.errors.InternalError`; a child that dies is reported the same way.
"""

from __future__ import annotations

import os
import pickle
import struct
import sys
import threading
import traceback
from pathlib import Path
from typing import Any, Callable

_HEADER = struct.Struct("<Q")
_POOL: "FigurePool | None" = None


def _message(obj) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(data)) + data


def _write_all(fd: int, message: bytes) -> None:
    view = memoryview(message)
    while view:
        view = view[os.write(fd, view):]


def _send(fd: int, obj) -> None:
    _write_all(fd, _message(obj))


def _write_quietly(fd: int, message: bytes) -> None:
    """:func:`_write_all` from a writer thread: a child that died is reported by :meth:`FigurePool.wait`
    (its result pipe ends), not by a traceback of this thread."""
    try:
        _write_all(fd, message)
    except OSError:
        pass


def _read_exact(fd: int, n: int) -> bytes | None:
    parts, got = [], 0
    while got < n:
        b = os.read(fd, min(n - got, 1 << 20))
        if not b:
            return None
        parts.append(b)
        got += len(b)
    return b"".join(parts)


def _receive(fd: int):
    head = _read_exact(fd, _HEADER.size)
    if head is None:
        return None
    body = _read_exact(fd, _HEADER.unpack(head)[0])
    return None if body is None else pickle.loads(body)


def _child(jobs: int, results: int) -> None:
    """The child's loop: import matplotlib now, then draw every job until the parent closes the pipe."""
    code = 0
    try:
        from . import plots  # noqa: F401  (matplotlib, Agg backend)
        from .core.results import save_figure

        while True:
            job = _receive(jobs)
            if job is None:
                break
            key, path, draw, args, kwargs, save_kw = job
            try:
                save_figure(resolve(draw)(*args, **kwargs), Path(path), **save_kw)
                _send(results, (key, None, None))
            except OSError as e:        # the disk's answer, for the parent's one-line OutputError
                _send(results, (key, "os", f"{path}: cannot write: {e.strerror}"))
            except BaseException:
                _send(results, (key, "error", traceback.format_exc()))
    except BaseException:       # KeyboardInterrupt, a broken pipe: the parent reports a missing figure
        code = 1
    finally:
        os._exit(code)


class FigurePool:
    """Forked drawing processes (see the module docstring); use :func:`start` and :func:`pool`."""

    def __init__(self, n: int):
        self._children: list[tuple[int, int, int]] = []    # (pid, job fd, result fd)
        self._pending: dict[int, tuple[int, str]] = {}     # key -> (child, file name)
        self._next = 0
        self._lock = threading.Lock()
        self._writers: list[threading.Thread] = []
        for _ in range(n):
            jr, jw = os.pipe()
            rr, rw = os.pipe()
            pid = os.fork()
            if pid == 0:        # the child: only its ends of the pipes
                os.close(jw); os.close(rr)
                for _, a, b in self._children:
                    os.close(a); os.close(b)
                _child(jr, rw)
            os.close(jr); os.close(rw)
            self._children.append((pid, jw, rr))

    def submit(self, path: Path, draw: Callable, args: tuple, kwargs: dict, save_kw: dict) -> None:
        """Queue one figure: ``draw(*args, **kwargs)`` is drawn by a child and saved at ``path``."""
        with self._lock:
            key = self._next
            self._next += 1
            child = key % len(self._children)
            self._pending[key] = (child, str(path.name))
        # pickled now (a snapshot: the caller may change its arrays afterwards), written from a thread: a
        # child busy drawing reads its next job only afterwards, and a large job must not hold the parent
        # up meanwhile
        message = _message((key, str(path), draw, args, kwargs, save_kw))
        t = threading.Thread(target=_write_quietly, args=(self._children[child][1], message), daemon=True)
        t.start()
        self._writers.append(t)

    def wait(self) -> None:
        """Block until every queued figure is written; raise OutputError for a figure the disk refused,
        InternalError for one whose drawing failed."""
        from .errors import InternalError, OutputError

        for t in self._writers:
            t.join()
        self._writers.clear()
        errors, refused = [], []
        while self._pending:
            key = next(iter(self._pending))
            child, name = self._pending[key]
            got = _receive(self._children[child][2])
            if got is None:
                errors.append(f"{name}: the drawing process ended without writing it")
                self._pending = {k: v for k, v in self._pending.items() if v[0] != child}
                continue
            done, kind, text = got
            child_name = self._pending.pop(done, (child, name))[1]
            if kind == "os":
                refused.append(text)
            elif kind is not None:
                errors.append(f"{child_name}: {text.strip().splitlines()[-1]}\n{text}")
        if refused:
            raise OutputError(refused[0])
        if errors:
            raise InternalError("a figure could not be drawn: " + errors[0])

    def close(self) -> None:
        """Close the children's job pipes (they exit) and reap them."""
        for pid, jw, rr in self._children:
            for fd in (jw, rr):
                try:
                    os.close(fd)
                except OSError:
                    pass
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
        self._children.clear()


def can_fork() -> bool:
    """Whether forking drawing processes is safe here: Linux, JAX not imported yet (a fork copies only the
    calling thread, and JAX's runtime has others), not a worker of :func:`handdyn.parallel.map_tasks`."""
    from .parallel import host_threads

    return sys.platform.startswith("linux") and "jax" not in sys.modules and host_threads() > 1


def start(n: int = 2) -> "FigurePool | None":
    """Fork ``n`` drawing processes for this command (at most ``HANDDYN_FIGURE_PROCESSES`` when set; 0 turns
    them off), when :func:`can_fork`; else None (figures are then drawn in the calling process).
    Idempotent within a process."""
    global _POOL
    cap = os.environ.get("HANDDYN_FIGURE_PROCESSES", "").strip()
    if cap.isdigit():
        n = min(n, int(cap))
    if _POOL is None and n > 0 and can_fork():
        import atexit

        _POOL = FigurePool(n)
        atexit.register(stop)
    return _POOL


def pool() -> "FigurePool | None":
    """The running pool, or None."""
    return _POOL


def stop() -> None:
    """End the drawing processes (without waiting for queued figures)."""
    global _POOL
    if _POOL is not None:
        p, _POOL = _POOL, None
        p.close()


def resolve(draw: "str | Callable[..., Any]") -> Callable[..., Any]:
    """A drawing function given as itself or as ``"module:function"`` (a name keeps the caller from
    importing the module, and so matplotlib, when a drawing process draws it)."""
    if callable(draw):
        return draw
    import importlib

    module, _, name = str(draw).partition(":")
    return getattr(importlib.import_module(module), name)


def to_host(tree):
    """``tree`` with its JAX arrays as numpy arrays (the drawing processes never import JAX; pytrees:
    tuples, lists, dicts, NamedTuples)."""
    if "jax" not in sys.modules:
        return tree
    import jax
    import numpy as np

    return jax.tree_util.tree_map(lambda a: np.asarray(a) if isinstance(a, jax.Array) else a, tree)


def draw_later(path: Path, draw: Callable[..., Any], args: tuple, kwargs: dict, save_kw: dict) -> bool:
    """Send a figure to the running pool (its arrays as host arrays, :func:`to_host`); False when there is
    none (the caller draws it itself)."""
    if _POOL is None:
        return False
    _POOL.submit(path, draw, to_host(tuple(args)), to_host(dict(kwargs)), save_kw)
    return True


__all__ = ["FigurePool", "can_fork", "start", "pool", "stop", "resolve", "to_host", "draw_later"]
