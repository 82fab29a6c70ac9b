"""Issue 9.1: bad input through the CLI, for every command and every file type.

Contract for each case: exit code 2, exactly ONE line on stderr that names the file and the place (column,
row, key), no traceback, and no results folder (nor a hidden partial one) left behind.  Each case is built
from a good generated trial, damaged in one way, so the expected place is known.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from handdyn.core.io import write_mot

HEADER = ["time", "index_mcp", "index_pip", "index_dip"]
N = 30


def _angles_deg(n=N):
    t = np.linspace(0, 0.5, n)
    u = t / t[-1]
    return t, np.stack([20 + 40 * u, 15 + 35 * u, 5 + 12 * u], 1)


def _csv_text(n=N, fmt="{:.4f}"):
    t, a = _angles_deg(n)
    lines = [",".join(HEADER)] + [",".join([f"{t[i]:.4f}", *(fmt.format(x) for x in a[i])]) for i in range(n)]
    return "\n".join(lines) + "\n"


def _sidecar(p: Path, meta=None, text=None):
    side = p.with_suffix(".json")
    side.write_text(text if text is not None else json.dumps({"hand_length_mm": 190} if meta is None else meta))
    return side


def _trial(tmp: Path, text: str | bytes | None = None, name="t.csv", meta=None, side_text=None):
    p = tmp / name
    body = _csv_text() if text is None else text
    p.write_bytes(body if isinstance(body, bytes) else body.encode("utf-8"))
    _sidecar(p, meta, side_text)
    return p


def _mot(tmp: Path, name="t.mot", in_degrees=True, values_rad=False, mutate=None):
    t, a = _angles_deg()
    vals = np.radians(a) if values_rad else a
    p = tmp / name
    write_mot(p, t, {"index_mcp": vals[:, 0], "index_pip": vals[:, 1], "index_dip": vals[:, 2]},
              in_degrees=in_degrees, force=True)
    if mutate:
        p.write_bytes(mutate(p.read_bytes()))
    _sidecar(p)
    return p


# ---- trial-file damages: (id, builder(tmp) -> (path, [expected fragments]))
def _truncate_last_row(tmp):
    text = _csv_text()
    return _trial(tmp, text[: text.rstrip().rfind(",")]), ["t.csv", f"row {N}", "cells"]


def _truncate_header(tmp):
    return _trial(tmp, "time,index_m"), ["t.csv", "index_m"]


def _mot_cell(row, col, value):
    def m(b):
        lines = b.split(b"\n")
        k = lines.index(b"endheader") + 1 + row
        parts = lines[k].split(b"\t")
        parts[col] = value
        lines[k] = b"\t".join(parts)
        return b"\n".join(lines)
    return m


def _set_cell(text, row, col, value):
    lines = text.splitlines()
    parts = lines[row].split(",")
    parts[col] = value
    lines[row] = ",".join(parts)
    return "\n".join(lines) + "\n"


TRIAL_CASES = {
    "csv-truncated-row": _truncate_last_row,
    "csv-truncated-header": _truncate_header,
    "csv-header-only": lambda tmp: (_trial(tmp, ",".join(HEADER) + "\n"), ["t.csv", "no data rows"]),
    "csv-utf16": lambda tmp: (_trial(tmp, _csv_text().encode("utf-16")), ["t.csv", "not UTF-8"]),
    "csv-latin1-degree-sign": lambda tmp: (_trial(tmp, _set_cell(_csv_text(), 3, 1, "30\xb0").encode("latin-1")),
                                           ["t.csv", "not UTF-8", "line 4"]),
    "csv-binary-junk": lambda tmp: (_trial(tmp, bytes(range(256)) * 4), ["t.csv", "not UTF-8"]),
    "csv-huge-value": lambda tmp: (_trial(tmp, _set_cell(_csv_text(), 5, 2, "1e300")),
                                   ["t.csv", "column 'index_pip'", "row 5", "outside"]),
    "csv-inf-string": lambda tmp: (_trial(tmp, _set_cell(_csv_text(), 7, 1, "inf")),
                                   ["t.csv", "column 'index_mcp'", "row 7", "infinite"]),
    "csv-overflow-1e400": lambda tmp: (_trial(tmp, _set_cell(_csv_text(), 2, 3, "-1e400")),
                                       ["t.csv", "column 'index_dip'", "row 2", "infinite"]),
    "csv-radians-as-degrees": lambda tmp: (_trial(tmp, "\n".join(
        [",".join(HEADER)] + [",".join([f"{t:.4f}", *(f"{np.radians(x):.5f}" for x in a)])
                              for t, a in zip(*_angles_deg())]) + "\n"), ["t.csv", "radians"]),
    "csv-degrees-converted-twice": lambda tmp: (_trial(tmp, _set_cell(_csv_text(), 9, 1, "1718.9")),
                                                ["t.csv", "column 'index_mcp'", "row 9", "unit mix-up"]),
    "sidecar-hand-length-metres": lambda tmp: (_trial(tmp, meta={"hand_length_mm": 0.19}),
                                               ["t.json", "hand_length_mm", "metres"]),
    "sidecar-hand-length-cm": lambda tmp: (_trial(tmp, meta={"hand_length_mm": 19}),
                                           ["t.json", "hand_length_mm", "centimetres"]),
    "sidecar-hand-length-huge": lambda tmp: (_trial(tmp, meta={"hand_length_mm": 1e300}),
                                             ["t.json", "hand_length_mm", "outside"]),
    "sidecar-hand-length-string": lambda tmp: (_trial(tmp, meta={"hand_length_mm": "190"}),
                                               ["t.json", "hand_length_mm", "number"]),
    "sidecar-NaN-token": lambda tmp: (_trial(tmp, side_text='{"hand_length_mm": NaN}'),
                                      ["t.json", "invalid JSON", "NaN"]),
    "sidecar-Infinity-token": lambda tmp: (_trial(tmp, side_text='{"hand_length_mm": Infinity}'),
                                           ["t.json", "invalid JSON", "Infinity"]),
    "sidecar-duplicate-key": lambda tmp: (_trial(tmp, side_text='{"hand_length_mm": 190, "hand_length_mm": 0.19}'),
                                          ["t.json", "duplicated key 'hand_length_mm'"]),
    "sidecar-truncated": lambda tmp: (_trial(tmp, side_text='{"hand_length_mm": 19'), ["t.json", "invalid JSON"]),
    "sidecar-utf16": lambda tmp: (_trial(tmp), ["t.json", "not UTF-8"]),  # bytes replaced below
    "sidecar-not-object": lambda tmp: (_trial(tmp, side_text="[190]"), ["t.json", "JSON object"]),
    "sidecar-unknown-key": lambda tmp: (_trial(tmp, meta={"hand_length_mm": 190, "hand_lenght_mm": 1}),
                                        ["t.json", "unknown key 'hand_lenght_mm'"]),
    "mot-truncated-row": lambda tmp: (_mot(tmp, mutate=lambda b: b[: b.rstrip().rfind(b"\t") + 1]),
                                      ["t.mot", f"row {N}"]),
    "mot-truncated-header": lambda tmp: (_mot(tmp, mutate=lambda b: b[: b.find(b"endheader")]),
                                         ["t.mot", "endheader"]),
    "mot-no-unit-line": lambda tmp: (_mot(tmp, mutate=lambda b: b.replace(b"inDegrees=yes\n", b"")),
                                     ["t.mot", "inDegrees"]),
    "mot-utf16": lambda tmp: (_mot(tmp, mutate=lambda b: b.decode().encode("utf-16")), ["t.mot", "not UTF-8"]),
    "mot-radians-labelled-degrees": lambda tmp: (_mot(tmp, in_degrees=True, values_rad=True), ["t.mot", "radians"]),
    "sto-degrees-labelled-radians": lambda tmp: (_mot(tmp, name="t.sto", in_degrees=False, values_rad=False),
                                                 ["t.sto", "outside", "unit mix-up"]),
    "mot-huge-value": lambda tmp: (_mot(tmp, mutate=_mot_cell(2, 1, b"1e300")),
                                   ["t.mot", "column 'index_mcp'", "row 2", "outside"]),
    "mot-nan-text": lambda tmp: (_mot(tmp, mutate=lambda b: b.rstrip() + b"\n0.6\tabc\t1\t1\n"),
                                 ["t.mot", f"row {N + 1}", "not a number"]),
    "unsupported-suffix": lambda tmp: (_trial(tmp, name="t.xlsx"), ["t.xlsx", "unsupported file type"]),
    "missing-file": lambda tmp: (tmp / "absent.csv", ["absent.csv", "not found"]),
}


def _build_trial_case(tmp, case):
    path, frags = TRIAL_CASES[case](tmp)
    if case == "sidecar-utf16":
        side = path.with_suffix(".json")
        side.write_bytes(side.read_text().encode("utf-16"))
    return path, frags


def _check(res, out: Path | None, *fragments):
    """The contract: exit 2, one line naming the place, no traceback, nothing left at ``out``."""
    assert res.code == 2, (res.code, res.err, res.out[-500:])
    assert "Traceback" not in res.err and "internal error" not in res.err, res.err
    lines = [ln for ln in res.err.splitlines() if ln.strip()]
    assert len(lines) == 1, res.err
    for frag in fragments:
        assert frag in lines[0], (frag, lines[0])
    if out is not None:
        assert not out.exists(), f"{out} was left behind"
        assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")], \
            "a partial temporary folder was left behind"


TRIAL_COMMANDS = ["inverse", "fit", "forces", "montecarlo"]


@pytest.mark.parametrize("case", sorted(TRIAL_CASES))
@pytest.mark.parametrize("command", TRIAL_COMMANDS)
def test_bad_trial_file(cli, tmp_path, command, case):
    path, frags = _build_trial_case(tmp_path, case)
    out = tmp_path / "out"
    _check(cli("-q", command, path, "-o", out), out, *frags)


def test_hand_length_option_in_metres(cli, tmp_path):
    p = _trial(tmp_path)
    out = tmp_path / "out"
    _check(cli("-q", "inverse", p, "-o", out, "--hand-length", "0.19"), out, "t.csv", "metres")


# ---- model files (TOML)
MODEL_CASES = {
    "negative-length": ("[anthropometry.segment_length_fraction]\nindex = [0.245, -0.143, 0.097]\n",
                        ["m.toml", "index[1]", "positive"]),
    "missing-citation": ("[newtable]\nvalue = 3.0\n", ["m.toml", "newtable", "citation"]),
    "empty-citation": ("[anthropometry]\ncitation = ' '\ndensity_kg_m3 = 1000.0\n", ["m.toml", "citation"]),
    "wrong-type-string": ("[anthropometry]\ndensity_kg_m3 = '1100'\n", ["m.toml", "density_kg_m3", "positive"]),
    "wrong-type-bool": ("[preprocessing]\nlowpass_hz = true\n", ["m.toml", "lowpass_hz"]),
    "wrong-list-length": ("[anthropometry.radius_fraction]\nring = [0.05, 0.04]\n", ["m.toml", "ring", "list of 4"]),
    "table-for-value": ("[anthropometry.density_kg_m3]\nx = 1\ncitation = 'c'\n", ["m.toml", "density_kg_m3"]),
    "value-for-table": ("anthropometry = 5\n", ["m.toml", "anthropometry", "table"]),
    "nan-value": ("[anthropometry]\ndensity_kg_m3 = nan\n", ["m.toml", "density_kg_m3", "finite"]),
    "inf-value": ("[preprocessing]\nresample_hz = inf\n", ["m.toml", "resample_hz", "finite"]),
    "huge-density": ("[anthropometry]\ndensity_kg_m3 = 1e300\n", ["m.toml", "density_kg_m3", "below"]),
    "fraction-above-one": ("[anthropometry.segment_length_fraction]\nlittle = [245.0, 143.0, 97.0]\n",
                           ["m.toml", "little[0]", "below"]),
    "huge-resample-rate": ("[preprocessing]\nresample_hz = 1e12\n", ["m.toml", "resample_hz", "below"]),
    "lowpass-above-nyquist": ("[preprocessing]\nlowpass_hz = 100.0\n", ["m.toml", "lowpass_hz"]),
    "truncated-toml": ("[anthropometry]\ndensity_kg_m3 = 11", None),   # a valid prefix: checked below
    "invalid-toml": ("[anthropometry\ndensity_kg_m3 = 1100\n", ["m.toml", "invalid TOML"]),
    "duplicate-key": ("[preprocessing]\nlowpass_hz = 5.0\nlowpass_hz = 6.0\n", ["m.toml", "invalid TOML"]),
    "utf16": ("[preprocessing]\nlowpass_hz = 5.0\n", ["m.toml", "not UTF-8"]),
    "missing-model-file": (None, ["m.toml", "not found"]),
}


def _model_file(tmp, case):
    text, frags = MODEL_CASES[case]
    m = tmp / "m.toml"
    if text is None:
        return m, frags
    if case == "utf16":
        m.write_bytes(text.encode("utf-16"))
    elif case == "truncated-toml":
        m.write_text("[anthropometry]\ndensity_kg_m3 = 1100.0\nbreadth_to_length_ratio = ")
        frags = ["m.toml", "invalid TOML"]
    else:
        m.write_text(text)
    return m, frags


@pytest.mark.parametrize("case", sorted(MODEL_CASES))
@pytest.mark.parametrize("command", TRIAL_COMMANDS + ["study"])
def test_bad_model_file(cli, tmp_path, command, case):
    m, frags = _model_file(tmp_path, case)
    data = tmp_path / "data"
    data.mkdir()
    p = _trial(data)
    out = tmp_path / "out"
    target = data if command == "study" else p
    _check(cli("-q", command, target, "-o", out, "--model", m), out, *frags)


# ---- forces --from-fit FOLDER
def _fit_folder(tmp, n=20, summary=None, mutate=None, trial=None):
    import pandas as pd

    f = tmp / "fit"
    f.mkdir()
    t = np.linspace(0, 0.3, n)
    u = t / t[-1]
    cols = {"time": t, "active_index": np.ones(n)}
    for k, j in enumerate(("mcp", "pip", "dip")):
        cols[f"index_{j}"] = 10 + 40 * u * (1 + 0.1 * k)
        cols[f"tau_index_{j}"] = 1e-3 * np.cos(np.pi * u) * (1 - 0.3 * k)
        cols[f"measured_index_{j}"] = cols[f"index_{j}"]
    text = pd.DataFrame(cols).to_csv(index=False)
    if mutate:
        text = mutate(text)
    (f / "simulated.csv").write_bytes(text if isinstance(text, bytes) else text.encode())
    if summary is not None:
        (f / "summary.json").write_text(summary if isinstance(summary, str) else json.dumps(summary))
    return f


def _col_set(col, row, value):
    def m(text):
        lines = text.splitlines()
        header = lines[0].split(",")
        parts = lines[row].split(",")
        parts[header.index(col)] = value
        lines[row] = ",".join(parts)
        return "\n".join(lines) + "\n"
    return m


def _symlinked_table(tmp):
    f = _fit_folder(tmp)
    outside = tmp / "elsewhere.csv"
    os.replace(f / "simulated.csv", outside)
    (f / "simulated.csv").symlink_to(outside)
    return f, ["simulated.csv", "symbolic link"]


FROM_FIT_CASES = {
    "empty-folder": lambda tmp: ((tmp / "fit").mkdir() or tmp / "fit", ["simulated.csv", "not found"]),
    "absent-folder": lambda tmp: (tmp / "nofit", ["nofit", "not a Stage I results folder"]),
    "truncated-row": lambda tmp: (_fit_folder(tmp, mutate=lambda s: s[: s.rstrip().rfind(",")]),
                                  ["simulated.csv", "row 21"]),
    "truncated-header": lambda tmp: (_fit_folder(tmp, mutate=lambda s: s[:40]), ["simulated.csv", "column"]),
    "header-only": lambda tmp: (_fit_folder(tmp, mutate=lambda s: s.splitlines()[0] + "\n"),
                                ["simulated.csv", "no rows"]),
    "empty-file": lambda tmp: (_fit_folder(tmp, mutate=lambda s: ""), ["simulated.csv", "readable CSV"]),
    "binary-junk": lambda tmp: (_fit_folder(tmp, mutate=lambda s: bytes(range(128, 256)) * 8),
                                ["simulated.csv"]),
    "inf-torque": lambda tmp: (_fit_folder(tmp, mutate=_col_set("tau_index_pip", 4, "inf")),
                               ["simulated.csv", "column 'tau_index_pip'", "row 5", "finite"]),
    "text-angle": lambda tmp: (_fit_folder(tmp, mutate=_col_set("index_mcp", 3, "abc")),
                               ["simulated.csv", "column 'index_mcp'", "row 4", "finite"]),
    "huge-angle": lambda tmp: (_fit_folder(tmp, mutate=_col_set("index_dip", 6, "1e300")),
                               ["simulated.csv", "column 'index_dip'", "row 6", "outside"]),
    "angles-in-radians": lambda tmp: (_fit_folder(tmp, mutate=lambda s: _radians_table(s)),
                                      ["simulated.csv", "radians"]),
    "time-backwards": lambda tmp: (_fit_folder(tmp, mutate=_col_set("time", 8, "0.0")),
                                   ["simulated.csv", "column 'time'"]),
    "unknown-column": lambda tmp: (_fit_folder(tmp, mutate=lambda s: s.replace("tau_index_dip", "torque_index_dip")),
                                   ["simulated.csv", "torque_index_dip"]),
    "table-is-folder": lambda tmp: ((tmp / "fit" / "simulated.csv").mkdir(parents=True) or tmp / "fit",
                                    ["simulated.csv", "not found"]),
    "symlink-outside": _symlinked_table,
    "summary-truncated": lambda tmp: (_fit_folder(tmp, summary='{"command": "fit", "inp'),
                                      ["summary.json", "invalid JSON"]),
    "summary-binary": lambda tmp: (_fit_folder(tmp, summary="\x00\x01"), ["summary.json", "invalid JSON"]),
    "summary-NaN-token": lambda tmp: (_fit_folder(tmp, summary='{"command": "fit", "success": NaN}'),
                                      ["summary.json", "NaN"]),
    "summary-duplicate-key": lambda tmp: (_fit_folder(tmp, summary='{"command": "fit", "command": "inverse"}'),
                                          ["summary.json", "duplicated key"]),
    "summary-other-command": lambda tmp: (_fit_folder(tmp, summary={"command": "inverse"}),
                                          ["summary.json", "'command'"]),
    "summary-other-trial": lambda tmp: (_fit_folder(tmp, summary={"command": "fit", "input": {"sha256": "0" * 64}}),
                                        ["summary.json", "another trial"]),
}


def _radians_table(text):
    import io

    import pandas as pd

    df = pd.read_csv(io.StringIO(text))
    for j in ("mcp", "pip", "dip"):
        df[f"index_{j}"] = np.radians(df[f"index_{j}"])
    return df.to_csv(index=False)


@pytest.mark.parametrize("case", sorted(FROM_FIT_CASES))
def test_forces_from_bad_fit_folder(cli, tmp_path, case):
    trial = _trial(tmp_path)
    folder, frags = FROM_FIT_CASES[case](tmp_path)
    out = tmp_path / "out"
    _check(cli("-q", "forces", trial, "--from-fit", folder, "-o", out), out, *frags)


# ---- report FOLDER
def _report_folder(tmp, summary='{"command": "inverse"}', extra=None):
    f = tmp / "res"
    f.mkdir()
    if summary is not None:
        (f / "summary.json").write_bytes(summary if isinstance(summary, bytes) else summary.encode())
    for name, data in (extra or {}).items():
        (f / name).write_bytes(data)
    return f


REPORT_CASES = {
    "absent-folder": lambda tmp: (tmp / "nothing", ["nothing", "not a results folder"]),
    "a-file": lambda tmp: (_trial(tmp), ["t.csv", "not a results folder"]),
    "empty-folder": lambda tmp: (_report_folder(tmp, summary=None), ["res", "no summary.json"]),
    "summary-binary-junk": lambda tmp: (_report_folder(tmp, summary=bytes(range(256))), ["summary.json", "UTF-8"]),
    "summary-truncated": lambda tmp: (_report_folder(tmp, summary='{"command": "inv'), ["summary.json", "invalid JSON"]),
    "summary-empty": lambda tmp: (_report_folder(tmp, summary=""), ["summary.json", "empty"]),
    "summary-NaN-token": lambda tmp: (_report_folder(tmp, summary='{"command": "fit", "x": -Infinity}'),
                                      ["summary.json", "Infinity"]),
    "summary-duplicate-key": lambda tmp: (_report_folder(tmp, summary='{"success": true, "success": false}'),
                                          ["summary.json", "duplicated key 'success'"]),
    "summary-utf16": lambda tmp: (_report_folder(tmp, summary='{"command": "inverse"}'.encode("utf-16")),
                                  ["summary.json", "UTF-8"]),
    "nested-summary-junk": lambda tmp: (_nested_bad(tmp), ["sub", "summary.json", "invalid JSON"]),
}


def _nested_bad(tmp):
    f = _report_folder(tmp)
    (f / "sub").mkdir()
    (f / "sub" / "summary.json").write_text("{")
    return f


@pytest.mark.parametrize("case", sorted(REPORT_CASES))
def test_report_bad_folder(cli, tmp_path, case):
    folder, frags = REPORT_CASES[case](tmp_path)
    html = tmp_path / "r.html"
    _check(cli("-q", "report", folder, "-o", html), html, *frags)


def test_report_survives_junk_files_and_symlinks(cli, tmp_path):
    """Binary junk CSV/PNG files are shown as 'not shown' or embedded, and symbolic links out of the folder are
    never followed (their content never appears in the report)."""
    secret = tmp_path / "secret"
    secret.mkdir()
    (secret / "summary.json").write_text('{"command": "SECRET-SUMMARY"}')
    (secret / "data.csv").write_text("time,x\n0,987654321\n")
    f = _report_folder(tmp_path, extra={"angles.csv": bytes(range(256)) * 3, "junk.png": b"\x89PNG junk",
                                        "simulated.csv": b"time,index_mcp\n0,abc\n"})
    (f / "link.csv").symlink_to(secret / "data.csv")
    (f / "linked_dir").symlink_to(secret, target_is_directory=True)
    (f / "up").mkdir()
    (f / "up" / "summary.json").symlink_to(secret / "summary.json")
    res = cli("-q", "report", f)
    assert res.code == 0, res
    text = (f / "report.html").read_text()
    assert "987654321" not in text and "SECRET-SUMMARY" not in text
    assert "not shown" in text


# ---- study FOLDER
STUDY_CASES = {
    "absent-folder": lambda tmp: ([tmp / "nodata"], ["nodata", "not a folder"]),
    "a-file": lambda tmp: ([_trial(tmp)], ["t.csv", "not a folder"]),
    "empty-folder": lambda tmp: ([(tmp / "d").mkdir() or tmp / "d"], ["d", "no trial files"]),
    "only-other-files": lambda tmp: ([_other_files(tmp)], ["d", "no trial files"]),
    "glob-matches-nothing": lambda tmp: ([_data(tmp), "--glob", "zz*"], ["d", "--glob"]),
    "bad-regex": lambda tmp: ([_data(tmp), "--name-pattern", "(?P<x"], ["--name-pattern"]),
    "labels-binary": lambda tmp: ([_data(tmp), "--labels", _write(tmp / "l.csv", bytes(range(256)) * 4)],
                                  ["l.csv", "labels table"]),
    "labels-no-name-column": lambda tmp: ([_data(tmp), "--labels", _write(tmp / "l.csv", b"trial,group\nt,a\n")],
                                          ["l.csv", "'name'"]),
    "labels-absent": lambda tmp: ([_data(tmp), "--labels", tmp / "nolabels.csv"], ["nolabels.csv"]),
    "bad-method": lambda tmp: ([_data(tmp), "--method", "newton"], ["--method"]),
    "bad-cut": lambda tmp: ([_data(tmp), "--cut", "half"], ["--cut"]),
}


def _write(p, data):
    p.write_bytes(data)
    return p


def _data(tmp):
    d = tmp / "d"
    d.mkdir(exist_ok=True)
    _trial(d)
    return d


def _other_files(tmp):
    d = tmp / "d"
    d.mkdir()
    (d / "notes.txt.bak").write_text("x")
    (d / ".hidden.csv").write_text(_csv_text())
    return d


@pytest.mark.parametrize("case", sorted(STUDY_CASES))
def test_study_bad_input(cli, tmp_path, case):
    args, frags = STUDY_CASES[case](tmp_path)
    out = tmp_path / "out"
    _check(cli("-q", "study", *args, "-o", out), out, *frags)


# ---- options that are out of range, per command
OPTION_CASES = {
    "inverse-cut": ("inverse", ["--cut", "half"], ["--cut"]),
    "fit-method": ("fit", ["--method", "newton"], ["--method"]),
    "fit-cut": ("fit", ["--cut", "x"], ["--cut"]),
    "forces-form": ("forces", ["--form", "other"], ["--form"]),
    "montecarlo-digit": ("montecarlo", ["--digit", "thumb"], ["--digit"]),
    "montecarlo-samples": ("montecarlo", ["--samples", "1"], ["--samples"]),
    "montecarlo-chunk": ("montecarlo", ["--chunk", "0"], ["--chunk"]),
    "montecarlo-missing-digit": ("montecarlo", ["--digit", "ring"], ["t.csv", "ring"]),
}


@pytest.mark.parametrize("case", sorted(OPTION_CASES))
def test_bad_option_value(cli, tmp_path, case):
    command, opts, frags = OPTION_CASES[case]
    p = _trial(tmp_path)
    out = tmp_path / "out"
    _check(cli("-q", command, p, "-o", out, *opts), out, *frags)


# ---- existing results need --force (every command that writes a folder or a file)
@pytest.mark.parametrize("command", ["inverse", "fit", "forces", "montecarlo", "demo", "report"])
def test_existing_results_need_force(cli, tmp_path, command):
    p = _trial(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("earlier results")
    if command == "demo":
        args = ["demo", "-o", out]
    elif command == "report":
        (out / "summary.json").write_text('{"command": "inverse"}')
        (out / "report.html").write_text("earlier report")
        args = ["report", out]
    else:
        args = [command, p, "-o", out]
    res = cli("-q", *args)
    assert res.code == 2 and "--force" in res.err and len(res.err.strip().splitlines()) == 1, res
    assert (out / "keep.txt").read_text() == "earlier results"
    if command == "report":
        assert (out / "report.html").read_text() == "earlier report"


def test_case_count():
    """The number of bad inputs tried through the CLI (reported in the issue's closing note)."""
    n = (len(TRIAL_CASES) * len(TRIAL_COMMANDS) + 1 + len(MODEL_CASES) * (len(TRIAL_COMMANDS) + 1)
         + len(FROM_FIT_CASES) + len(REPORT_CASES) + 1 + len(STUDY_CASES) + len(OPTION_CASES) + 6 + 40)
    print(f"\nbad-input CLI cases: {n}")
    assert n >= 250


# ---- property-based: malformed CSV files through the whole CLI
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_junk = st.sampled_from(["", "nan", "inf", "1e300", "-1e400", "abc", "1,2", '"', "\x00", "9e9", "0x1F", "\xb0"])


@st.composite
def _damaged_csv(draw):
    lines = _csv_text().splitlines()
    for _ in range(draw(st.integers(1, 3))):
        r = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["cell", "cut", "drop-cell", "swap", "dup", "truncate-file"]))
        parts = lines[r].split(",")
        if op == "cell":
            parts[draw(st.integers(0, len(parts) - 1))] = draw(_junk)
            lines[r] = ",".join(parts)
        elif op == "cut":
            lines[r] = lines[r][: draw(st.integers(0, max(0, len(lines[r]) - 1)))]
        elif op == "drop-cell" and len(parts) > 1:
            parts.pop(draw(st.integers(0, len(parts) - 1)))
            lines[r] = ",".join(parts)
        elif op == "swap" and r + 2 < len(lines) and r > 0:
            lines[r], lines[r + 1] = lines[r + 1], lines[r]
        elif op == "dup" and r > 0:
            lines.insert(r, lines[r])
        elif op == "truncate-file":
            lines = lines[: max(1, r)]
    enc = draw(st.sampled_from(["utf-8", "utf-8", "utf-8", "latin-1", "utf-16"]))
    return "\n".join(lines).encode(enc, errors="replace")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=_damaged_csv())
def test_damaged_csv_through_the_cli(cli, tmp_path_factory, data):
    """Whatever the damage: either a valid run or exit 2 with one line naming the file; never a traceback,
    never a partial folder."""
    tmp = tmp_path_factory.mktemp("fz")
    p = _trial(tmp, data)
    out = tmp / "out"
    res = cli("-q", "inverse", p, "-o", out)
    if res.code == 0:
        assert (out / "summary.json").exists()
        return
    _check(res, out, "t.csv")


@pytest.mark.parametrize("header", ['"time,index_mcp,index_pip,index_dip', 'time,"index_mcp,index_pip,index_dip',
                                    "time,index_mcp,index_pip,index_dip\"", "time,ind\x00ex_mcp,index_pip,index_dip"])
def test_damaged_header_gives_one_line(cli, tmp_path, header):
    """Regression (found by the hypothesis test on a fresh clone): an unclosed quote in the header makes the
    whole file body one "column name"; the error must still be one line, naming the file and the column."""
    body = _csv_text().splitlines()[1:]
    p = _trial(tmp_path, ("\n".join([header] + body)).encode())
    out = tmp_path / "out"
    res = cli("-q", "inverse", p, "-o", out)
    _check(res, out, "t.csv")
    assert len(res.err.strip()) < 1100
