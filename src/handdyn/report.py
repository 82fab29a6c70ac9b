"""Self-contained HTML reports of results folders (inverse, fit, forces, montecarlo, study, demo).

One HTML file, no network: figures are embedded as base64 PNG, tables as HTML, the settings and versions
from every ``summary.json``, and an animation of the four digits in their flexion planes (measured vs
simulated where a fit exists) drawn on a canvas by a small inline script.  Only regular files *inside* the
results folder are read (symbolic links or paths that leave it are skipped), and nothing from them is
executed: JSON is parsed strictly and CSV cells are HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np
import pandas as pd

from .core.parameters import DIGITS, JOINTS, load_model
from .errors import InputError

MAX_TABLE_ROWS = 60
MAX_ANIM_FRAMES = 240


def _inside(root: Path, p: Path) -> bool:
    try:
        rp = p.resolve(strict=True)
    except OSError:
        return False
    return (rp == root or root in rp.parents) and rp.is_file() and not p.is_symlink()


def _read_json(root: Path, p: Path) -> dict | None:
    if not _inside(root, p):
        return None
    from .core.io import read_text, loads_strict_json

    obj = loads_strict_json(read_text(p), p)
    return obj if isinstance(obj, dict) else None


def _status_rows(summary: dict) -> list[tuple[str, str, str, bool]]:
    """(what, status, detail, ok) rows of the numerical outcome recorded in a summary.json: per digit for a
    fit, per digit frame counts for forces, per setting sample-frame counts for montecarlo, per trial for a
    study or a folder fit.  A row is not ok when the computation failed, diverged or was infeasible."""
    rows = []

    def _d(x):
        return x if isinstance(x, dict) else {}

    if "success" in summary:
        rows.append(("overall", "ok" if summary["success"] is True else "FAILED",
                     str(summary.get("message", "")), summary["success"] is True))
    for d, f in _d(summary.get("digits")).items():          # fit: one row per fitted digit
        f = _d(f)
        rmse = _d(f.get("rmse_deg"))
        finite = bool(rmse) and all(isinstance(v, (int, float)) for v in rmse.values())
        ok = f.get("success") is True and finite
        detail = str(f.get("message", ""))
        if not finite:
            detail = "non-finite angle error (the simulation diverged); " + detail
        rows.append((f"digit {d}", str(f.get("status", "?")), detail, ok))
    for d in summary.get("not_fitted") or []:                # fit: digits not fitted (a choice, not a fault)
        reasons = _d(_d(summary.get("selection")).get(d)).get("reasons") or []
        rows.append((f"digit {d}", "not fitted", "; ".join(map(str, reasons)), True))
    for d, counts in _d(summary.get("status_counts_per_digit")).items():   # forces: frames per status
        counts = _d(counts)
        bad = {k: v for k, v in counts.items() if k != "optimal" and v}
        rows.append((f"digit {d} frames", "optimal" if not bad else "; ".join(f"{k}: {v}" for k, v in bad.items()),
                     f"{counts.get('optimal', 0)} optimal of {sum(v for v in counts.values() if isinstance(v, int))}",
                     not bad))
    for k, res in _d(summary.get("results")).items():        # montecarlo: sample-frames per setting
        counts = _d(_d(res).get("status_counts"))
        if counts:
            bad = {a: b for a, b in counts.items() if a != "optimal" and b}
            rows.append((f"{k} sample-frames", "optimal" if not bad else "; ".join(f"{a}: {b}" for a, b in bad.items()),
                         f"{counts.get('optimal', 0)} optimal", not bad))
        fail = _d(_d(res).get("failures"))
        if fail:                                             # montecarlo: samples (hands) the statistics use
            n_bad = fail.get("samples_with_failed_frames") or 0
            times = fail.get("failure_time_s") or {}
            when = f"; failures at t = {times.get('first')}-{times.get('last')} s" if times else ""
            rows.append((f"{k} samples", "complete" if not n_bad else f"{n_bad} with failed frames",
                         f"statistics over {fail.get('samples_used_by_statistics')} of {fail.get('n_samples')} "
                         f"samples{when}", not n_bad))
    for name, msg in _d(summary.get("failed")).items():      # study: failed trials
        rows.append((f"trial {name}", "failed", str(msg), False))
    for name, msg in _d(summary.get("extra_failed")).items():  # study: opt-in analyses that could not be made
        rows.append((f"analysis {name}", "failed", str(msg), False))
    for name, msg in _d(summary.get("skipped")).items():     # folder fit: skipped trials
        rows.append((f"trial {name}", "skipped", str(msg), False))
    return rows


def _status_html(summary: dict) -> str:
    rows = _status_rows(summary)
    if not rows:
        return ""
    n_bad = sum(not ok for *_, ok in rows)
    head = ("<h3>numerical status" + (f" — <span class='bad'>{n_bad} not ok</span>" if n_bad else " — all ok")
            + "</h3><table class='numstatus'><tr><th>what</th><th>status</th><th>detail</th></tr>")
    body = "".join(f"<tr class='{'ok' if ok else 'bad'}'><td>{html.escape(w)}</td><td>{html.escape(st)}</td>"
                   f"<td>{html.escape(det)}</td></tr>" for w, st, det, ok in rows)
    return head + body + "</table>"


def _table_html(df: pd.DataFrame, caption: str) -> str:
    note = ""
    if len(df) > MAX_TABLE_ROWS:
        note = f"<p class='note'>{len(df)} rows; first {MAX_TABLE_ROWS} shown, column statistics below.</p>"
        stats = df.describe().T[["mean", "std", "min", "max"]]
        return (f"<h4>{html.escape(caption)}</h4>{note}"
                + df.head(MAX_TABLE_ROWS).to_html(index=False, float_format=lambda x: f"{x:.4g}", border=0)
                + stats.to_html(float_format=lambda x: f"{x:.4g}", border=0))
    return f"<h4>{html.escape(caption)}</h4>" + df.to_html(index=False, float_format=lambda x: f"{x:.4g}", border=0)


def _segment_lengths(summary: dict) -> dict[str, np.ndarray] | None:
    """{chain: its segment lengths (m), proximal first} from a summary's ``segments`` (any model's chains, in
    the model's order), or the seed's fingers from the hand length of older summaries."""
    seg = summary.get("segments")
    if isinstance(seg, dict) and seg:
        try:
            return {c: np.array([float(v["length_m"]) for v in segs.values()]) for c, segs in seg.items()}
        except (AttributeError, KeyError, TypeError, ValueError):
            pass
    hl = (summary.get("input") or {}).get("hand_length_mm")
    if isinstance(hl, (int, float)) and hl > 0:
        return dict(zip(DIGITS, np.asarray(load_model().length_fractions()) * hl * 1e-3))
    return None


def _chain_columns(df: pd.DataFrame, chain: str, n_joints: int, prefix: str = "") -> list[str] | None:
    """The angle columns of ``chain`` (``<prefix><chain>_<joint>``, in the file's order) when the file has
    exactly one per joint; the seed's ``<chain>_mcp|pip|dip`` first (a chain named like another's prefix
    cannot take its columns then)."""
    seed = [f"{prefix}{chain}_{j}" for j in JOINTS]
    if n_joints == len(JOINTS) and all(c in df.columns for c in seed):
        return seed
    head = f"{prefix}{chain}_"
    cols = [c for c in df.columns if c.startswith(head) and "_" not in c[len(head):]]
    return cols if len(cols) == n_joints else None


def _angles(df: pd.DataFrame, lengths: dict[str, np.ndarray], prefix: str = "") -> dict[str, np.ndarray] | None:
    """{chain: angles (n, J) rad} of every chain of ``lengths`` the file has all joints of; None if none."""
    out = {}
    for c, L in lengths.items():
        cols = _chain_columns(df, c, len(L), prefix)
        if cols is not None:
            out[c] = np.radians(df[cols].to_numpy(float))
    return out or None


def _positions(theta: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Joint and tip positions (n, J + 1, 2) of a chain drawn in the plane of its joint angles (n, J) rad:
    exact for a planar chain (the seed's fingers), a schematic for one with non-parallel axes."""
    phi = np.cumsum(theta, axis=-1)
    seg = np.stack([lengths * np.cos(phi), -lengths * np.sin(phi)], axis=-1)
    pts = np.cumsum(seg, axis=-2)
    return np.concatenate([np.zeros_like(pts[..., :1, :]), pts], axis=-2)


def _animation_data(folder: Path, root: Path, summary: dict) -> dict | None:
    lengths = _segment_lengths(summary)
    if lengths is None:
        return None
    series = {}
    for name, label, prefix in (("angles.csv", "measured", ""), ("simulated.csv", "simulated", ""),
                                ("simulated.csv", "measured", "measured_")):
        p = folder / name
        if not _inside(root, p):
            continue
        try:
            df = pd.read_csv(p)
            th = _angles(df, lengths, prefix)
            if th is None or "time" not in df or label in series:
                continue
            t = df["time"].to_numpy(float)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError, TypeError):
            continue  # a damaged file: its table says "not shown", and it gives no animation
        if not (all(np.isfinite(v).all() for v in th.values()) and np.isfinite(t).all()) or t.size < 2 \
                or (np.diff(t) <= 0).any():
            continue
        series[label] = (t, th)
    if not series:
        return None
    # the chains every series has, in the model's order
    chains = [c for c in lengths if all(c in th for _, th in series.values())]
    if not chains:
        return None
    t_all = series[next(iter(series))][0]
    step = max(1, int(np.ceil(len(t_all) / MAX_ANIM_FRAMES)))
    frames_t = t_all[::step]
    out = {"time": np.round(frames_t, 4).tolist(), "digits": chains, "series": {}}
    for label, (t, th) in series.items():
        per = []
        for c in chains:
            thi = np.stack([np.interp(frames_t, t, th[c][:, k]) for k in range(th[c].shape[1])], -1)
            per.append(np.round(_positions(thi, lengths[c]) * 1e3, 2))     # mm, (frames, J + 1, 2)
        out["series"][label] = [[per[i][f].tolist() for i in range(len(chains))] for f in range(frames_t.size)]
    return out


_JS = r"""
(function(){
  const data = JSON.parse(document.getElementById('anim-data').textContent);
  const cv = document.getElementById('anim'); const ctx = cv.getContext('2d');
  const status = document.getElementById('anim-frame');
  const colors = {measured: '#1f77b4', simulated: '#d62728'};
  const n = data.time.length; let k = 0; let last = 0;
  const W = cv.width / Math.max(data.digits.length, 1), H = cv.height, scale = 1.6;
  function draw(){
    ctx.clearRect(0, 0, cv.width, cv.height);
    data.digits.forEach(function(d, i){
      const ox = i * W + 20, oy = 40;
      ctx.fillStyle = '#333'; ctx.font = '14px sans-serif'; ctx.fillText(d, ox, 20);
      Object.keys(data.series).sort().forEach(function(lab){   // 'measured' under 'simulated'
        const pts = data.series[lab][k][i];
        ctx.strokeStyle = colors[lab] || '#555'; ctx.lineWidth = lab === 'measured' ? 8 : 3; ctx.beginPath();
        pts.forEach(function(p, j){ const x = ox + p[0] * scale, y = oy - p[1] * scale;
          if (j === 0) ctx.moveTo(x, y); else ctx.lineTo(x, y); });
        ctx.stroke();
      });
    });
    ctx.fillStyle = '#333'; ctx.fillText('t = ' + data.time[k].toFixed(3) + ' s', 10, H - 10);
    status.textContent = String(k); status.setAttribute('data-frame', String(k));
  }
  function tick(ts){ if (ts - last > 1000 / 30) { last = ts; k = (k + 1) % n; draw(); } requestAnimationFrame(tick); }
  draw(); requestAnimationFrame(tick);
})();
"""

_CSS = """body{font-family:sans-serif;margin:2em;max-width:1400px;color:#222}
table{border-collapse:collapse;font-size:12px;margin:0.5em 0}td,th{padding:2px 6px;border-bottom:1px solid #ddd}
img{max-width:100%;border:1px solid #eee}pre{background:#f6f6f6;padding:1em;overflow:auto;font-size:12px}
.note{color:#666;font-size:12px}section{border-top:2px solid #ccc;margin-top:2em}
.bad{background:#fdd;color:#900;font-weight:bold}tr.ok td:nth-child(2){color:#070}"""


def _section(folder: Path, root: Path, depth: int = 0) -> tuple[str, dict | None]:
    summary = _read_json(root, folder / "summary.json") or {}
    rel = folder.relative_to(root).as_posix() or "."
    parts = [f"<section><h2>{html.escape(rel)} — {html.escape(str(summary.get('command', 'results')))}</h2>"]
    for key in ("status", "message"):
        if key in summary:
            parts.append(f"<p><b>{key}:</b> {html.escape(str(summary[key]))}</p>")
    parts.append(_status_html(summary))
    for png in sorted(folder.glob("*.png")):
        if _inside(root, png):
            b64 = base64.b64encode(png.read_bytes()).decode("ascii")
            parts.append(f"<figure><img alt='{html.escape(png.name)}' src='data:image/png;base64,{b64}'>"
                         f"<figcaption>{html.escape(png.name)}</figcaption></figure>")
    for csv in sorted(folder.glob("*.csv")):
        if _inside(root, csv):
            try:
                parts.append(_table_html(pd.read_csv(csv), csv.name))
            except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as e:
                parts.append(f"<p class='note'>{html.escape(csv.name)}: not shown ({html.escape(str(e))})</p>")
    if summary:
        parts.append("<details><summary>settings, versions and checksums (summary.json)</summary><pre>"
                     + html.escape(json.dumps(summary, indent=2)) + "</pre></details>")
    anim = _animation_data(folder, root, summary) if summary else None
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")):
        text, sub_anim = _section(sub, root, depth + 1)
        parts.append(text)
        if anim is None and sub_anim is not None:
            anim = sub_anim
        elif anim is not None and sub_anim is not None and "simulated" in sub_anim["series"] \
                and "simulated" not in anim["series"]:
            anim = sub_anim
    parts.append("</section>")
    return "\n".join(parts), anim


def build_report(folder: str | Path) -> str:
    """The HTML text of the report of a results folder (recursing into result sub-folders)."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError("not a results folder", file=root)
    root = root.resolve()
    if not any(root.rglob("summary.json")):
        raise InputError("no summary.json found: not a handdyn results folder", file=root)
    body, anim = _section(root, root)
    from . import __version__

    anim_html = ""
    if anim is not None:
        legend = " vs ".join(anim["series"])
        width = max(1200, 300 * len(anim["digits"]))
        anim_html = ("<section><h2>Digits in their flexion planes (" + html.escape(legend) + ")</h2>"
                     f"<canvas id='anim' width='{width}' height='330'></canvas>"
                     "<p class='note'>frame <span id='anim-frame' data-frame='-1'>-</span>; each chain's first "
                     "joint at the origin, flexion turns it down; blue measured, red simulated.  Each chain is "
                     "drawn in the plane of its joint angles: exact for planar chains (the seed's fingers), a "
                     "schematic for a chain with non-parallel axes.</p>"
                     "<script type='application/json' id='anim-data'>" + json.dumps(anim) + "</script>"
                     "<script>" + _JS + "</script></section>")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>handdyn report</title>"
            f"<style>{_CSS}</style>"
            "<script>window.__errors=[];window.addEventListener('error',function(e){window.__errors.push(String(e.message));"
            "var el=document.getElementById('js-errors');if(el){el.textContent=window.__errors.join('; ');}});</script>"
            f"</head><body><h1>handdyn report: {html.escape(root.name)}</h1>"
            f"<p class='note'>handdyn {__version__}; folder {html.escape(str(root))}</p>"
            "<p class='note'>script errors: <span id='js-errors'></span></p>"
            + anim_html + body + "</body></html>")
