"""Shared fixtures: the project's own example data, a CLI runner, and the optional shared real data."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

import pytest

import handdyn  # noqa: F401  (JAX configuration)

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_data(sub: str) -> Path:
    """Path of a folder of the shared real data, or skip the test with the reason."""
    p = SHARED_DATA / sub
    if not p.is_dir():
        pytest.skip(f"shared real data not available ({p} is absent)")
    return p


class CliResult:
    def __init__(self, code: int, out: str, err: str):
        self.code, self.out, self.err = code, out, err

    def __repr__(self):
        return f"CliResult(code={self.code}, err={self.err!r})"


def run_main(*args) -> int:
    """``handdyn ARGS`` in-process through the real entry point (error handling included); its exit code."""
    from handdyn.cli import main

    argv, sys.argv = sys.argv, ["handdyn", *map(str, args)]
    try:
        main()
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        sys.argv = argv
    return 0


_MODULES_RUN = [0]
RELEASE_EVERY = 3     # test modules between releases: ~15 s of reloads per release in a full run, see below


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """After every RELEASE_EVERY-th test module, drop the process's traces and compiled executables.  A
    pytest-xdist worker lives for the whole suite and would otherwise keep every kernel it ever compiled;
    XLA's CPU backend allocates their code from a bounded section-memory pool and aborts the process when it
    runs out (seen as a worker crash ~10 min into a full run).  The persistent compilation cache serves the
    next module's compiles from disk; releasing after every module cost ~8 % of the run."""
    yield
    _MODULES_RUN[0] += 1
    if _MODULES_RUN[0] % RELEASE_EVERY == 0:
        from handdyn._jitcache import forget_traces

        forget_traces()


@pytest.fixture
def cli(capsys):
    """Run ``handdyn ARGS`` in-process (:func:`run_main`), with its stdout and stderr captured."""

    def run(*args: str) -> CliResult:
        code = run_main(*args)
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run


@pytest.fixture(scope="session")
def example_csv() -> Path:
    from importlib import resources

    return Path(str(resources.files("handdyn").joinpath("data/example_grasp.csv")))


@contextlib.contextmanager
def _file_lock(path: Path):
    """An exclusive lock on ``path`` (POSIX flock); without fcntl (Windows) no lock, so each test process
    then makes its own copy of a shared result."""
    try:
        import fcntl
    except ImportError:
        yield False
        return
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield True
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def run_once(tmp_path_factory, name: str, make):
    """``make(folder)`` once per test run, its (picklable) result shared by every test process.

    Under pytest-xdist the workers' base temporary folders share a parent; the first worker to get there
    computes under a file lock, the others wait for it and read its pickled result.  Without a lock
    (no fcntl) each process computes its own.  Used for the few slow,
    read-only inputs that several test modules need (the demo's results, a generated two-stroke trial)."""
    import pickle
    import shutil

    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    folder, record = root / f"shared-{name}", root / f"shared-{name}.pickle"
    with _file_lock(root / f"shared-{name}.lock") as locked:
        if not locked:
            return make(tmp_path_factory.mktemp(name))
        if record.exists():
            return pickle.loads(record.read_bytes())
        if folder.exists():
            shutil.rmtree(folder)      # left by a process that died while making it
        folder.mkdir()
        value = make(folder)
        record.write_bytes(pickle.dumps(value))
        return value


def _demo(folder: Path):
    import io

    out, err = folder / "demo", io.StringIO()
    with contextlib.redirect_stderr(err):
        code = run_main("demo", "-o", out, "--quiet")
    return code, err.getvalue(), out


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """``handdyn demo -o DIR --quiet`` through the real entry point, once per test run (the demo is one of
    the longest jobs of the suite; the report tests read its folder).  Returns (exit code, stderr, DIR)."""
    return run_once(tmp_path_factory, "demo", _demo)


# ---------------------------------------------------------------- scipy integrators as measuring instruments
def integrate(fun, t_span, y0, *, methods=("DOP853", "LSODA"), **kw):
    """scipy's ``solve_ivp`` by the first of ``methods`` that reports success, or None if none does.

    Tests that measure our dynamics with a scipy integrator must not fail because the integrator does
    (another scipy release may stop where this one did not; issue 25): they retry with a second method
    (LSODA: another family, fast on these smooth problems), and where None comes back they check the
    property without an integrator and count the case against a ceiling."""
    from scipy.integrate import solve_ivp

    for method in methods:
        sol = solve_ivp(fun, t_span, y0, method=method, **kw)
        if sol.success:
            return sol
    return None


def energy_rate_residual(theta, dtheta, p):
    """|dE/dt| of the kinetic energy along the torque-free motion at the states (theta, dtheta), relative to
    the size of its two terms (which cancel; both vanish where only the distal joint moves, so E |dtheta|
    is added to the scale): the energy theorem checked at points, no integrator needed (about 1e-13 here;
    a torque of 1e-6 N m left in the dynamics gives 1e-6)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from handdyn.core.dynamics import forward_dynamics, kinetic_energy

    q, v = jnp.asarray(theta), jnp.asarray(dtheta)
    a = forward_dynamics(q, v, jnp.zeros_like(q), p)
    _, dq = jax.jvp(lambda x: kinetic_energy(x, v, p), (q,), (v,))
    _, dv = jax.jvp(lambda x: kinetic_energy(q, x, p), (v,), (a,))
    dq, dv = np.asarray(dq), np.asarray(dv)
    floor = np.asarray(kinetic_energy(q, v, p)) * np.max(np.abs(np.asarray(v)), axis=-1)
    return np.abs(dq + dv) / np.maximum(np.abs(dq) + np.abs(dv) + floor, 1e-300)


# Few LM iterations and starts, for tests that check plumbing (outputs, resumption, layouts) rather than the
# identification's accuracy, which has tests of its own.
FAST_LM_TOML = """[stage1.lm]
n_starts = 1
iterations = 3
equation_error_candidates = 1
closed_loop_start = false

[stage1.strokes]
n_starts = 1
iterations = 3
"""

# Appended to FAST_LM_TOML where trials of about 1 s are fitted whose digits' windows would pad to two
# lengths (two compiled fits, each traced anew by every process): one padded length for all of them.
ONE_WINDOW_CLASS_TOML = """
[stage1]
pad_frames = 240
"""
