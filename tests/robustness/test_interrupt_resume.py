"""Issue 9: a study interrupted by SIGINT keeps its finished trials, and the re-run completes with records
identical to those of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import FAST_LM_TOML, ONE_WINDOW_CLASS_TOML


def _sigint_default():
    # A child inherits an *ignored* SIGINT (a shell's background job, some CI runners and test-runner
    # workers ignore it), and Python then keeps ignoring it: restore the default so Ctrl-C is delivered.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _records(folder):
    out = {}
    for p in sorted((folder / "trials").glob("*.json")):
        rec = json.loads(p.read_text())
        out[p.stem] = rec
    return out


@pytest.mark.slow
def test_sigint_then_resume_equals_uninterrupted(tmp_path, cli):
    from handdyn.core.io import write_trial_csv
    from handdyn.stage1.synthetic import make_synthetic_trials

    data = tmp_path / "data"
    data.mkdir()
    for i, st in enumerate(make_synthetic_trials(2, seed=5, T_range=(1.0, 1.0))):
        write_trial_csv(st.trial.with_(movement="grasp", subject=f"p{i}"), data / f"t{i}.csv")
    # one movement time (one compiled fit for both trials) and few LM iterations: this test is about
    # interruption and resumption, not about the fit's accuracy
    fast = tmp_path / "fast.toml"
    fast.write_text(FAST_LM_TOML + ONE_WINDOW_CLASS_TOML)
    cmd = [sys.executable, "-m", "handdyn.cli", "--quiet", "study", str(data), "--model", str(fast)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    # the uninterrupted reference, in-process (same settings, so the same records)
    from handdyn.commands.study import run_study

    ref = tmp_path / "ref"
    run_study(data, ref, mode="quiet", model_path=fast)

    out = tmp_path / "out"
    proc = subprocess.Popen([*cmd, "-o", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_sigint_default)
    deadline = time.time() + 600
    while time.time() < deadline and len(list((out / "trials").glob("*.json"))) < 1:
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    interrupted = proc.poll() is None
    if interrupted:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    if interrupted:
        assert proc.returncode == 130, err[-2000:]
        assert "Traceback" not in err
        done = _records(out)
        assert len(done) == 1
        assert not (out / "summary.json").exists()
        assert not list(out.glob(".*tmp*")) and not list((out / "trials").glob(".*"))
    # the re-run through the CLI entry point in this process (its traces are made already): what is resumed
    # is the folder the interrupted process left
    r = cli("--quiet", "study", str(data), "--model", str(fast), "-o", str(out))
    assert r.code == 0, r.err[-2000:]
    assert _records(out) == _records(ref)
    assert json.loads((out / "summary.json").read_text())["n_ok"] == 2
