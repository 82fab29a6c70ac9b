"""The model-parameter file: every constant of the model, with its citation, overridable by the user.

The defaults live in ``handdyn/data/model.toml``.  A user file is deep-merged over them (only the keys it
names change).  Validation is strict: every table that holds numbers must carry a ``citation`` string, and
lengths, radii, densities and cut-offs must be positive and finite.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from ..errors import ModelFileError
from .layout import SEED_LAYOUT

# The seed hand's layout (handdyn.core.layout.SEED_LAYOUT): the default wherever a model's layout is not given.
DIGITS: tuple[str, ...] = SEED_LAYOUT.chains
JOINTS: tuple[str, ...] = SEED_LAYOUT.joints[0]
JOINT_COLUMNS: tuple[str, ...] = SEED_LAYOUT.all_columns


#: Model files shipped with handdyn, loadable by name wherever a model file is taken (``--model whole-hand``,
#: ``load_model("whole-hand")``, ``handdyn.load_hand_model("whole-hand")``).
BUNDLED_MODELS: dict[str, str] = {"whole-hand": "data/whole_hand.toml"}


def bundled_model_path(name: str) -> Path:
    """The path of a bundled model file (:data:`BUNDLED_MODELS`), e.g. ``bundled_model_path("whole-hand")``."""
    if name not in BUNDLED_MODELS:
        raise ModelFileError(f"no bundled model named {name!r}", file=name,
                             hint="bundled models: " + ", ".join(BUNDLED_MODELS))
    return Path(str(resources.files("handdyn").joinpath(BUNDLED_MODELS[name])))


def resolve_model_path(path: str | Path) -> Path:
    """``path`` as a file path, or the bundled model of that name (:data:`BUNDLED_MODELS`) when ``path`` is
    exactly such a name and no file of that name exists (a file always wins)."""
    p = Path(path)
    if str(path) in BUNDLED_MODELS and not p.exists():
        return bundled_model_path(str(path))
    return p


def _default_text() -> str:
    return resources.files("handdyn").joinpath("data/model.toml").read_text(encoding="utf-8")


def _merge(base: dict, over: Mapping, path: str, file: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        where = f"{path}.{key}" if path else key
        if isinstance(value, Mapping):
            if key in out and not isinstance(out[key], dict):
                raise ModelFileError(f"'{where}' must be a value, not a table", file=file)
            out[key] = _merge(out.get(key, {}), value, where, file)
        else:
            if isinstance(out.get(key), dict):
                raise ModelFileError(f"'{where}' must be a table, not a value", file=file)
            out[key] = value
    return out


def declares_chains(over: Mapping) -> bool:
    """True when a user's file (or overrides mapping) declares chains of its own: a ``[chains.<name>]`` table
    that lists ``joints``.  Such a file declares the whole hand: its chains *replace* the default model's
    (the seed's four fingers) instead of being merged with them.  Chain tables without ``joints`` amend the
    default chain of that name (``enabled = false``, a changed number), as every other table is merged."""
    chains = over.get("chains")
    return isinstance(chains, Mapping) and any(isinstance(t, Mapping) and "joints" in t for t in chains.values())


def _merge_file(base: dict, over: Mapping, file: str) -> dict:
    """``over`` deep-merged over ``base`` (:func:`_merge`), except that a file declaring chains of its own
    (:func:`declares_chains`) replaces the ``[chains]`` of ``base``."""
    if declares_chains(over):
        base = {k: v for k, v in base.items() if k != "chains"}
    return _merge(base, over, "", file)


def _has_numbers(table: Mapping) -> bool:
    return any(isinstance(v, (int, float, list)) and not isinstance(v, bool) for v in table.values())


def _check_citations(table: Mapping, path: str, file: str) -> None:
    if _has_numbers(table):
        cit = table.get("citation")
        if not isinstance(cit, str) or not cit.strip():
            raise ModelFileError(f"table '{path or '(top)'}' has numbers but no 'citation' field",
                                 file=file, hint="every value needs its source")
    for key, value in table.items():
        if isinstance(value, Mapping):
            _check_citations(value, f"{path}.{key}" if path else key, file)


def _positive_list(table: Mapping, key: str, n: int, path: str, file: str, below: float | None = None) -> list[float]:
    vals = table.get(key)
    if not isinstance(vals, list) or len(vals) != n:
        raise ModelFileError(f"'{path}.{key}' must be a list of {n} numbers", file=file)
    out = []
    for i, v in enumerate(vals):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ModelFileError(f"'{path}.{key}[{i}]' = {v!r} must be a positive finite number", file=file)
        if below is not None and v >= below:
            raise ModelFileError(f"'{path}.{key}[{i}]' = {v!r} must be below {below:g}", file=file,
                                 hint="a fraction of the hand length")
        out.append(float(v))
    return out


def _positive(table: Mapping, key: str, path: str, file: str, below: float | None = None) -> float:
    v = table.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ModelFileError(f"'{path}.{key}' = {v!r} must be a positive finite number", file=file)
    if below is not None and v >= below:
        raise ModelFileError(f"'{path}.{key}' = {v!r} must be below {below:g}", file=file,
                             hint="an implausible value: a unit mix-up?")
    return float(v)


# Sanity ceilings (not physiology): values at or above these are unit mix-ups or typos.  Tissue densities
# are about 1e3 kg/m^3; a phalanx or a radius is a fraction of the hand length; resampling far above the
# glove/camera rates (<= 1 kHz) would only allocate huge arrays.
_CEILING = {"density_kg_m3": 2.0e4, "breadth_to_length_ratio": 2.0, "resample_hz": 1.0e4, "max_hold_s": 10.0}


@dataclass(frozen=True)
class ModelParameters:
    """All model constants (SI units unless a key names another).  Immutable; build with :func:`load_model`."""

    raw: dict = field(repr=False)
    sources: tuple[str, ...] = ("<default>",)

    def section(self, name: str) -> dict:
        """A deep copy of the top-level table ``name`` (empty dict if absent)."""
        return copy.deepcopy(self.raw.get(name, {}))

    # --- typed views used throughout -------------------------------------------------------------
    @property
    def density(self) -> float:
        """Segment density (kg/m^3)."""
        return float(self.raw["anthropometry"]["density_kg_m3"])

    def length_fractions(self) -> list[list[float]]:
        """Phalanx length / hand length, shape (4 digits, 3 segments: proximal, middle, distal)."""
        t = self.raw["anthropometry"]["segment_length_fraction"]
        return [list(map(float, t[d])) for d in DIGITS]

    def radius_fractions(self) -> list[list[float]]:
        """Segment end radius / hand length at MCP, PIP, DIP and tip, shape (4, 4)."""
        t = self.raw["anthropometry"]["radius_fraction"]
        return [list(map(float, t[d])) for d in DIGITS]

    @property
    def preprocessing(self) -> dict:
        return self.section("preprocessing")

    @property
    def phase_cut(self) -> dict:
        return self.section("phase_cut")


def _validate(raw: dict, file: str) -> None:
    _check_citations(raw, "", file)
    a = raw.get("anthropometry")
    if not isinstance(a, dict):
        raise ModelFileError("missing table 'anthropometry'", file=file)
    for key in ("density_kg_m3", "breadth_to_length_ratio"):
        _positive(a, key, "anthropometry", file, below=_CEILING[key])
    for d in DIGITS:
        _positive_list(a.get("segment_length_fraction", {}), d, 3, "anthropometry.segment_length_fraction", file,
                       below=1.0)
        _positive_list(a.get("radius_fraction", {}), d, 4, "anthropometry.radius_fraction", file, below=1.0)
    p = raw.get("preprocessing", {})
    for key in ("resample_hz", "lowpass_hz", "max_hold_s"):
        _positive(p, key, "preprocessing", file, below=_CEILING.get(key))
    if p["lowpass_hz"] >= p["resample_hz"] / 2:
        raise ModelFileError("'preprocessing.lowpass_hz' must be below half of 'resample_hz'", file=file)


def load_model(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> ModelParameters:
    """Load the default model, deep-merge a user TOML file and/or a mapping over it, and validate.  ``path``
    may name a bundled model file instead (:data:`BUNDLED_MODELS`: ``"whole-hand"``).

    The one exception to the deep merge: a file (or mapping) that declares chains of its own (a
    ``[chains.<name>]`` table with ``joints``) replaces the default chains (:func:`declares_chains`).

    Raises :class:`~handdyn.errors.ModelFileError` naming the file and key for any problem.
    """
    raw = tomllib.loads(_default_text())
    sources = ["<default>"]
    if path is not None:
        p = resolve_model_path(path)
        try:
            text = p.read_bytes().decode("utf-8")
        except FileNotFoundError:
            raise ModelFileError("model file not found", file=p) from None
        except UnicodeDecodeError as e:
            raise ModelFileError(f"not UTF-8 text (byte {e.start})", file=p) from None
        except OSError as e:
            raise ModelFileError(f"cannot read model file: {e.strerror}", file=p) from None
        try:
            user = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ModelFileError(f"invalid TOML: {e}", file=p) from None
        raw = _merge_file(raw, user, str(p))
        sources.append(str(p))
        _validate(raw, str(p))
    if overrides:
        raw = _merge_file(raw, overrides, "<overrides>")
        sources.append("<overrides>")
        _validate(raw, "<overrides>")
    if path is None and not overrides:
        _validate(raw, "<default>")
    return ModelParameters(raw=raw, sources=tuple(sources))
