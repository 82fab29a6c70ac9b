"""Figures drawn by forked child processes while the command computes (issue 22: latency).

A command that writes figures spends a third to a half of its time in matplotlib: importing it (0.2-0.3 s)
and drawing (0.1-0.5 s a figure).  Neither needs the command's computation to start, and neither can use
the second core from the parent (matplotlib holds the GIL).  So a command that will draw calls
:func:`start` first thing, before JAX is imported: it forks a child that imports matplotlib at once
(beside the parent importing JAX) and forks the other ``n - 1`` drawing processes from itself, so that they
start with matplotlib imported; all then wait for jobs.  :meth:`handdyn.core.results.OutputDir.figure`
sends each figure to them (a module-level drawing function and its arguments, pickled), and the folder is
put in place only when every child has written its file into it.

Fork, not spawn: a spawned child would import Python and handdyn again (0.3 s).  The fork happens only
while it is safe: on Linux, before JAX (whose threads a fork does not carry) and outside a worker process;
otherwise :func:`start` does nothing and figures are drawn in the parent as before.  A child writes files
only inside the results folder's temporary directory, and exits with ``os._exit`` (never the parent's
``atexit`` handlers or buffered output).  The jobs travel pickled, the one use of pickle in handdyn
(allowed by ``tests/robustness/test_safety.py`` for this module only): between a process and its own forked
child, over anonymous pipes only they hold, never from a file or from outside the process.  A drawing that
fails is reported with its traceback, which the parent raises as an :class:`~handdyn.errors.InternalError`
(a disk error as an :class:`~handdyn.errors.OutputError`); what a child that dies leaves is drawn by the
parent itself.
"""

from __future__ import annotations

import logging
import os
import pickle
import struct
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable

_HEADER = struct.Struct("<Q")
log = logging.getLogger("handdyn.figures")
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


def _draw(job) -> tuple[str | None, str | None]:
    """Draw and save one job ``(key, path, draw, args, kwargs)``: (None, None), or ("os", the disk's one-line
    answer), or ("error", the traceback).  What a drawing process does, and what the parent does with the
    jobs of one that died."""
    from .core.results import save_figure

    _, path, draw, args, kwargs = job
    try:
        save_figure(resolve(draw)(*args, **kwargs), Path(path))
        return None, None
    except OSError as e:
        return "os", f"{path}: cannot write: {e.strerror}"
    except BaseException:
        return "error", traceback.format_exc()


def _serve(jobs: int, results: int) -> None:
    """A drawing process's loop: draw every job until the parent closes the pipe."""
    while True:
        job = _receive(jobs)
        if job is None:
            return
        _send(results, (job[0], *_draw(job)))


def _child(ends: list[tuple[int, int]]) -> None:
    """The first drawing process: import matplotlib now, then fork the others from itself (they start with
    matplotlib imported: one import of 0.5 s of CPU for any number of drawing processes, instead of one
    each competing with the command), then serve its own pipes.  ``ends``: (job fd, result fd) per process."""
    code = 0
    kids = []
    try:
        from . import plots  # noqa: F401  (matplotlib, Agg backend)

        for k in range(1, len(ends)):
            pid = os.fork()
            if pid == 0:            # a further drawing process: only its own pipes
                kcode = 0
                try:
                    for j, (a, b) in enumerate(ends):
                        if j != k:
                            os.close(a); os.close(b)
                    _serve(*ends[k])
                except BaseException:
                    kcode = 1
                finally:
                    os._exit(kcode)
            kids.append(pid)
        for a, b in ends[1:]:
            os.close(a); os.close(b)
        _serve(*ends[0])
    except BaseException:       # KeyboardInterrupt, a broken pipe: the parent reports a missing figure
        code = 1
    finally:
        for pid in kids:        # reaped here: the command only knows the first process
            try:
                os.waitpid(pid, 0)
            except (ChildProcessError, OSError):
                pass
        os._exit(code)


class FigurePool:
    """Forked drawing processes (see the module docstring); use :func:`start` and :func:`pool`.

    Each figure goes to whichever child is idle (figures differ in cost: the 12-axes torque figure of
    ``fit`` takes about twice the others), through a dispatcher thread of the parent that writes the jobs
    and reads the results, so the command's own thread never waits on a pipe until :meth:`wait`.  The
    command forks one process, which imports matplotlib and forks the others (:func:`_child`); they form
    one process group, which :meth:`close` ends."""

    def __init__(self, n: int):
        pipes = [(os.pipe(), os.pipe()) for _ in range(n)]     # ((job r, job w), (result r, result w))
        pid = os.fork()
        if pid == 0:        # the child: only the drawing processes' ends of the pipes
            os.setpgid(0, 0)
            for (_, jw), (rr, _) in pipes:
                os.close(jw); os.close(rr)
            _child([(jr, rw) for (jr, _), (_, rw) in pipes])
        try:
            os.setpgid(pid, pid)    # also here: whichever of the two runs first makes the group
        except OSError:             # the child made it already (or has exited)
            pass
        self._pid = pid
        self._children: list[tuple[int, int]] = []         # (job fd, result fd) per drawing process
        for (jr, jw), (rr, rw) in pipes:
            os.close(jr); os.close(rw)
            self._children.append((jw, rr))
        self._cond = threading.Condition()
        self._queue: list[tuple[int, str, bytes]] = []     # (key, file name, message) not yet sent
        self._idle = list(range(n))
        self._busy: dict[int, tuple[int, str, bytes]] = {}  # child -> (key, file name, message) it draws
        self._orphans: list[bytes] = []                     # jobs of children that died: drawn in wait()
        self._dead: set[int] = set()
        self._done: list[tuple[str, str | None, str | None]] = []   # (file name, kind, text) not yet waited
        self._open = 0                                      # submitted, not yet done
        self._next = 0
        self._dispatcher: threading.Thread | None = None
        # wakes the dispatcher from its wait on the children's results when a figure is queued: otherwise a
        # figure sent while every busy child draws would wait for one of them to finish, although another
        # child is idle (the two figures of ``forces`` were drawn one after the other)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)

    def submit(self, path: Path, draw: Callable, args: tuple, kwargs: dict) -> None:
        """Queue one figure: ``draw(*args, **kwargs)`` is drawn by a child and saved at ``path``."""
        # pickled now: a snapshot (the caller may change its arrays afterwards)
        with self._cond:
            key = self._next
            self._next += 1
            message = _message((key, str(path), draw, args, kwargs))
            if len(self._dead) == len(self._children):     # none left: drawn by wait()
                self._orphans.append(message)
                return
            self._queue.append((key, path.name, message))
            self._open += 1
            if self._dispatcher is None:
                self._dispatcher = threading.Thread(target=self._dispatch, name="handdyn-figures", daemon=True)
                self._dispatcher.start()
            self._cond.notify_all()
        try:
            os.write(self._wake_w, b"\0")
        except (BlockingIOError, OSError):   # already pending (pipe full), or closed
            pass

    def _dispatch(self) -> None:
        """The dispatcher thread: send queued jobs to idle children, collect their results."""
        import select

        while True:
            with self._cond:
                while self._queue and self._idle:
                    child = self._idle.pop(0)
                    key, name, message = self._queue.pop(0)
                    self._busy[child] = (key, name, message)
                    try:
                        # an idle child is blocked reading its pipe: this write returns as it reads
                        _write_all(self._children[child][0], message)
                    except OSError:
                        pass            # a dead child: its result pipe ends below
                if not self._children:          # closed
                    return
                if not self._busy:
                    self._cond.wait(0.5)
                    continue
                fds = {self._children[c][1]: c for c in self._busy}
            try:
                ready, _, _ = select.select(list(fds) + [self._wake_r], [], [], 0.5)
            except (OSError, ValueError):       # the pool was closed meanwhile
                return
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 4096)
                except OSError:
                    return
            for fd in ready:
                if fd == self._wake_r:
                    continue
                child = fds[fd]
                try:
                    got = _receive(fd)
                except (OSError, ValueError):
                    got = None
                with self._cond:
                    if not self._children:
                        return
                    key, name, message = self._busy.pop(child)
                    if got is None:
                        # the child died (killed, out of memory): its figure is drawn by the parent in
                        # wait(), and so are the queued ones once no child is left
                        log.warning("figure %s: its drawing process ended; drawn in the command's process", name)
                        self._orphans.append(message)
                        self._dead.add(child)
                        if len(self._dead) == len(self._children):
                            self._orphans.extend(m for _, _, m in self._queue)
                            self._open -= len(self._queue)
                            self._queue.clear()
                    else:
                        self._done.append((name, got[1], got[2]))
                        self._idle.append(child)
                    self._open -= 1
                    self._cond.notify_all()

    def wait(self) -> None:
        """Block until every queued figure is written; raise OutputError for a figure the disk refused,
        InternalError for one whose drawing failed."""
        from .errors import InternalError, OutputError

        with self._cond:
            while self._open > 0:
                self._cond.wait()
            done, self._done = self._done, []
            orphans, self._orphans = self._orphans, []
        for message in orphans:         # what a dead child left: drawn here, as without the pool
            job = pickle.loads(message[_HEADER.size:])
            done.append((Path(job[1]).name, *_draw(job)))
        refused = [text for _, kind, text in done if kind == "os"]
        failed = [(name, text) for name, kind, text in done if kind not in (None, "os")]
        if refused:
            raise OutputError(refused[0])
        if failed:
            name, text = failed[0]
            lines = text.strip().splitlines()
            raise InternalError(f"a figure could not be drawn: {name}: {lines[-1]}" +
                                ("" if len(lines) == 1 else "\n" + text))

    def close(self) -> None:
        """End the children and reap them.  Called after :meth:`wait` (or when the command failed), so a
        child can only be idle or drawing a figure nobody waits for: it is terminated rather than waited
        for (one still importing matplotlib would hold up the exit of a command that failed early by 0.3 s)."""
        import signal

        with self._cond:
            children, self._children = self._children, []
            self._cond.notify_all()
        for fd in (self._wake_w, self._wake_r):
            try:
                os.close(fd)
            except OSError:
                pass
        if not children:
            return
        for jw, rr in children:
            for fd in (jw, rr):
                try:
                    os.close(fd)
                except OSError:
                    pass
        # idle drawing processes end at the end of their pipes, and the first reaps the others: a moment for
        # that, then the group is terminated (one still drawing a figure nobody waits for, or still importing)
        deadline = time.monotonic() + 0.02
        while time.monotonic() < deadline:
            try:
                if os.waitpid(self._pid, os.WNOHANG)[0]:
                    return
            except ChildProcessError:
                return
            time.sleep(0.002)
        try:
            os.killpg(self._pid, signal.SIGTERM)     # every drawing process (one group)
        except (ProcessLookupError, PermissionError):
            try:
                os.kill(self._pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        try:
            os.waitpid(self._pid, 0)
        except ChildProcessError:
            pass


def can_fork() -> bool:
    """Whether forking drawing processes is safe here: Linux, JAX not imported yet (a fork copies only the
    calling thread, and JAX's runtime has others), not a worker of :func:`handdyn.parallel.map_tasks`."""
    from .parallel import host_threads

    return sys.platform.startswith("linux") and "jax" not in sys.modules and host_threads() > 1


def start(n: int = 2) -> "FigurePool | None":
    """Fork ``n`` drawing processes for this command, at most one per core (at most
    ``HANDDYN_FIGURE_PROCESSES`` when set; 0 turns them off), when :func:`can_fork`; else None (figures are
    then drawn in the calling process).  Idempotent within a process.

    Only the first imports matplotlib (0.5 s of CPU here, beside the command importing JAX); the others are
    forked from it afterwards and cost nothing until they draw.  Measured on the bundled example (stop 43):
    a second process that imported matplotlib itself competed with the command on 2 cores (``forces`` 2.76 s
    with two such processes, 2.49 s with one); forked from the first, two draw the figures a command sends at
    its end side by side."""
    from .parallel import host_threads

    global _POOL
    n = min(int(n), max(1, host_threads()))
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
    """End the drawing processes (without waiting for queued figures: :meth:`FigurePool.close`)."""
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


def draw_later(path: Path, draw: Callable[..., Any], args: tuple, kwargs: dict) -> bool:
    """Send a figure to the running pool (its arrays as host arrays, :func:`to_host`); False when there is
    none (the caller draws it itself)."""
    if _POOL is None:
        return False
    _POOL.submit(path, draw, to_host(tuple(args)), to_host(dict(kwargs)))
    return True


__all__ = ["FigurePool", "can_fork", "start", "pool", "stop", "resolve", "to_host", "draw_later"]
