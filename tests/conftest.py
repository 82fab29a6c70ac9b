"""Shared fixtures: the project's own example data, a CLI runner, and the optional shared real data."""

from __future__ import annotations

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


@pytest.fixture
def cli(capsys, monkeypatch):
    """Run ``handdyn ARGS`` in-process through the real entry point (error handling included)."""
    from handdyn.cli import main

    def run(*args: str) -> CliResult:
        monkeypatch.setattr(sys, "argv", ["handdyn", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run


@pytest.fixture(scope="session")
def example_csv() -> Path:
    from importlib import resources

    return Path(str(resources.files("handdyn").joinpath("data/example_grasp.csv")))


# Few LM iterations and starts, for tests that check plumbing (outputs, resumption, layouts) rather than the
# identification's accuracy, which has tests of its own.
FAST_LM_TOML = """[stage1.lm]
n_starts = 1
iterations = 3
equation_error_candidates = 1
closed_loop_start = false
"""
