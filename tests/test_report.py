"""Issue 8: the HTML report renders in headless Chromium with no script error and a running animation."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM_FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-extensions",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-default-apps", "--disable-features=Translate,MediaRouter", "--mute-audio",
                  "--enable-logging=stderr", "--v=0"]


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium)")


@pytest.fixture(scope="module")
def demo_report(demo_run):
    code, err, out = demo_run
    assert code == 0, err
    return out / "report.html"


def test_report_is_self_contained(demo_report):
    text = demo_report.read_text()
    assert "data:image/png;base64," in text
    assert not re.search(r"(src|href)=['\"]https?://", text), "the report must not load anything from a network"
    assert "summary.json" in text and "handdyn_version" in text


def test_report_renders_in_headless_chromium(demo_report, tmp_path):
    exe = _chromium()
    url = demo_report.resolve().as_uri()
    shot = tmp_path / "report.png"
    prof = tmp_path / "profile"
    dom = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={prof}", "--virtual-time-budget=4000",
                          "--dump-dom", url], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    frame = re.search(r'id="anim-frame" data-frame="(-?\d+)"', dom.stdout)
    assert frame is not None, "animation element missing"
    assert int(frame.group(1)) > 0, "the animation did not advance"
    # the 3-D view: the whole hand of the demo (five chains, measured and simulated), turning frames
    frame3d = re.search(r'id="hand3d-frame" data-frame="(-?\d+)"', dom.stdout)
    assert frame3d is not None, "3-D view missing"
    assert int(frame3d.group(1)) > 0, "the 3-D animation did not advance"
    errors = re.search(r'id="js-errors">([^<]*)<', dom.stdout)
    assert errors is not None and errors.group(1).strip() == "", errors.group(1) if errors else None
    console_errors = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln and ("Uncaught" in ln or "Error" in ln)]
    assert not console_errors, console_errors
    res = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={prof}2", "--window-size=1400,2000",
                          "--virtual-time-budget=2000", f"--screenshot={shot}", url],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and shot.stat().st_size > 20_000
    # the docs' screenshot is refreshed only on request: a test run must not modify the checkout
    keep = Path(__file__).resolve().parents[1] / "docs" / "report-screenshot.png"
    if os.environ.get("HANDDYN_UPDATE_DOCS") == "1" and keep.parent.is_dir():
        shutil.copyfile(shot, keep)


def test_report_shows_the_whole_hand_in_3d(demo_report):
    """The demo's 3-D view is its whole-hand fit (the view with a simulation and the most chains), embedded
    as data the inline script draws."""
    import json

    text = demo_report.read_text()
    m = re.search(r"<script type='application/json' id='hand3d-data'>(.*?)</script>", text, re.S)
    assert m is not None
    view = json.loads(m.group(1))
    assert view["chains"] == ["thumb", "index", "middle", "ring", "little"]
    assert set(view["series"]) == {"measured", "simulated"}
    assert len(view["time"]) == len(view["series"]["simulated"]) >= 2


def test_report_drops_a_damaged_3d_file(tmp_path):
    from handdyn.report import build_report

    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "summary.json").write_text('{"command": "inverse"}')
    (folder / "hand3d.json").write_text('{"time": [0, 1], "chains": ["a"], "series": {"measured": [[null], [[1, 2]]]}}')
    assert "hand3d-data" not in build_report(folder)
    (folder / "hand3d.json").write_text('{"time": [0, 1], "chains": ["a</script>"], "palm": [], '
                                        '"series": {"measured": [[null], [[[0, 0, 0], [1, 2, 3]]]]}}')
    text = build_report(folder)
    assert "hand3d-data" in text and "a</script>" not in text


def test_report_refuses_non_results_folder(cli, tmp_path):
    res = cli("report", tmp_path)
    assert res.code == 2 and "summary.json" in res.err


def test_report_never_reads_outside_the_folder(tmp_path):
    from handdyn.report import build_report

    secret = tmp_path / "secret.csv"
    secret.write_text("time,x\n0,123456789\n")
    folder = tmp_path / "res"
    folder.mkdir()
    (folder / "summary.json").write_text('{"command": "inverse"}')
    (folder / "link.csv").symlink_to(secret)
    assert "123456789" not in build_report(folder)
