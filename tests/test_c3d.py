"""Issue 21, item 3: ``.c3d`` marker files in (``handdyn.core.c3d``).

The reader is checked against ezc3d (a maintained C3D library, test-only peer) both ways: ezc3d reads the
files our writer makes in each processor layout it supports (Intel, DEC; 32-bit float and 16-bit integer
data) to the same points and the same occlusions, and we read a file ezc3d writes.  ``handdyn angles``
gives the same trial from a ``.c3d`` as from the ``.trc`` of the same markers; bad files are one-line
errors that name the file (and the frame of truncated data).
"""

from __future__ import annotations

import numpy as np
import pytest

from handdyn.core.c3d import read_c3d, write_c3d
from handdyn.core.markers import MarkerData, read_markers, read_trc, write_trc
from handdyn.errors import InputError


def _markers(n=50, M=5, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(size=(n, M, 3)) * 0.05 + np.array([0.3, 0.1, 0.9])
    xyz[3, 1] = np.nan
    xyz[10:13, 4] = np.nan
    return MarkerData(np.arange(n) / 120.0, tuple(f"M{k}" for k in range(M)), xyz, 120.0)


@pytest.mark.parametrize("processor", ["intel", "dec", "mips"])
@pytest.mark.parametrize("integer", [False, True])
def test_round_trip_in_every_layout(tmp_path, processor, integer):
    md = _markers()
    p = write_c3d(tmp_path / "m.c3d", md, processor=processor, integer=integer)
    back = read_markers(p)
    assert back.names == md.names and back.rate_hz == 120.0
    np.testing.assert_allclose(back.time, md.time, atol=1e-12)
    assert np.array_equal(np.isnan(back.xyz), np.isnan(md.xyz))
    # 32-bit floats of mm: half a unit in the last place is 3e-8 m at 0.9 m; 16-bit integers: half a step of max|x| / 32000
    tol = 0.5 * 1e-3 * np.nanmax(np.abs(md.xyz * 1e3)) / 32000 if integer else 1e-7
    np.testing.assert_allclose(back.xyz, md.xyz, atol=tol * 1.01)


@pytest.mark.parametrize("processor", ["intel", "dec"])
@pytest.mark.parametrize("integer", [False, True])
def test_ezc3d_reads_our_files_as_we_do(tmp_path, processor, integer):
    ezc3d = pytest.importorskip("ezc3d", reason="ezc3d is not installed")
    md = _markers()
    p = write_c3d(tmp_path / "m.c3d", md, processor=processor, integer=integer, units="mm")
    e = ezc3d.c3d(str(p))
    assert list(e["parameters"]["POINT"]["LABELS"]["value"]) == list(md.names)
    assert float(e["parameters"]["POINT"]["RATE"]["value"][0]) == 120.0
    theirs = np.transpose(np.asarray(e["data"]["points"])[:3], (2, 1, 0)) * 1e-3
    ours = read_c3d(p).xyz
    assert np.array_equal(np.isnan(theirs), np.isnan(ours))
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


def test_we_read_ezc3ds_files(tmp_path):
    ezc3d = pytest.importorskip("ezc3d", reason="ezc3d is not installed")
    md = _markers()
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(md.names)
    pts = np.ones((4, len(md.names), md.time.size))
    pts[:3] = np.transpose(md.xyz * 1e3, (2, 1, 0))        # ezc3d marks a point not seen by NaN
    c["data"]["points"] = pts
    c.write(str(tmp_path / "ez.c3d"))
    back = read_c3d(tmp_path / "ez.c3d")
    assert back.names == md.names and back.rate_hz == 120.0
    assert np.array_equal(np.isnan(back.xyz), np.isnan(md.xyz))
    np.testing.assert_allclose(back.xyz, md.xyz, atol=1e-7)


def test_bad_c3d_files_name_the_file_and_the_frame(tmp_path):
    md = _markers()
    good = write_c3d(tmp_path / "good.c3d", md).read_bytes()
    (tmp_path / "cut.c3d").write_bytes(good[:-512 * 2])
    with pytest.raises(InputError, match=r"cut\.c3d.*data section ends in frame \d+ of 1\.\.50"):
        read_c3d(tmp_path / "cut.c3d")
    (tmp_path / "text.c3d").write_text("time,x\n0,1\n" * 100)
    with pytest.raises(InputError, match=r"text\.c3d.*not a \.c3d file"):
        read_c3d(tmp_path / "text.c3d")
    bad = bytearray(good); bad[512 + 3] = 99
    (tmp_path / "proc.c3d").write_bytes(bytes(bad))
    with pytest.raises(InputError, match="unknown processor type 99"):
        read_c3d(tmp_path / "proc.c3d")
    dup = MarkerData(md.time, ("A", "B", "A", "C", "D"), md.xyz, 120.0)
    with pytest.raises(InputError, match="'A' is labelled twice"):
        read_c3d(write_c3d(tmp_path / "dup.c3d", dup))
    i = good.index(b"UNITS") + 5 + 2 + 3
    bad = bytearray(good); bad[i:i + 2] = b"yd"
    (tmp_path / "units.c3d").write_bytes(bytes(bad))
    with pytest.raises(InputError, match="POINT:UNITS 'yd'"):
        read_c3d(tmp_path / "units.c3d")
    with pytest.raises(InputError, match=r"read as \.trc or \.c3d, not \.mkr"):
        read_markers(tmp_path / "m.mkr")


def test_angles_reads_c3d_as_it_reads_trc(tmp_path, cli):
    import pandas as pd
    from test_angles_markers import HL, _generate, _marker_set

    from handdyn.model import load_hand_model

    hand = load_hand_model("whole-hand")
    mmap = _marker_set(hand)
    data, _ = _generate(hand, mmap, n=30)
    trc, c3d = write_trc(tmp_path / "g.trc", data), write_c3d(tmp_path / "g.c3d", data)
    np.testing.assert_allclose(read_c3d(c3d).xyz, read_trc(trc).xyz, atol=1e-7)
    lines = ["[marker_map]", 'units = "m"', "[markers]"]
    lines += [f'{n} = {{segment = "{s}", position = [{", ".join(repr(float(v)) for v in r)}]}}'
              for n, s, r in zip(mmap.names, mmap.segment, mmap.position)]
    (tmp_path / "map.toml").write_text("\n".join(lines) + "\n")
    outs = {}
    for src in (trc, c3d):
        out = tmp_path / f"{src.suffix[1:]}.csv"
        r = cli("angles", src, "--marker-map", tmp_path / "map.toml", "--model", "whole-hand",
                "--hand-length", str(1e3 * HL), "-o", out, "--quiet")
        assert r.code == 0, r
        outs[src.suffix] = pd.read_csv(out)
    a, b = outs[".trc"], outs[".c3d"]
    assert list(a.columns) == list(b.columns)
    # the c3d holds 32-bit floats (3e-8 m at 0.9 m, 1e-4 deg on a 17 mm phalanx); the .trc 17 digits
    np.testing.assert_allclose(b.to_numpy(float), a.to_numpy(float), atol=1e-3)
    (tmp_path / "cut.c3d").write_bytes(c3d.read_bytes()[:1500])
    r = cli("angles", tmp_path / "cut.c3d", "--marker-map", tmp_path / "map.toml", "--model", "whole-hand",
            "--hand-length", "185", "-o", tmp_path / "cut.csv")
    assert r.code == 2 and "cut.c3d" in r.err and "Traceback" not in r.err
