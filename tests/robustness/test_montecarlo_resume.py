"""Issue 9: `handdyn montecarlo` interrupted by SIGINT keeps its finished chunks (checkpoint beside OUT) and
the re-run solves only the rest, with results identical to an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest


def _sigint_default():
    # A child inherits an *ignored* SIGINT (a shell's background job, some CI runners and test-runner
    # workers ignore it), and Python then keeps ignoring it: restore the default so Ctrl-C is delivered.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_montecarlo_sigint_then_resume_equals_uninterrupted(tmp_path, example_csv, cli):
    import xarray as xr

    from handdyn.commands.montecarlo import run_montecarlo_command

    args = dict(samples=24, seed=3, passive="with", chunk=4)
    ref = tmp_path / "ref"
    run_montecarlo_command(example_csv, ref, **args)

    out = tmp_path / "out"
    ckpt = tmp_path / ".out.montecarlo-checkpoint"
    cmd = [sys.executable, "-m", "handdyn.cli", "--quiet", "montecarlo", str(example_csv), "-o", str(out),
           "--samples", "24", "--seed", "3", "--with-passive", "--chunk", "4"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_sigint_default)
    t0 = time.time()
    while time.time() - t0 < 300 and proc.poll() is None:
        if ckpt.is_dir() and len(list(ckpt.glob("chunk-*.h5"))) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, f"finished before it could be interrupted: {proc.communicate()}"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    kept = sorted(ckpt.glob("chunk-*.h5"))
    assert 2 <= len(kept) < 6, kept           # some, not all, of the 6 chunks were finished
    assert not out.exists()                   # no partial results folder

    # the re-run through the CLI entry point in this process (its traces are made already): it resumes from
    # the checkpoint the interrupted process left
    r = cli(*cmd[3:])
    assert r.code == 0, r.err
    assert not ckpt.exists()                  # removed once the results are written
    a, b = xr.open_dataset(out / "forces.nc"), xr.open_dataset(ref / "forces.nc")
    try:
        for name in b.data_vars:
            np.testing.assert_array_equal(a[name].values, b[name].values, err_msg=name)
    finally:
        a.close(), b.close()
    assert (out / "force_statistics.csv").read_bytes() == (ref / "force_statistics.csv").read_bytes()


def test_checkpoint_chunks_are_reused_and_checked(tmp_path):
    """A chunk file of the same run is reused; one of another run (other seed) or a damaged one is not."""
    import handdyn
    from handdyn.analysis import probabilistic as P
    from handdyn.examples import minimum_jerk

    model = handdyn.load_model()
    t = np.linspace(0, 1, 30)
    s = minimum_jerk(t)
    th = np.radians([40.0, 60.0, 30.0]) * s[:, None]
    dth = np.gradient(th, t, axis=0)
    ddth = np.gradient(dth, t, axis=0)
    dist = P.distribution_from_model(model)
    kw = dict(n_samples=6, chunk=3, passive=("with_passive",))
    ck = tmp_path / "ck"
    r1 = P.run_montecarlo(th, dth, ddth, t, model, dist, seed=1, checkpoint=ck, **kw)
    files = sorted(ck.glob("chunk-*.h5"))
    assert len(files) == 2
    calls = []
    orig = P._chunk_forces
    try:
        P._chunk_forces = lambda task: calls.append(1) or orig(task)
        r2 = P.run_montecarlo(th, dth, ddth, t, model, dist, seed=1, checkpoint=ck, **kw)
        assert calls == []                                   # everything came from the checkpoint
        np.testing.assert_array_equal(r1.forces["with_passive"], r2.forces["with_passive"])
        files[1].write_bytes(b"not an hdf5 file")            # damaged: recomputed
        r3 = P.run_montecarlo(th, dth, ddth, t, model, dist, seed=1, checkpoint=ck, **kw)
        assert len(calls) == 1
        np.testing.assert_array_equal(r1.forces["with_passive"], r3.forces["with_passive"])
        r4 = P.run_montecarlo(th, dth, ddth, t, model, dist, seed=2, checkpoint=ck, **kw)   # another run
        assert len(calls) == 3
        assert not np.array_equal(r1.samples.values, r4.samples.values)
    finally:
        P._chunk_forces = orig
