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
