"""The typed Stage I configuration (issue 19, item 3): parsed once from the model file, checked before any
fit starts, readable by attribute and by TOML key."""

import dataclasses

import pytest

import handdyn  # noqa: F401
from handdyn.core.parameters import load_model
from handdyn.errors import ModelFileError
from handdyn.stage1.config import Stage1Config, stage1_config
from handdyn.stage1.identify import ActuatorIdentifier


def test_default_configuration_is_typed_and_complete():
    c = stage1_config()
    assert isinstance(c, Stage1Config)
    assert c.lm.iterations == c["lm"]["iterations"] == 20 and isinstance(c.lm.iterations, int)
    assert c.lm.closed_loop.omegas == (7.0, 10.0, 13.0, 16.0)
    assert c.onset.min_simulated_frames == 10 and c.lm.trf.max_evaluations == 200
    assert c.get("fit_substeps", 99) == 1 and "gps" in c
    # every TOML key of [stage1] is a field and vice versa (nothing in the file is ignored)
    raw = load_model().section("stage1")

    def same(section, table, path):
        assert set(section) == set(table), path
        for k, v in table.items():
            if isinstance(v, dict):
                same(section[k], v, f"{path}.{k}")
    same(c, raw, "stage1")
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.lm.iterations = 3
    cfg, fam = ActuatorIdentifier().config()
    assert cfg == c and fam == "gamma"


@pytest.mark.parametrize("override, message", [
    ({"lm": {"iterationz": 3}}, "stage1.lm.iterationz: unknown key"),
    ({"lm": {"iterations": 2.5}}, "stage1.lm.iterations: an integer is needed"),
    ({"gain_min": 1.0}, "stage1.gain_min: must be positive and below gain_max"),
    ({"strokes": {"criterion": "hqc"}}, "stage1.strokes.criterion: 'bic' or 'aic'"),
    ({"lm": {"onset_search": "sometimes"}}, "stage1.lm.onset_search: one of 'torque-tolerance', 'always'"),
    ({"lm": {"closed_loop": {"omegas": []}}}, "stage1.lm.closed_loop.omegas: a non-empty list"),
    ({"onset": {"motion_tolerance_deg": float("nan")}}, "stage1.onset.motion_tolerance_deg: a finite number"),
])
def test_bad_settings_are_named(override, message):
    with pytest.raises(ModelFileError, match=message.replace(".", r"\.")):
        stage1_config(load_model(overrides={"stage1": override}))


def test_a_bad_model_file_stops_the_fit_with_one_line(cli, example_csv, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[stage1.lm]\ncitation = \"test\"\niterationz = 3\n", encoding="utf-8")
    r = cli("fit", example_csv, "-o", tmp_path / "out", "--model", bad)
    assert r.code != 0 and "stage1.lm.iterationz: unknown key" in r.err and "Traceback" not in r.err
    assert str(bad) in r.err
