"""Kinematic synergies (issue 20, item 4): the two conventions on recordings with a known structure, the
effect of a derived channel, the command and its errors, and the 140 whole-hand reach-to-grasp recordings
(West & Hogan convention) where the shared data are present."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from conftest import shared_data
from handdyn.analysis.synergies import (Recording, group_synergies, movement_rows, posture_rows, read_recording,
                                        synergies)
from handdyn.errors import InputError

CH = ("a_mcp", "a_pip", "a_dip", "b_mcp", "b_pip", "b_abd")


def _rec(name, T, sources, mix, labels, noise=0.0, rng=None, n=200):
    """A repetition of duration T s whose channels are ``mix`` (C, k) times the k source profiles u -> s(u)."""
    t = np.linspace(0.0, T, n)
    u = t / T
    S = np.stack([f(u) for f in sources], axis=1)
    X = S @ mix.T
    if noise:
        X = X + noise * rng.normal(size=X.shape)
    return Recording(name, t, X, CH, labels)


def test_two_latent_sources_give_two_synergies_and_their_subspace():
    rng = np.random.default_rng(1)
    mix = rng.normal(size=(6, 2)) * 20.0
    src = [lambda u: np.sin(np.pi * u), lambda u: u**2]
    recs = [_rec(f"r{i}", 0.8 + 0.2 * i, [lambda u, a=1 + 0.1 * i: a * np.sin(np.pi * u), src[1]], mix,
                 {"subject": "1", "object": "cup"}, noise=1e-3, rng=rng) for i in range(4)]
    (res,) = group_synergies(recs, "movements")
    assert res.group == ("1", "cup") and res.n_rows == 400 and res.n_recordings == 4
    assert res.vaf_leading(2) > 99.999 and res.vaf[2] < 1e-3
    # the two synergy vectors span the mixing matrix's columns
    P = res.vectors[:2].T @ res.vectors[:2]
    assert np.linalg.norm(mix - P @ mix) / np.linalg.norm(mix) < 1e-5
    np.testing.assert_allclose(np.linalg.norm(res.vectors, axis=1), 1.0, atol=1e-12)


def test_time_normalisation_removes_the_repetitions_speed():
    """Movements: the same movement at another speed gives the same rows (time normalised away)."""
    mix = np.arange(12.0).reshape(6, 2) - 5.0
    src = [lambda u: np.sin(np.pi * u / 2), lambda u: u**3]
    slow, fast = (_rec("r", T, src, mix, {}) for T in (2.0, 0.5))
    np.testing.assert_allclose(movement_rows(slow, 50, CH), movement_rows(fast, 50, CH), atol=1e-9)
    # postures: the last 0.2 s of the slow repetition are its end, averaged
    want = slow.angles[slow.time >= 1.8].mean(axis=0)
    np.testing.assert_allclose(posture_rows(slow, 0.2, CH)[0], want)


def test_postures_convention_one_row_per_repetition_grouped_by_subject():
    rng = np.random.default_rng(3)
    recs = []
    for s in ("1", "2"):
        for i in range(5):
            mix = rng.normal(size=(6, 1)) * 10.0        # every repetition ends at another posture
            recs.append(_rec(f"{s}{i}", 1.0, [lambda u: u], mix, {"subject": s, "object": f"o{i}"}))
    res = group_synergies(recs, "postures")
    assert [r.group for r in res] == [("1",), ("2",)]
    assert all(r.n_rows == 5 and r.vaf.size == 4 for r in res)
    assert all(abs(r.vaf.sum() - 100.0) < 1e-9 for r in res)


def test_a_derived_channel_inflates_the_first_component_and_can_be_left_out():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(300, 5)) * np.array([3.0, 2.9, 2.8, 2.7, 2.6])
    base = synergies(X[:, :4], CH[:4])
    derived = synergies(np.column_stack([X[:, :4], X[:, 1]]), CH[:4] + ("copy",))
    assert derived.vaf[0] > base.vaf[0] + 10.0           # a duplicated source doubles its variance
    recs = [Recording("r", np.arange(300.0), np.column_stack([X[:, :4], X[:, 1], X[:, 1]]), CH, {})]
    (res,) = group_synergies(recs, "movements", group_by=(), n_samples=300, exclude=["b_*"])
    assert res.channels == CH[:3]
    with pytest.raises(InputError, match="leaves no channel"):
        group_synergies(recs, "movements", group_by=(), exclude=["*"])


def test_read_recording_errors_name_file_column_and_row(tmp_path):
    p = tmp_path / "s1_o2-cup_r3.csv"
    p.write_text("time,a,b\n0,1,2\n0.1,1,x\n", encoding="utf-8")
    with pytest.raises(InputError) as e:
        read_recording(p)
    assert "s1_o2-cup_r3.csv" in str(e.value) and "column 'b'" in str(e.value) and "row 3" in str(e.value)
    p.write_text("time,a\n0,1\n0,2\n", encoding="utf-8")
    with pytest.raises(InputError, match="time does not increase"):
        read_recording(p)
    p.write_text("time,a\n0,1\n0.1,2\n", encoding="utf-8")
    from handdyn.commands.synergies import DEFAULT_PATTERN

    r = read_recording(p, DEFAULT_PATTERN)
    assert r.labels == {"subject": "1", "object": "cup", "repetition": "3"}
    with pytest.raises(InputError, match="no label 'subject'"):
        group_synergies([read_recording(p)], "movements")


def test_synergies_command_writes_tables_figure_and_summary(tmp_path, cli):
    rng = np.random.default_rng(5)
    folder = tmp_path / "recs"
    folder.mkdir()
    mix = rng.normal(size=(6, 2)) * 15.0
    for s in (1, 2):
        for r in (1, 2, 3):
            rec = _rec("x", 1.0 + 0.1 * r, [lambda u: np.sin(np.pi * u), lambda u: u * r], mix, {}, 0.1, rng)
            pd.DataFrame({"time": rec.time, **{c: rec.angles[:, k] for k, c in enumerate(CH)}}).to_csv(
                folder / f"s{s}_o1-cup_r{r}.csv", index=False)
    out = tmp_path / "syn"
    res = cli("synergies", str(folder), "-o", str(out), "--exclude", "*_dip", "-q")
    assert res.code == 0, res
    s = json.loads((out / "summary.json").read_text())
    assert s["n_groups"] == 2 and s["channels"] == ["a_mcp", "a_pip", "b_mcp", "b_pip", "b_abd"]
    assert s["vaf_leading3_percent"]["min"] > 99.0
    vaf = pd.read_csv(out / "vaf.csv")
    assert list(vaf.columns[:2]) == ["subject", "object"] and len(vaf) == 2
    assert (out / "synergies.png").stat().st_size > 1000
    vec = pd.read_csv(out / "vectors.csv")
    assert set(vec["component"]) == {1, 2, 3} and set(vec["channel"]) == set(s["channels"])
    # the results folder is not replaced without --force; bad options are one line, exit 2
    assert cli("synergies", str(folder), "-o", str(out), "-q").code != 0
    bad = cli("synergies", str(folder), "-o", str(tmp_path / "b"), "--convention", "nmf", "-q")
    assert bad.code == 2 and "--convention" in bad.err and "Traceback" not in bad.err


@pytest.mark.shared_data
def test_whole_hand_reach_to_grasp_synergies(tmp_path):
    """The 140 recordings, 23 channels, West & Hogan convention: 35 subject x object groups, and the same
    without the glove's derived DIP columns (on these data the first component's share barely moves:
    66.5 % with them, 66.9 % without; docs/whole-hand.md)."""
    from handdyn.commands.synergies import run_synergies

    src = shared_data("reach-to-grasp-whole-hand")
    s = run_synergies(src, tmp_path / "all", convention="movements")
    assert s["n_groups"] == 35 and len(s["channels"]) == 23 and s["input"]["n_recordings"] == 140
    assert 50.0 < s["vaf_leading3_percent"]["mean"] < 100.0
    nodip = run_synergies(src, tmp_path / "nodip", convention="movements", exclude=["*_dip"])
    assert len(nodip["channels"]) == 19
    assert abs(nodip["vaf1_percent"]["mean"] - s["vaf1_percent"]["mean"]) < 5.0
