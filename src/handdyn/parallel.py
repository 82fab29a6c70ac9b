"""Running many independent tasks (trials of a study, chunks of a Monte-Carlo run) in-process or on Dask.

``map_tasks(fn, items, ...)`` is the one place where handdyn fans work out:

* default: in-process, in order (Dask's synchronous scheduler semantics, no cluster);
* ``workers=N``: a local ``dask.distributed`` cluster of N single-threaded worker processes on loopback;
* ``scheduler="tcp://host:port"``: an existing Dask cluster.

Results come back in the order of ``items`` whatever the executor, so outputs are identical.  A task that
raises is retried (``retries``, default 1) and then reported by its key in ``TaskFailure`` — never silently
dropped.  Tasks must be picklable top-level functions with picklable arguments (numpy arrays, paths, dicts).
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

log = logging.getLogger("handdyn.parallel")

# set in a worker process of map_tasks (see _guarded): the work there is already one task per core
_IN_WORKER = False

#: the machine's cores, asked once for every caller (os.cpu_count reads /proc or sysfs: ~60 us a call, and
#: Stage II's batches ask at every compiled call)
CORES = os.cpu_count() or 1


def host_threads() -> int:
    """Host threads a compiled batch may be split over (Stage I's units: ``stage1.parameterisation``): the
    machine's cores, or 1 inside a worker process of :func:`map_tasks` (one task per core already)."""
    return 1 if _IN_WORKER else CORES


def in_background(*tasks: Callable[[], Any]) -> list[threading.Thread]:
    """Start each of ``tasks`` (no arguments, result ignored) on its own host thread and return at once (the
    started threads).  For work the caller needs later and XLA does outside the GIL, such as loading compiled
    kernels from the persistent cache (``CachedJit.preload``): it then overlaps the caller's own work.
    Nothing starts where :func:`host_threads` is 1 (one core, or a worker process of :func:`map_tasks`): there
    a second thread would only compete with the work.  A task that raises ends its thread quietly (a preload
    that fails leaves the later call to compile, and to report what is wrong)."""
    if host_threads() <= 1 or not tasks:
        return []

    def guarded(task):
        try:
            task()
        except Exception:   # noqa: BLE001 - see the docstring
            log.debug("background task failed", exc_info=True)

    threads = [threading.Thread(target=guarded, args=(t,), name="handdyn-background") for t in tasks]
    for t in threads:
        t.start()
    return threads


# The host threads of :func:`run_indexed`, started once per process (a Stage II search makes hundreds of
# compiled calls; starting and joining fresh threads for each cost 0.35 ms of the caller's time a call).
_POOL_LOCK = threading.Lock()
_POOL: list = []
_POOL_LOCAL = threading.local()


def _pool(n: int):
    from concurrent.futures import ThreadPoolExecutor

    with _POOL_LOCK:
        # a forked child inherits the pool object but not its threads: it makes its own
        if not _POOL or _POOL[0][1] < n or _POOL[0][2] != os.getpid():
            def mark():
                _POOL_LOCAL.inside = True

            # a pool too small is replaced, not shut down: a caller may still wait on its work
            size = max(n, 4)
            _POOL[:] = [(ThreadPoolExecutor(max_workers=size, thread_name_prefix="handdyn-pool", initializer=mark),
                         size, os.getpid())]
        return _POOL[0][0]


def run_indexed(fn: Callable[[int], Any], n: int, threads: int) -> None:
    """Call ``fn(i)`` for every i in range(n), on up to ``threads`` pooled host threads that take the next
    index as they finish one (so unequal items balance), and return when all are done; the first exception
    raised by an item is raised here.  For items whose work XLA or numpy does outside the GIL (compiled
    calls).  Runs in the caller's thread, in order, with ``threads`` <= 1, a single item, or when called from
    a pool thread itself (a nested wait there could leave no thread to run the inner items)."""
    if threads <= 1 or n <= 1 or getattr(_POOL_LOCAL, "inside", False):
        for i in range(n):
            fn(i)
        return
    k = min(int(threads), n)
    it = iter(range(n))
    lock = threading.Lock()

    def runner():
        while True:
            with lock:
                i = next(it, None)
            if i is None:
                return
            fn(i)

    pool = _pool(k)
    futs = [pool.submit(runner) for _ in range(k)]
    errors = [e for e in (f.exception() for f in futs) if e is not None]     # waits for every runner
    if errors:
        raise errors[0]


@dataclass
class TaskFailure:
    """A task that failed after its retries: ``key`` names it (e.g. the trial), ``error`` says why."""

    key: str
    error: str


def map_tasks(fn: Callable[[Any], Any], items: Sequence[Any], *, keys: Sequence[str] | None = None,
              workers: int | None = None, scheduler: str | None = None, retries: int = 1,
              on_done: Callable[[str, Any], None] | None = None) -> list[Any]:
    """Apply ``fn`` to every item; return results in item order, ``TaskFailure`` where a task failed.

    ``on_done(key, result)`` is called in the caller's process as each task finishes (progress, resumable
    stores).  Errors that are the user's (``HanddynError``) are not retried.
    """
    from .errors import HanddynError

    keys = [str(k) for k in (keys if keys is not None else range(len(items)))]
    if workers is None and scheduler is None:
        out = []
        for k, it in zip(keys, items):
            res: Any = None
            for attempt in range(retries + 1):
                try:
                    res = fn(it)
                    break
                except HanddynError as e:
                    res = TaskFailure(k, str(e))
                    break
                except Exception as e:  # noqa: BLE001 - reported per task, never swallowed
                    log.warning("task %s failed (attempt %d): %s", k, attempt + 1, e)
                    res = TaskFailure(k, f"{type(e).__name__}: {e}")
            if on_done:
                on_done(k, res)
            out.append(res)
        return out
    return _map_dask(fn, items, keys, workers=workers, scheduler=scheduler, retries=retries, on_done=on_done)


def _map_dask(fn, items, keys, *, workers, scheduler, retries, on_done):
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futs = client.map(_guarded, [fn] * len(items), items, key=[f"handdyn-{k}" for k in keys], retries=retries,
                          pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        out: list[Any] = [None] * len(items)
        for fut in as_completed(futs):
            i = index[fut.key]
            try:
                res = fut.result()
            except Exception as e:  # noqa: BLE001 - the task failed after its retries
                res = TaskFailure(keys[i], f"{type(e).__name__}: {e}")
            if isinstance(res, _UserError):
                res = TaskFailure(keys[i], res.message)
            out[i] = res
            if on_done:
                on_done(keys[i], res)
        return out
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@dataclass
class _UserError:
    message: str


def _guarded(fn, item):
    """Run on a worker: user errors come back as values (not retried); other errors raise (Dask retries)."""
    from .errors import HanddynError

    global _IN_WORKER
    _IN_WORKER = True
    try:
        return fn(item)
    except HanddynError as e:
        return _UserError(str(e))


def failures(results: Iterable[Any]) -> list[TaskFailure]:
    return [r for r in results if isinstance(r, TaskFailure)]
