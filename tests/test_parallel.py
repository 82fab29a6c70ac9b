"""Issue 8/9: tasks give identical results in-process and on a real dask.distributed LocalCluster, and a
failing task is reported by its key, never dropped."""

from __future__ import annotations

import numpy as np
import pytest

from handdyn.parallel import TaskFailure, failures, map_tasks


def _inverse_peak(path):
    """A real unit of work: inverse dynamics of a trial file, peak torque per joint (N m)."""
    import handdyn
    from handdyn.core.inverse import trial_inverse_dynamics
    from handdyn.core.io import read_trial

    res = trial_inverse_dynamics(read_trial(path), handdyn.load_model())
    return np.nanmax(np.abs(res.tau), axis=0)


def _fails_on_two(x):
    if x == 2:
        raise RuntimeError("injected fault")
    return x * 10


def test_in_process_failure_is_reported():
    res = map_tasks(_fails_on_two, [1, 2, 3], keys=["a", "b", "c"])
    assert res[0] == 10 and res[2] == 30
    assert failures(res) == [TaskFailure("b", "RuntimeError: injected fault")]


def test_user_errors_are_not_retried_and_are_reported(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,index_mcp\n0,1\n")
    res = map_tasks(_inverse_peak, [bad], keys=["bad"])
    assert isinstance(res[0], TaskFailure) and "bad.csv" in res[0].error


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_results(tmp_path, example_csv):
    pytest.importorskip("distributed")
    import shutil

    files = []
    for i in range(3):
        p = tmp_path / f"t{i}.csv"
        shutil.copyfile(example_csv, p)
        shutil.copyfile(example_csv.with_suffix(".json"), p.with_suffix(".json"))
        files.append(p)
    bad = tmp_path / "broken.csv"
    bad.write_text("time,index_mcp\n0,abc\n")
    items = [*files, bad]
    keys = [p.name for p in items]
    local = map_tasks(_inverse_peak, items, keys=keys)
    seen = []
    dist = map_tasks(_inverse_peak, items, keys=keys, workers=2, on_done=lambda k, r: seen.append(k))
    assert sorted(seen) == sorted(keys)
    for a, b in zip(local[:3], dist[:3]):
        np.testing.assert_array_equal(a, b)  # bit-identical
    assert isinstance(dist[3], TaskFailure) and "broken.csv" in dist[3].error
    assert isinstance(local[3], TaskFailure)


@pytest.mark.slow
def test_montecarlo_on_dask_equals_in_process():
    """Issue 8: the Monte-Carlo engine gives identical numbers in-process and on a 2-worker LocalCluster."""
    pytest.importorskip("distributed")
    import handdyn
    from handdyn.analysis.probabilistic import distribution_from_model, run_montecarlo

    model = handdyn.load_model()
    t = np.arange(0, 0.25, 1 / 120)
    u = np.clip(t / 0.25, 0, 1)
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    th = np.radians(np.stack([30 + 40 * s, 20 + 40 * s, 5 + 15 * s], -1))
    dth = np.gradient(th, t, axis=0)
    ddth = np.gradient(dth, t, axis=0)
    dist = distribution_from_model(model, digit="index", hand_length_mm=185.0)
    kw = dict(n_samples=8, seed=3, passive=("with_passive",), chunk=4)
    a = run_montecarlo(th, dth, ddth, t, model, dist, **kw)
    b = run_montecarlo(th, dth, ddth, t, model, dist, workers=2, **kw)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_array_equal(a.status["with_passive"], b.status["with_passive"])
    np.testing.assert_array_equal(a.forces["with_passive"], b.forces["with_passive"])


def test_run_indexed_runs_every_item_once_and_reports_the_first_error():
    """The pooled host threads of Stage II's batches: every index exactly once, on several threads; an item's
    exception reaches the caller after every runner has stopped; a call from a pool thread runs inline."""
    import threading

    from handdyn.parallel import run_indexed

    seen, names, lock = [], set(), threading.Lock()

    def item(i):
        with lock:
            seen.append(i)
            names.add(threading.current_thread().name)

    run_indexed(item, 50, 3)
    assert sorted(seen) == list(range(50))
    assert names and all(n.startswith("handdyn-pool") for n in names)     # the pool's threads, not the caller's
    seen.clear()
    names.clear()
    run_indexed(item, 5, 1)
    assert seen == list(range(5)) and names == {threading.current_thread().name}   # one thread: the caller's

    def bad(i):
        if i == 7:
            raise ValueError("item 7")

    with pytest.raises(ValueError, match="item 7"):
        run_indexed(bad, 20, 3)

    inner = []

    def outer(i):
        run_indexed(lambda j: inner.append((i, j)), 4, 3)     # nested: inline, no deadlock

    run_indexed(outer, 6, 3)
    assert sorted(inner) == [(i, j) for i in range(6) for j in range(4)]


def test_chunk_ranges_cover_the_batch_and_split_only_where_padding_shrinks(monkeypatch):
    """Stage II's calls: consecutive ranges covering every problem once; a one-chunk batch is split over the
    cores (at most ``threads``) only when each part pads to a smaller size and no floor applies.  The
    machine's core count is pinned (2, 1, then 4), so the expectations hold on any machine."""
    from handdyn.stage2 import batch

    def check(B, chunk, floor, threads):
        r = batch.chunk_ranges(B, chunk, floor, threads)
        assert r[0][0] == 0 and r[-1][1] == B and all(a[1] == b[0] for a, b in zip(r, r[1:]))
        return r

    monkeypatch.setattr(batch, "host_threads", lambda: 2)
    assert check(3000, 1024, 0, 3) == [(0, 1024), (1024, 2048), (2048, 3000)]
    assert check(756, 1024, 1024, 3) == [(0, 756)]               # a floor pads the parts back: no split
    assert check(756, 1024, 0, 1) == [(0, 756)]                  # one thread: no split
    assert check(200, 1024, 0, 3) == [(0, 200)]                  # parts below SPLIT_MIN
    assert check(600, 1024, 0, 3) == [(0, 300), (300, 600)]
    assert check(1000, 1024, 0, 3) == [(0, 500), (500, 1000)]
    assert check(520, 1024, 0, 3) == [(0, 260), (260, 520)]
    assert check(1024, 1024, 0, 3) == [(0, 512), (512, 1024)]
    assert check(0, 1024, 0, 3) == [(0, 0)]
    monkeypatch.setattr(batch, "host_threads", lambda: 1)         # one core (or a worker process): no split
    for B in (600, 1000, 1024):
        assert check(B, 1024, 0, 3) == [(0, B)]
    monkeypatch.setattr(batch, "host_threads", lambda: 4)         # more cores than threads: threads parts
    assert check(1000, 1024, 0, 3) == [(0, 334), (334, 668), (668, 1000)]
    assert check(600, 1024, 0, 3) == [(0, 200), (200, 400), (400, 600)]


@pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="no os.fork on this platform")
def test_run_indexed_works_in_a_forked_child():
    """A forked child inherits the pool object but not its threads; it must start its own (not wait forever
    on threads that do not exist there)."""
    import os
    import time
    import warnings

    from handdyn.parallel import run_indexed

    run_indexed(lambda i: time.sleep(0.05), 8, 4)   # the parent's pool exists, four threads idle in it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")         # JAX warns that forking a multithreaded process may deadlock
        pid = os.fork()
    if pid == 0:                                # the child: exit 0 only if every item ran
        done = []
        try:
            run_indexed(done.append, 6, 2)      # fewer runners than idle (inherited, dead) threads
        finally:
            os._exit(0 if sorted(done) == list(range(6)) else 1)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        got, status = os.waitpid(pid, os.WNOHANG)
        if got:
            assert os.waitstatus_to_exitcode(status) == 0
            return
        time.sleep(0.05)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    pytest.fail("run_indexed in a forked child did not finish within 30 s")
