"""Commands that do not simulate do not load what they do not use (issue 22): ``handdyn inverse`` computes
the inverse dynamics, the 3-D view and its files in numpy, so it imports neither JAX (about 1.3 s) nor xarray
and dask (about 1 s, imported by any xarray Dataset), on the seed hand and on the whole-hand model (the
generic serial-chain dynamics)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import handdyn

DATA = Path(handdyn.__file__).resolve().parent / "data"

PROBE = """
import json, sys
from handdyn.cli import main
sys.argv = ["handdyn", *sys.argv[1:]]
try:
    main()
except SystemExit as e:
    if e.code:
        raise
print(json.dumps({m: m in sys.modules for m in ("jax", "xarray", "dask", "scipy.signal", "matplotlib")}))
"""


@pytest.mark.parametrize("example, model, figure", [("example_grasp.csv", None, True),
                                                    ("example_whole_hand.csv", "whole-hand", True),
                                                    ("example_grasp.csv", None, False)])
def test_inverse_imports_neither_jax_nor_xarray(tmp_path, example, model, figure):
    """... and not matplotlib either: with --no-figure nothing draws, and with the figure its drawing process
    (handdyn.figure_process, forked at the start) imports matplotlib and draws it, beside the computation."""
    args = ["inverse", str(DATA / example), "-o", str(tmp_path / "out"), "-q"]
    if model:
        args += ["--model", model]
    if not figure:
        args.append("--no-figure")
    p = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    loaded = json.loads(p.stdout.strip().splitlines()[-1])
    assert loaded == {"jax": False, "xarray": False, "dask": False, "scipy.signal": False, "matplotlib": False}, loaded
    for f in ("torques.csv", "angles.csv", "kinematics.nc", "summary.json", "hand3d.json"):
        assert (tmp_path / "out" / f).is_file(), f
    assert (tmp_path / "out" / "angles_torques.png").is_file() == figure
    xr = pytest.importorskip("xarray")
    with xr.open_dataset(tmp_path / "out" / "kinematics.nc", engine="h5netcdf") as ds:
        assert ds["tau"].dims == ("time", "digit", "joint") and ds["tau"].attrs["units"] == "N m"
        assert ds["time"].attrs["units"] == "s" and ds["digit"].size == (5 if model else 4)


@pytest.mark.parametrize("command", ["forces", "fit"])
def test_no_figure_writes_the_same_results_without_pngs(cli, tmp_path, example_csv, command):
    """--no-figure (issue 22: the figures are about a second of fit and forces) leaves the figures out and
    changes no result file."""
    import pandas as pd

    with_fig, without = tmp_path / "a", tmp_path / "b"
    assert cli("-q", command, str(example_csv), "-o", str(with_fig)).code == 0
    assert cli("-q", command, str(example_csv), "-o", str(without), "--no-figure").code == 0
    pngs = sorted(p.name for p in with_fig.glob("*.png"))
    assert pngs and not list(without.glob("*.png"))
    assert sorted(p.name for p in without.iterdir()) == sorted(p.name for p in with_fig.iterdir() if p.suffix != ".png")
    for csv in with_fig.glob("*.csv"):
        pd.testing.assert_frame_equal(pd.read_csv(csv), pd.read_csv(without / csv.name))


@pytest.mark.parametrize("args, code", [(["forces", "/no/such/trial.csv", "-o", "OUT"], 2),
                                        (["forces", "--no-such-option"], 2), (["--help"], 0)])
def test_a_command_with_jax_loaded_ends_with_its_code_and_its_output(tmp_path, args, code):
    """``cli.main`` ends a process that loaded JAX without the runtime's teardown (0.3 s): the exit status,
    the error line and buffered standard output all survive that (stdout a pipe, so block-buffered)."""
    args = [a.replace("OUT", str(tmp_path / "out")) for a in args]
    probe = ("import sys, jax; sys.argv = ['handdyn', *sys.argv[1:]]\n"
             "from handdyn.cli import main\nprint('before'); main()\n")
    p = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == code, (p.returncode, p.stderr)
    assert p.stdout.startswith("before")
    if code == 0:
        assert "forces" in p.stdout and p.stdout.rstrip().endswith("╯")      # the whole help, flushed
    else:
        assert p.stderr.strip(), "an error line"


@pytest.mark.parametrize("case", ["missing", "no-hand-length", "bad-option"])
def test_fit_refuses_bad_input_before_loading_jax(tmp_path, case):
    """``handdyn fit`` checks its options and reads its trial before it loads JAX (about 1 s here): a bad
    input is a one-line error, exit 2, at the cost of reading it."""
    bad = tmp_path / "bad.csv"
    bad.write_text("time,index_mcp\n0,1\n")
    args = {"missing": ["fit", str(tmp_path / "nope.csv"), "-o", str(tmp_path / "o")],
            "no-hand-length": ["fit", str(bad), "-o", str(tmp_path / "o")],
            "bad-option": ["fit", str(DATA / "example_grasp.csv"), "-o", str(tmp_path / "o"), "--cut", "sometimes"]}[case]
    probe = ("import json, sys\nfrom handdyn.cli import main\nsys.argv = ['handdyn', *sys.argv[1:]]\n"
             "try:\n    main()\nexcept SystemExit as e:\n    print(json.dumps([e.code, 'jax' in sys.modules]))\n")
    p = subprocess.run([sys.executable, "-c", probe, *args], capture_output=True, text=True, timeout=300)
    code, jax_loaded = json.loads(p.stdout.strip().splitlines()[-1])
    assert code == 2 and not jax_loaded, (code, jax_loaded, p.stderr)
    assert len(p.stderr.strip().splitlines()) == 1 and p.stderr.startswith("handdyn: error:"), p.stderr
    assert not (tmp_path / "o").exists()
