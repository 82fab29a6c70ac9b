"""Property tests: whatever a trial or model file holds, the readers either return a valid object or raise
one InputError naming the file; never another exception, never NaN in a returned trial."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handdyn.core.io import read_trial
from handdyn.core.parameters import load_model
from handdyn.errors import InputError

HEADER = ["time", "index_mcp", "index_pip", "index_dip"]


def _valid_rows(n=20):
    t = np.linspace(0, 1, n)
    return [[f"{x:.3f}", f"{10 + 50 * x:.2f}", f"{5 + 40 * x:.2f}", f"{2 + 10 * x:.2f}"] for x in t]


cell = st.one_of(st.text(max_size=6), st.sampled_from(["", "nan", "inf", "-1e308", "1e400", "abc", "1,2", "\x00",
                                                        "9999", "-0", "0x10", "1e-320"]),
                 st.floats(allow_nan=True, allow_infinity=True).map(repr))


@st.composite
def mutated_csv(draw):
    rows = [list(HEADER)] + _valid_rows(draw(st.integers(0, 25)))
    for _ in range(draw(st.integers(0, 4))):
        if len(rows) == 0:
            break
        r = draw(st.integers(0, len(rows) - 1))
        op = draw(st.sampled_from(["cell", "drop", "dup", "truncate", "swap"]))
        if op == "cell" and rows[r]:
            rows[r][draw(st.integers(0, len(rows[r]) - 1))] = draw(cell)
        elif op == "drop" and rows[r]:
            rows[r].pop(draw(st.integers(0, len(rows[r]) - 1)))
        elif op == "dup":
            rows.insert(r, list(rows[r]))
        elif op == "truncate":
            rows = rows[:r]
        elif op == "swap" and r + 1 < len(rows):
            rows[r], rows[r + 1] = rows[r + 1], rows[r]
    text = "\n".join(",".join(r) for r in rows)
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=mutated_csv(), hl=st.one_of(st.none(), st.floats(allow_nan=True), st.sampled_from([190, 0.19, 19])))
def test_csv_reader_never_crashes(tmp_path, text, hl):
    p = tmp_path / "f.csv"
    p.write_text(text, encoding="utf-8", errors="surrogatepass") if False else p.write_bytes(
        text.encode("utf-8", errors="replace"))
    p.with_suffix(".json").write_text(json.dumps({"hand_length_mm": hl} if hl is not None else {}))
    try:
        tr = read_trial(p)
    except InputError as e:
        msg = str(e)
        assert "\n" not in msg and ("f.csv" in msg or "f.json" in msg), msg
        return
    assert np.isfinite(tr.time).all()
    assert np.isfinite(tr.angles[:, tr.present]).all()
    assert (np.diff(tr.time) > 0).all()


toml_value = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(lambda v: repr(v).replace("inf", "inf")),
                       st.integers(-5, 5).map(str), st.just('"text"'), st.just("[1.0, 2.0]"), st.just("true"),
                       st.just("[0.1, -0.2, 0.3]"), st.just("[]"))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(table=st.sampled_from(["anthropometry", "anthropometry.segment_length_fraction",
                              "anthropometry.radius_fraction", "preprocessing", "newtable"]),
       key=st.sampled_from(["density_kg_m3", "index", "little", "lowpass_hz", "resample_hz", "citation", "x"]),
       value=toml_value, garbage=st.booleans())
def test_model_file_reader_never_crashes(tmp_path, table, key, value, garbage):
    p = tmp_path / "m.toml"
    text = f"[{table}]\n{key} = {value}\n"
    if garbage:
        text += "= = [\n"
    p.write_text(text)
    try:
        m = load_model(p)
    except InputError as e:
        assert "\n" not in str(e) and "m.toml" in str(e)
        return
    assert m.density > 0
    assert all(v > 0 for row in m.length_fractions() for v in row)
