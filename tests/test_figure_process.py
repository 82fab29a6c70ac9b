"""Figures drawn by forked processes (handdyn.figure_process): the same files as drawn in-process, errors
reported, no hang when a drawing process dies.  Each case runs in a fresh interpreter without JAX (the
test process has JAX, and the pool forks only before it)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the drawing processes fork (Linux)")

PRELUDE = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import numpy as np
    from handdyn import figure_process as fp
    from handdyn.core.results import OutputDir
    from handdyn.errors import HanddynError

    def lines(t, y, *, title=""):
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.plot(t, y)
        ax.set_title(title)
        return fig

    def broken(t):
        raise ValueError("no figure today")

    def slow(t, seconds):
        import time
        time.sleep(seconds)
        return lines(t, t)

    out = Path(sys.argv[1])
    t = np.linspace(0, 1, 50)
""")


def run(body: str, tmp_path: Path) -> subprocess.CompletedProcess:
    script = tmp_path / "case.py"
    script.write_text(PRELUDE + textwrap.dedent(body))
    return subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=120)


def test_a_pool_draws_the_files_drawn_in_process(tmp_path):
    r = run("""
        assert fp.start(2) is not None and "jax" not in sys.modules
        with OutputDir(out / "pool") as od:
            od.figure("a.png", lines, t, t**2, title="first")
            od.figure("sub/b.png", "handdyn.plots:angles_and_torques", t, np.zeros((50, 4, 3)),
                      np.zeros((50, 4, 3)), title="zeros")
        fp.stop()
        assert fp.pool() is None
        with OutputDir(out / "here") as od:       # no pool: drawn in this process
            od.figure("a.png", lines, t, t**2, title="first")
            od.figure("sub/b.png", "handdyn.plots:angles_and_torques", t, np.zeros((50, 4, 3)),
                      np.zeros((50, 4, 3)), title="zeros")
        print("ok")
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    for name in ("a.png", "sub/b.png"):
        pool, here = (tmp_path / "pool" / name).read_bytes(), (tmp_path / "here" / name).read_bytes()
        assert len(pool) > 1000 and pool == here, name


def test_figures_go_to_whichever_drawing_process_is_idle(tmp_path):
    """A slow figure holds up only its own process: the next two are drawn by the other meanwhile."""
    r = run("""
        import time
        import handdyn.parallel
        handdyn.parallel.host_threads = lambda: 2    # two processes whatever the cores: the dispatcher is under test
        fp.start(2)
        with OutputDir(out / "res") as od:
            od.figure("slow.png", slow, t, 3.0)
            time.sleep(0.2)
            od.figure("fast1.png", lines, t, t)
            od.figure("fast2.png", lines, t, t)
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 2.5 and not all((od.tmp / f).exists() for f in ("fast1.png", "fast2.png")):
                time.sleep(0.05)
            print("fast drawn", all((od.tmp / f).exists() for f in ("fast1.png", "fast2.png")),
                  "slow drawn", (od.tmp / "slow.png").exists())
        print("all", sorted(p.name for p in (out / "res").iterdir()))
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "fast drawn True slow drawn False" in r.stdout
    assert "all ['fast1.png', 'fast2.png', 'slow.png']" in r.stdout


def test_figures_sent_together_are_drawn_side_by_side(tmp_path):
    """Two figures sent one after the other go to the two drawing processes at once (the dispatcher is
    woken by the second; it used to wait for the first figure's result), and the second process was forked
    from the first after its matplotlib import.  Each figure sleeps 1.5 s: side by side they take 1.5 s,
    one after the other 3 s."""
    r = run("""
        import time
        import handdyn.parallel
        handdyn.parallel.host_threads = lambda: 2
        fp.start(2)
        time.sleep(3.0)                   # both processes ready (the import, then the fork)
        t0 = time.perf_counter()
        with OutputDir(out / "res") as od:
            od.figure("a.png", slow, t, 1.5)
            od.figure("b.png", slow, t, 1.5)
        print("wall %.2f" % (time.perf_counter() - t0))
        print("all", sorted(p.name for p in (out / "res").iterdir()))
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "all ['a.png', 'b.png']" in r.stdout
    wall = float(r.stdout.split("wall ")[1].split()[0])
    assert wall < 2.6, r.stdout


def test_a_failed_drawing_is_an_error_and_no_folder(tmp_path):
    r = run("""
        fp.start(1)
        try:
            with OutputDir(out / "res") as od:
                od.figure("good.png", lines, t, t)
                od.figure("bad.png", broken, t)
        except HanddynError as e:
            print("ERROR", type(e).__name__, str(e).splitlines()[0])
        assert not (out / "res").exists()
        with OutputDir(out / "after") as od:       # the pool still draws
            od.figure("good.png", lines, t, t)
        assert (out / "after" / "good.png").stat().st_size > 1000
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "ERROR InternalError a figure could not be drawn: bad.png: ValueError: no figure today" in r.stdout


def test_what_a_dead_drawing_process_leaves_is_drawn_by_the_command(tmp_path):
    """A drawing process that dies (killed, out of memory) is not waited for: its figure and the ones still
    queued are drawn by the command itself, with a warning, the same files."""
    r = run("""
        pool = fp.start(1)
        pid = pool._pid
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        with OutputDir(out / "res") as od:
            od.figure("a.png", lines, t, t, title="first")
            od.figure("b.png", lines, t, t**2)
        with OutputDir(out / "later") as od:      # after the death is known: drawn here at once
            od.figure("c.png", lines, t, t)
        fp.stop()
        with OutputDir(out / "here") as od:
            od.figure("a.png", lines, t, t, title="first")
        print("ok")
    """, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "its drawing process ended; drawn in the command's process" in r.stderr
    assert (tmp_path / "res" / "b.png").stat().st_size > 1000
    assert (tmp_path / "later" / "c.png").stat().st_size > 1000
    assert (tmp_path / "res" / "a.png").read_bytes() == (tmp_path / "here" / "a.png").read_bytes()


def test_no_fork_once_jax_is_imported(tmp_path):
    r = run("""
        import jax
        assert not fp.can_fork() and fp.start(2) is None
        with OutputDir(out / "res") as od:       # drawn here instead
            od.figure("a.png", lines, t, t)
        assert (out / "res" / "a.png").exists()
    """, tmp_path)
    assert r.returncode == 0, r.stderr


def test_the_cli_draws_in_its_drawing_process(tmp_path):
    """``handdyn inverse`` as a user runs it (a fresh process: the pool forks) writes its figure, the same
    pixels as drawn in-process (here, where JAX is imported and no pool runs)."""
    import numpy as np
    from PIL import Image
    from typer.testing import CliRunner

    from handdyn.cli import app

    example = Path(__file__).resolve().parents[1] / "src" / "handdyn" / "data" / "example_grasp.csv"
    r = subprocess.run([sys.executable, "-m", "handdyn", "inverse", str(example), "-o", str(tmp_path / "cli")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    res = CliRunner().invoke(app, ["inverse", str(example), "-o", str(tmp_path / "here")])
    assert res.exit_code == 0, res.output
    a, b = (np.asarray(Image.open(tmp_path / d / "angles_torques.png")) for d in ("cli", "here"))
    assert a.shape == b.shape and a.shape[0] > 300
    assert np.array_equal(a, b)


def test_the_fit_figures_load_and_draw_without_jax(tmp_path):
    """What ``fit`` sends its drawing processes (``commands.fit.fit_figures``) unpickles and draws in an
    interpreter without JAX: a pickle that named a JAX-importing class (the HandFit) made each drawing
    process import JAX first, a second of the command."""
    import pickle

    import numpy as np

    from handdyn.commands.fit import fit_figures
    from handdyn.core.layout import SEED_LAYOUT
    from handdyn.model import load_hand_model
    from handdyn.stage1.identify import HandFit

    n = 40
    z = np.zeros((n, 4, 3))
    theta = np.linspace(0.0, 1.0, n)[:, None, None] * np.ones((1, 4, 3))
    hf = HandFit(np.linspace(0.0, 0.4, n), theta, theta, z, z, z, z, np.zeros((4, 3)), np.zeros((4, 3)),
                 np.ones((4, 6, 3)), np.zeros(4, int), result_=object())
    groups = load_hand_model(None).chain_groups(0.19, 0.085)
    jobs = fit_figures(hf, groups, SEED_LAYOUT, "t")
    (tmp_path / "jobs.pkl").write_bytes(pickle.dumps(jobs))
    probe = textwrap.dedent(f"""
        import pickle, sys
        from pathlib import Path
        from handdyn.figure_process import resolve
        from handdyn.core.results import save_figure
        jobs = pickle.loads(Path({str(tmp_path / 'jobs.pkl')!r}).read_bytes())
        for name, draw, args, kwargs in jobs:
            save_figure(resolve(draw)(*args, **kwargs), Path({str(tmp_path)!r}) / name)
        print("jax" in sys.modules)
    """)
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
    assert all((tmp_path / name).stat().st_size > 1000 for name, *_ in jobs)


def test_the_figure_modules_and_the_tendon_set_load_without_jax():
    """A drawing process resolves ``handdyn.stage2.figures`` and ``handdyn.stage1.figures`` by name; neither
    they nor the tendon set they name (``stage2.tendons``) import JAX (it would cost each drawing process
    about a second before its first figure)."""
    probe = ("import sys\nimport handdyn.stage2.figures, handdyn.stage1.figures, handdyn.plots\n"
             "from handdyn.stage2.tendons import tendon_names\n"
             "assert tendon_names('little')[8] == 'adq'\nprint('jax' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
