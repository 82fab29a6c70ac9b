"""The typed configuration of Stage I, parsed once from the ``[stage1]`` tables of the model file.

Every setting of the identification (bounds, integrator steps, start grids, solver settings, onset rules,
the sub-movement search) is a field of a frozen dataclass below, with its TOML name and type; the values
and their sources live in ``data/model.toml`` (each table cites where its numbers come from, heuristics
included).  :func:`stage1_config` reads them and checks them: an unknown key, a missing one, a value of
the wrong type or outside its range is a :class:`~handdyn.errors.ModelFileError` naming the file and the
key, raised before any fit starts.

The sections are read-only mappings as well (``cfg["lm"]["iterations"]`` equals ``cfg.lm.iterations``), so
code that reads a setting by its TOML name keeps working; new code uses the attributes.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass

from ..core.parameters import ModelParameters, load_model
from ..errors import InputError, ModelFileError


class Section(Mapping):
    """A frozen configuration table that also reads as a mapping of its TOML keys."""

    def __getitem__(self, key):
        if key in self.__dataclass_fields__:
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self):
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    @classmethod
    def _keys(cls) -> tuple[str, ...]:
        return tuple(cls.__dataclass_fields__)


@dataclass(frozen=True)
class InitialGuess(Section):
    """The GPS method's fixed start (source App. A.1): gains N m/rad and N m s/rad, alpha 1/s, beta."""

    citation: str
    kp_flex: float
    kp_ext: float
    kd_flex: float
    kd_ext: float
    alpha: float
    beta: float


@dataclass(frozen=True)
class GPSConfig(Section):
    """The source's pattern search (App. A.2) and the onset search of SPEC 5.4 (shared with the LM)."""

    citation: str
    max_iterations: int
    tol_mesh: float
    tol_x: float
    tol_fun: float
    initial_mesh: float
    expansion: float
    contraction: float
    accelerated_contraction: float
    accelerator_fraction: float
    rotate_mesh_factor: float
    onset_step_s: float
    max_onset_moves: int


@dataclass(frozen=True)
class OnsetConfig(Section):
    """Onset rule and analysis window (SPEC 5.4; issue 18)."""

    citation: str
    torque_fraction: float
    slope_fraction: float
    pre_onset_s: float
    motion_tolerance_deg: float
    min_simulated_frames: int
    rest_speed_deg_s: float
    rest_min_s: float


@dataclass(frozen=True)
class ClosedLoopStarts(Section):
    """The closed-loop start grid of the least-squares methods (natural frequency x T, damping ratio,
    alpha 1/s, beta, flexor share of the gains)."""

    citation: str
    omegas: tuple[float, ...]
    zetas: tuple[float, ...]
    alphas: tuple[float, ...]
    beta: float
    flex_fraction: float


@dataclass(frozen=True)
class TrustRegionConfig(Section):
    """Method "trf": scipy's trust-region reflective least squares."""

    citation: str
    max_evaluations: int
    ftol: float
    xtol: float
    gtol: float


@dataclass(frozen=True)
class LMConfig(Section):
    """The least-squares identification: equation-error grid, starts, LM settings, residual weights."""

    citation: str
    grid_alpha: int
    grid_beta: int
    n_starts: int
    iterations: int
    angle_scale_deg: float
    torque_weight: float
    initial_damping: float
    weak_cv: float
    start_gain_floor: float
    equation_error_candidates: int
    closed_loop_start: bool
    onset_search: str
    closed_loop: ClosedLoopStarts
    trf: TrustRegionConfig


@dataclass(frozen=True)
class SelectionConfig(Section):
    """The source's "well-coordinated" selection of digit-trials (SPEC 5.5)."""

    citation: str
    min_peak_velocity_deg_s: float
    peak_fraction: float
    max_velocity_peaks: int
    max_reversal_fraction: float
    max_acceleration_peaks: int


@dataclass(frozen=True)
class StrokesConfig(Section):
    """The N-stroke search (handdyn.stage1.strokes)."""

    citation: str
    max_strokes: int
    criterion: str
    min_duration_s: float
    max_shift_deg: float
    onset_grid: tuple[float, ...]
    duration_grid: tuple[float, ...]
    shift_probe_deg: float
    shift_fractions: tuple[float, ...]
    grid: int
    n_starts: int
    iterations: int


@dataclass(frozen=True)
class CompleteMomentsConfig(Section):
    """Stage I on the complete moments (issue 26): the gain ceiling (N m/rad and N m s/rad) of a fit whose
    chains are under gravity, where the source's ceiling cannot hold a finger's weight."""

    citation: str
    gain_max: float


@dataclass(frozen=True)
class Stage1Config(Section):
    """Everything Stage I reads from the model file (``[stage1]`` and its sub-tables).  Units: gains N m/rad
    and N m s/rad, alpha 1/s, beta unitless, times s, angles deg where the name says so."""

    citation: str
    gain_min: float
    gain_max: float
    alpha_min: float
    alpha_max: float
    beta_min: float
    beta_max: float
    torque_nmse_tol: float
    rmse_stop_deg: float
    family: str
    substeps: int
    grade_steps: int
    pad_frames: int
    fit_substeps: int
    initial_guess: InitialGuess
    gps: GPSConfig
    onset: OnsetConfig
    lm: LMConfig
    selection: SelectionConfig
    strokes: StrokesConfig
    complete_moments: CompleteMomentsConfig


# identification methods: the source's pattern search and the least-squares solvers of handdyn.stage1.solvers
# (here, without JAX, so that a command checks its options before loading it)
METHODS = ("lm", "gps", "trf")

#: when the least-squares methods search the onset (``[stage1.lm] onset_search``): only for digits whose
#: torque NMSE exceeds the tolerance (SPEC 5.4, the source's rule) or for every digit
ONSET_SEARCHES = ("torque-tolerance", "always")


def _value(tp, v, where: str, file: str):
    """``v`` as the annotated type ``tp``, or a ModelFileError naming ``where``."""
    def bad(what: str):
        return ModelFileError(f"{where}: {what}, got {v!r}", file=file)
    if isinstance(tp, type) and issubclass(tp, Section):
        if not isinstance(v, Mapping):
            raise bad("a table is needed")
        return _parse(tp, v, where, file)
    if tp is bool:
        if not isinstance(v, bool):
            raise bad("true or false is needed")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("an integer is needed")
        return int(v)
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise bad("a finite number is needed")
        return float(v)
    if tp is str:
        if not isinstance(v, str):
            raise bad("a string is needed")
        return v
    if typing.get_origin(tp) is tuple:
        if not isinstance(v, (list, tuple)) or not v:
            raise bad("a non-empty list of numbers is needed")
        return tuple(_value(float, x, f"{where}[{i}]", file) for i, x in enumerate(v))
    raise TypeError(f"no rule for {tp}")   # a field type this module does not know: a bug here


def _parse(cls, table: Mapping, path: str, file: str):
    hints = typing.get_type_hints(cls)
    names = cls._keys()
    unknown = sorted(set(table) - set(names))
    if unknown:
        raise ModelFileError(f"{path}.{unknown[0]}: unknown key (known: {', '.join(names)})", file=file)
    missing = [n for n in names if n not in table]
    if missing:
        raise ModelFileError(f"{path}.{missing[0]}: missing", file=file)
    return cls(**{n: _value(hints[n], table[n], f"{path}.{n}", file) for n in names})


def _check(c: Stage1Config, file: str) -> None:
    def need(ok: bool, key: str, what: str):
        if not ok:
            raise ModelFileError(f"stage1.{key}: {what}", file=file)
    for lo, hi in (("gain_min", "gain_max"), ("alpha_min", "alpha_max"), ("beta_min", "beta_max")):
        need(0 < c[lo] < c[hi], lo, f"must be positive and below {hi} ({c[lo]} vs {c[hi]})")
    need(c.torque_nmse_tol > 0, "torque_nmse_tol", "must be positive")
    for k in ("substeps", "grade_steps", "pad_frames", "fit_substeps"):
        need(c[k] >= 1, k, "must be at least 1")
    need(c.lm.n_starts >= 1 and c.lm.iterations >= 0, "lm.n_starts", "n_starts >= 1 and iterations >= 0 needed")
    need(c.lm.grid_alpha >= 1 and c.lm.grid_beta >= 1, "lm.grid_alpha", "grids need at least one point")
    need(c.lm.equation_error_candidates >= 1, "lm.equation_error_candidates", "must be at least 1")
    need(0 < c.lm.closed_loop.flex_fraction < 1, "lm.closed_loop.flex_fraction", "must lie in (0, 1)")
    need(c.lm.trf.max_evaluations >= 1, "lm.trf.max_evaluations", "must be at least 1")
    need(c.onset.motion_tolerance_deg > 0, "onset.motion_tolerance_deg", "must be positive")
    need(c.onset.min_simulated_frames >= 2, "onset.min_simulated_frames", "must be at least 2")
    need(c.gps.max_iterations >= 0 and c.gps.max_onset_moves >= 0, "gps.max_iterations", "must not be negative")
    need(c.lm.onset_search in ONSET_SEARCHES, "lm.onset_search",
         f"one of {', '.join(repr(v) for v in ONSET_SEARCHES)}, not {c.lm.onset_search!r}")
    need(c.strokes.criterion in ("bic", "aic"), "strokes.criterion", f"'bic' or 'aic', not {c.strokes.criterion!r}")
    need(c.strokes.max_strokes >= 1, "strokes.max_strokes", "must be at least 1")
    # checked against gain_min where it is used (ActuatorIdentifier.config): a model that raises gain_min
    # for its free-motion fits stays loadable
    need(c.complete_moments.gain_max > 0, "complete_moments.gain_max", "must be positive")


def stage1_config(model: ModelParameters | None = None, gain_max: float | None = None) -> Stage1Config:
    """The checked Stage I configuration of ``model`` (default: the bundled model file); ``gain_max``: the
    gains' ceiling (N m/rad, N m s/rad) instead of the model's ``[stage1] gain_max`` (a fit of complete
    moments: ``[stage1.complete_moments] gain_max``), which must exceed ``gain_min``."""
    model = model or load_model()
    file = ", ".join(model.sources)
    cfg = _parse(Stage1Config, model.raw.get("stage1", {}), "stage1", file)
    _check(cfg, file)
    if gain_max is not None:
        if not float(gain_max) > cfg.gain_min:
            raise InputError(f"gain_max {gain_max} must exceed the model's gain_min {cfg.gain_min}")
        cfg = dataclasses.replace(cfg, gain_max=float(gain_max))
    return cfg


__all__ = ["ONSET_SEARCHES", "ClosedLoopStarts", "CompleteMomentsConfig", "GPSConfig", "InitialGuess", "LMConfig", "OnsetConfig", "Section",
           "SelectionConfig", "Stage1Config", "StrokesConfig", "TrustRegionConfig", "stage1_config"]
