"""Study aggregation (source Ch. III): a resumable per-trial results store and the tables built from it.

This module does not know how a trial was fitted: it takes per-trial *records* (JSON-ready dicts) and turns
them into the source's tables.  ``handdyn study`` (the command) produces the records with Stage I, Stage II and
:func:`handdyn.analysis.invariants.trial_invariants`, and stores each as it finishes.

Record schema (keys other than these are kept and ignored here)::

    {
      "name": "s1_o3-screwdriver_r2",          # unique trial name (file stem)
      "status": "ok" | "failed",
      "message": "...",                          # why it failed, or a note
      "labels": {"subject": "s1", "object": "screwdriver", ...},   # any grouping columns (strings)
      "config_hash": "...",                      # fingerprint of the settings that produced it
      "layout": {"chains": ["index", ...], "joints": {"index": ["mcp", "pip", "dip"], ...}},
                                                 # the model's chains and joints (absent: the seed's hand)
      "rmse_deg": {"index_mcp": 1.2, ...},       # Stage I fit RMSE per <chain>_<joint> (deg); null: not fitted
      "invariants": {"angles": {...}, "forces": {...}}              # output of trial_invariants
    }

Store layout: ``OUT/trials/<name>.json``, one file per trial, each written atomically (temporary file in the
same folder, then ``os.replace``), so an interrupted study never leaves a half-written record and a re-run
skips every trial whose record exists with the same ``config_hash`` (failed ones too, unless asked to retry).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write
from ..core.parameters import DIGITS, JOINTS
from ..core.results import jsonable  # noqa: F401  (one JSON conversion for every output)
from ..errors import OutputError

# The source's reference values (Ch. III results; SPEC section 9), for side-by-side reporting.
SOURCE_REFERENCE = {
    "grand_mean_rmse_deg": {"grasp": 2.25, "enslaving": 1.24},
    "n_invariants": {"angles": {"grasp": [1.0, 0.0], "enslaving": [1.09, 0.30]},
                     "forces": {"grasp": [3.0, 1.61], "enslaving": [3.09, 1.45]}},
    "mean_abs_r": {"angles": {"grasp": [0.96, 0.02], "enslaving": [0.48, 0.29]},
                   "forces": {"grasp": [0.65, 0.25], "enslaving": [0.27, 0.22]}},
    "pvaf_leading3_percent": {"angles": [99.88, 0.14], "forces": [98.79, 1.44], "minimum": 94.0},
    "citation": "Li 2009 dissertation Ch. III, Tables 3.1-3.2 and Results text (mean, SD)",
}

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as strict JSON (NaN -> null) to ``path`` atomically (:func:`handdyn.core.atomic.atomic_write`)."""
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False, sort_keys=False)
    return atomic_write(path, text)


def config_fingerprint(config: Mapping[str, Any]) -> str:
    """Short sha256 of the canonical JSON of ``config`` (the settings a record depends on)."""
    text = json.dumps(jsonable(config), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class TrialStore:
    """Resumable per-trial records in ``root/trials/`` (one JSON per trial, atomic writes).

    ``config_hash``: records made under other settings are stale and not counted as done.
    ``retry_failed``: treat failed records as not done.
    """

    def __init__(self, root: str | Path, config_hash: str | None = None, retry_failed: bool = False):
        self.root = Path(root)
        self.folder = self.root / "trials"
        self.config_hash = config_hash
        self.retry_failed = retry_failed

    @staticmethod
    def key(name: str) -> str:
        """File-system-safe file stem for a trial name."""
        key = _SAFE.sub("_", str(name)).strip("._")
        if not key:
            raise OutputError(f"trial name {name!r} gives an empty file name")
        return key

    def path(self, name: str) -> Path:
        return self.folder / f"{self.key(name)}.json"

    def load(self, name: str) -> dict | None:
        """The stored record of ``name``, or None if there is none (an unreadable file counts as none)."""
        from ..core.io import loads_strict_json
        from ..errors import InputError

        p = self.path(name)
        try:
            # strict: a record with NaN/Infinity tokens or duplicated keys was not written by us; redo the trial
            rec = loads_strict_json(p.read_text(encoding="utf-8"), p)
        except FileNotFoundError:
            return None
        except (InputError, UnicodeDecodeError, OSError):
            return None
        return rec if isinstance(rec, dict) else None

    def is_done(self, name: str) -> bool:
        rec = self.load(name)
        if rec is None or rec.get("name") != name:
            return False
        if self.config_hash is not None and rec.get("config_hash") != self.config_hash:
            return False
        if self.retry_failed and rec.get("status") != "ok":
            return False
        return rec.get("status") in ("ok", "failed")

    def pending(self, names: Iterable[str]) -> list[str]:
        """The names (in order) that still have to be run."""
        names = list(names)
        keys = [self.key(n) for n in names]
        if len(set(keys)) != len(keys):
            dup = sorted({k for k in keys if keys.count(k) > 1})
            raise OutputError(f"trial names collide in the results store: {dup}")
        return [n for n in names if not self.is_done(n)]

    def save(self, record: Mapping[str, Any]) -> Path:
        """Store a record (needs ``name`` and ``status``); stamps ``config_hash`` if the store has one."""
        if "name" not in record or record.get("status") not in ("ok", "failed"):
            raise ValueError("a record needs a 'name' and a 'status' of 'ok' or 'failed'")
        rec = dict(record)
        if self.config_hash is not None:
            rec["config_hash"] = self.config_hash
        return atomic_write_json(self.path(rec["name"]), rec)

    def records(self, names: Iterable[str] | None = None) -> list[dict]:
        """Stored records (of ``names`` in order, or all in file order), skipping unreadable files."""
        if names is not None:
            out = [self.load(n) for n in names]
            return [r for r in out if r is not None]
        if not self.folder.is_dir():
            return []
        out = []
        for p in sorted(self.folder.glob("*.json")):
            try:
                out.append(json.loads(p.read_text(encoding="utf-8")))
            except (json.JSONDecodeError, UnicodeDecodeError, OSError):
                continue
        return out


# --------------------------------------------------------------------------------------------------------
# tables

def _label(rec: Mapping, column: str):
    labels = rec.get("labels") or {}
    return labels.get(column, rec.get(column))


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def per_trial_table(records: Sequence[Mapping], group: str = "movement", subject: str = "subject",
                    n_components: int = 3) -> pd.DataFrame:
    """One row per record: ``name, status, <group>, <subject>, rmse_grand_deg``, and for each level present
    (``angles``, ``forces``): ``n_invariants_<level>``, ``knee_found_<level>``, ``pvaf<i>_<level>`` for the
    first ``n_components``, ``pvaf_leading_<level>`` (their sum, percent), ``mean_abs_r_<level>``."""
    rows = []
    for rec in records:
        row: dict[str, Any] = {"name": rec.get("name"), "status": rec.get("status"),
                               group: _label(rec, group), subject: _label(rec, subject)}
        rmse = rec.get("rmse_deg") or {}
        vals = [_num(v) for v in rmse.values()]
        vals = [v for v in vals if math.isfinite(v)]
        row["rmse_grand_deg"] = float(np.mean(vals)) if vals else float("nan")
        for level, inv in (rec.get("invariants") or {}).items():
            pv = [_num(v) for v in inv.get("pvaf", [])]
            row[f"n_invariants_{level}"] = _num(inv.get("n_invariants"))
            row[f"knee_found_{level}"] = inv.get("knee_found")
            for i in range(n_components):
                row[f"pvaf{i + 1}_{level}"] = pv[i] if i < len(pv) else float("nan")
            row[f"pvaf_leading_{level}"] = float(np.nansum(pv[:n_components])) if pv else float("nan")
            row[f"mean_abs_r_{level}"] = _num(inv.get("mean_abs_r"))
        rows.append(row)
    return pd.DataFrame(rows)


def _ok(records: Sequence[Mapping]) -> list[Mapping]:
    return [r for r in records if r.get("status") == "ok"]


def record_layout(rec: Mapping) -> tuple[list[str], dict[str, list[str]]]:
    """(chain names, {chain: its joint names}) of a study record: its ``layout`` (any model's chains), or the
    seed's four fingers x MCP, PIP, DIP for records written before records carried one."""
    lay = rec.get("layout")
    if lay:
        return list(lay["chains"]), {c: list(j) for c, j in lay["joints"].items()}
    return list(DIGITS), {d: list(JOINTS) for d in DIGITS}


def _study_layout(records: Sequence[Mapping]) -> tuple[list[str], list[str]]:
    """The chains and the joint names (union, first-seen order) of a study's records."""
    chains: dict[str, None] = {}
    joints: dict[str, None] = {}
    for r in records:
        cs, js = record_layout(r)
        for c in cs:
            chains.setdefault(c)
            for j in js.get(c, []):
                joints.setdefault(j)
    return list(chains), list(joints)


def rmse_table(records: Sequence[Mapping], group: str = "movement") -> pd.DataFrame:
    """Table 3.1, tidy: per group, joint (distal first, as the source prints DIP, PIP, MCP) and digit (chain),
    the mean, SD and count of the per-trial RMSE (deg) over the successful records.  The chains and joints
    are the records' own (:func:`record_layout`); a joint a chain does not have gets no row.  Columns:
    ``<group>, joint, digit, mean_deg, sd_deg, n``."""
    rows = []
    recs = _ok(records)
    chains, joints = _study_layout(recs)
    has = {(c, j) for r in recs for c, js in record_layout(r)[1].items() for j in js}
    groups = sorted({str(_label(r, group)) for r in recs})
    for g in groups:
        sub = [r for r in recs if str(_label(r, group)) == g]
        for joint in reversed(joints):
            for digit in chains:
                if (digit, joint) not in has:
                    continue
                v = np.array([_num((r.get("rmse_deg") or {}).get(f"{digit}_{joint}")) for r in sub])
                v = v[np.isfinite(v)]
                rows.append({group: g, "joint": joint.upper(), "digit": digit,
                             "mean_deg": float(v.mean()) if v.size else float("nan"),
                             "sd_deg": float(v.std(ddof=1)) if v.size > 1 else float("nan"), "n": int(v.size)})
    return pd.DataFrame(rows, columns=[group, "joint", "digit", "mean_deg", "sd_deg", "n"])


def _fmt(mean: float, sd: float, digits: int = 2) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f}({sd:.{digits}f})" if math.isfinite(sd) else f"{mean:.{digits}f}"


def format_rmse_table(tidy: pd.DataFrame, group: str = "movement") -> pd.DataFrame:
    """Table 3.1 laid out as the source prints it: rows (group, joint), columns the digits (chains; the
    seed's named ``digit 2 (index)`` ... as in the source), cells ``mean(SD)`` in degrees."""
    out = tidy.assign(cell=[_fmt(m, s) for m, s in zip(tidy.mean_deg, tidy.sd_deg)])
    wide = out.pivot_table(index=[group, "joint"], columns="digit", values="cell", aggfunc="first", sort=False)
    # the chains in the model's order: rows run joint by joint, distal first, each joint's chains in order;
    # reading the joints from the proximal end lists every chain in order
    order: dict[str, None] = {}
    for joint in reversed(list(dict.fromkeys(tidy["joint"]))):
        for d in tidy.loc[tidy["joint"] == joint, "digit"]:
            order.setdefault(d)
    wide = wide[[d for d in order if d in wide.columns]]
    wide.columns = [f"digit {DIGITS.index(d) + 2} ({d})" if d in DIGITS else d for d in wide.columns]
    return wide.reset_index().fillna("-")


def invariants_table(records: Sequence[Mapping], group: str = "movement") -> pd.DataFrame:
    """Table 3.2 (and the correlation and PVAF summaries of the Results text): per group the mean and SD over
    successful trials of the number of invariants, the leading-3 PVAF (percent) and the mean |r| across
    digits, for angles and forces; ``n`` trials."""
    df = per_trial_table(_ok(records), group=group)
    rows = []
    if df.empty:
        return pd.DataFrame(columns=[group, "n"])
    for g, sub in df.groupby(group, sort=True):
        row: dict[str, Any] = {group: g, "n": len(sub)}
        for level in ("angles", "forces"):
            for stat in ("n_invariants", "pvaf_leading", "mean_abs_r"):
                col = f"{stat}_{level}"
                if col in sub:
                    v = sub[col].astype(float)
                    row[f"{col}_mean"] = float(v.mean())
                    row[f"{col}_sd"] = float(v.std(ddof=1)) if v.notna().sum() > 1 else float("nan")
        row["rmse_grand_deg_mean"] = float(sub["rmse_grand_deg"].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def format_invariants_table(table: pd.DataFrame, group: str = "movement") -> pd.DataFrame:
    """Table 3.2 as printed: ``<group> (n=..)``, joint angle and muscle-tendon force as ``mean(SD)``."""
    rows = []
    for _, r in table.iterrows():
        row = {group: f"{r[group]} (n={int(r['n'])})"}
        for level, label in (("angles", "joint angle"), ("forces", "muscle-tendon force")):
            if f"n_invariants_{level}_mean" in r:
                row[label] = _fmt(r[f"n_invariants_{level}_mean"], r[f"n_invariants_{level}_sd"])
        rows.append(row)
    return pd.DataFrame(rows)


def pvaf_by_group(records: Sequence[Mapping], group: str = "movement") -> dict[str, dict[str, np.ndarray]]:
    """Input of :func:`handdyn.analysis.figures.pvaf_figure` (Fig. 3.6): ``{level: {group value: array
    (n_trials, n_components)}}`` of PVAF (percent) over the successful records; shorter PVAF vectors (fewer
    components, e.g. an absent joint) are padded with NaN."""
    out: dict[str, dict[str, np.ndarray]] = {}
    recs = _ok(records)
    for level in ("angles", "forces"):
        groups: dict[str, list[list[float]]] = {}
        for r in recs:
            inv = (r.get("invariants") or {}).get(level)
            if inv:
                groups.setdefault(str(_label(r, group)), []).append([_num(v) for v in inv.get("pvaf", [])])
        if groups:
            out[level] = {}
            for g in sorted(groups):
                rows = groups[g]
                k = max(len(x) for x in rows)
                out[level][g] = np.array([x + [float("nan")] * (k - len(x)) for x in rows])
    return out


def study_anova(records: Sequence[Mapping], group: str = "movement", subject: str | None = "subject",
                n_components: int = 3) -> pd.DataFrame:
    """ANOVA (:func:`handdyn.analysis.invariants.anova`, statsmodels OLS, type II) of ``group`` and ``subject``
    on the leading-``n_components`` PVAF and on the number of invariants, for each level present."""
    from .invariants import anova

    df = per_trial_table(_ok(records), group=group, subject=subject or "subject", n_components=n_components)
    responses = [c for level in ("angles", "forces") for c in (f"pvaf_leading_{level}", f"n_invariants_{level}")
                 if c in df.columns]
    if not responses or df.empty:
        return pd.DataFrame(columns=["response", "term", "df", "sum_sq", "mean_sq", "F", "p", "n", "note"])
    return anova(df, responses, group=group, subject=subject)


def study_summary(records: Sequence[Mapping], group: str = "movement", subject: str | None = "subject") -> dict:
    """JSON-ready digest of a study for ``summary.json``: counts (ok/failed, with the failure messages),
    Table 3.1 (tidy), Table 3.2 with the PVAF and correlation summaries, the ANOVA and the source's reference
    values for comparison."""
    ok = _ok(records)
    failed = [{"name": r.get("name"), "message": r.get("message")} for r in records if r.get("status") != "ok"]
    return jsonable({
        "group_column": group,
        "subject_column": subject,
        "n_trials": len(records),
        "n_ok": len(ok),
        "failed": failed,
        "table_3_1_rmse_deg": rmse_table(records, group).to_dict(orient="records"),
        "table_3_2_invariants": invariants_table(records, group).to_dict(orient="records"),
        "anova": study_anova(records, group, subject).to_dict(orient="records"),
        "source_reference": SOURCE_REFERENCE,
    })
