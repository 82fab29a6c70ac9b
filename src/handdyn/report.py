"""Self-contained HTML reports of results folders (inverse, fit, forces, montecarlo, study, demo).

One HTML file, no network: figures are embedded as base64 PNG, tables as HTML, the settings and versions
from every ``summary.json``, a rotatable 3-D view of the whole hand moving (measured vs simulated where a fit
exists; from the folder's ``hand3d.json``) and an animation of each chain in the plane of its joint angles,
both drawn on canvases by small inline scripts (no library, nothing loaded from a network).  Only regular
files *inside* the results folder are read (symbolic links or paths that leave it are skipped), and nothing
from them is executed: JSON is parsed strictly, CSV cells are HTML-escaped and embedded JSON cannot close
its script element.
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


def _hand3d_data(folder: Path, root: Path) -> dict | None:
    """The 3-D view of a results folder (its ``hand3d.json``, written by inverse and fit:
    :func:`handdyn.model.kinematics.hand_view`), checked for shape and finiteness; None when absent or
    malformed (a damaged file gives no view, never a script error)."""
    try:
        v = _read_json(root, folder / "hand3d.json")
    except InputError:
        return None
    if not v:
        return None

    def point(p):
        return isinstance(p, list) and len(p) == 3 and all(isinstance(x, (int, float)) and np.isfinite(x) for x in p)
    try:
        t, chains, series = v["time"], v["chains"], v["series"]
        ok = (isinstance(t, list) and len(t) >= 2 and all(isinstance(x, (int, float)) for x in t)
              and isinstance(chains, list) and chains and all(isinstance(c, str) for c in chains)
              and isinstance(series, dict) and series
              and all(isinstance(p, list) and all(point(q) for q in p) for p in [v.get("palm", [])]))
        for frames in series.values():
            ok = ok and isinstance(frames, list) and len(frames) == len(t) and all(
                isinstance(fr, list) and len(fr) == len(chains)
                and all(c is None or (isinstance(c, list) and len(c) >= 2 and all(point(q) for q in c)) for c in fr)
                for fr in frames)
    except (KeyError, TypeError):
        return None
    if not ok:
        return None
    step = max(1, int(np.ceil(len(t) / MAX_ANIM_FRAMES)))
    return {"time": t[::step], "chains": chains, "palm": v.get("palm", []),
            "series": {k: fr[::step] for k, fr in series.items()}, "model": str(v.get("model", ""))}


_JS3D = r"""
(function(){
  const data = JSON.parse(document.getElementById('hand3d-data').textContent);
  const cv = document.getElementById('hand3d'); const ctx = cv.getContext('2d');
  const status = document.getElementById('hand3d-frame');
  const slider = document.getElementById('hand3d-time'); const play = document.getElementById('hand3d-play');
  const colors = {measured: '#1f77b4', simulated: '#d62728'};
  const n = data.time.length; let k = 0, last = 0, running = true;
  let yaw = -0.6, pitch = -1.0, zoom = 1.0, drag = null;
  // the box around every point of every frame: the view is centred on it and fits it at zoom 1
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  function grow(p){ for (let i = 0; i < 3; i++){ lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); } }
  data.palm.forEach(grow);
  Object.values(data.series).forEach(function(fr){ fr.forEach(function(f){ f.forEach(function(c){ if (c) c.forEach(grow); }); }); });
  const mid = [0, 1, 2].map(function(i){ return 0.5 * (lo[i] + hi[i]); });
  const span = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 1);
  slider.max = String(n - 1);
  function proj(p){   // orthographic: turn about the hand's z (yaw), then about the screen's x (pitch)
    const x = p[0] - mid[0], y = p[1] - mid[1], z = p[2] - mid[2];
    const cy = Math.cos(yaw), sy = Math.sin(yaw), cp = Math.cos(pitch), sp = Math.sin(pitch);
    const x1 = cy * x - sy * y, y1 = sy * x + cy * y;
    const y2 = cp * y1 - sp * z;
    const s = zoom * 0.8 * Math.min(cv.width, cv.height) / span;
    return [cv.width / 2 + s * x1, cv.height / 2 - s * y2];
  }
  function line(pts, color, width){
    ctx.strokeStyle = color; ctx.lineWidth = width; ctx.beginPath();
    pts.forEach(function(p, j){ const q = proj(p); if (j === 0) ctx.moveTo(q[0], q[1]); else ctx.lineTo(q[0], q[1]); });
    ctx.stroke();
  }
  function draw(){
    ctx.clearRect(0, 0, cv.width, cv.height);
    if (data.palm.length > 2){ line(data.palm.concat([data.palm[0]]), '#bbb', 2); }
    // the hand frame's axes (20 mm): x red-ish, y green-ish, z grey
    [[20, 0, 0, '#c88'], [0, 20, 0, '#8c8'], [0, 0, 20, '#888']].forEach(function(a){
      line([[lo[0], lo[1], lo[2]], [lo[0] + a[0], lo[1] + a[1], lo[2] + a[2]]], a[3], 1); });
    Object.keys(data.series).sort().forEach(function(lab){   // 'measured' under 'simulated'
      data.series[lab][k].forEach(function(c){
        if (!c) return;
        line(c, colors[lab] || '#555', lab === 'measured' ? 7 : 3);
        ctx.fillStyle = '#222';
        c.forEach(function(p){ const q = proj(p); ctx.fillRect(q[0] - 1.5, q[1] - 1.5, 3, 3); });
      });
    });
    ctx.fillStyle = '#333'; ctx.font = '14px sans-serif';
    ctx.fillText('t = ' + Number(data.time[k]).toFixed(3) + ' s', 10, cv.height - 10);
    status.textContent = String(k); status.setAttribute('data-frame', String(k)); slider.value = String(k);
  }
  cv.addEventListener('mousedown', function(e){ drag = [e.clientX, e.clientY, yaw, pitch]; });
  window.addEventListener('mouseup', function(){ drag = null; });
  window.addEventListener('mousemove', function(e){
    if (!drag) return;
    yaw = drag[2] + (e.clientX - drag[0]) * 0.01; pitch = drag[3] + (e.clientY - drag[1]) * 0.01; draw(); });
  cv.addEventListener('wheel', function(e){ e.preventDefault(); zoom *= Math.exp(-e.deltaY * 0.001); draw(); },
                      {passive: false});
  slider.addEventListener('input', function(){ k = Number(slider.value); running = false; play.textContent = 'play'; draw(); });
  play.addEventListener('click', function(){ running = !running; play.textContent = running ? 'pause' : 'play'; });
  function tick(ts){ if (running && ts - last > 1000 / 30) { last = ts; k = (k + 1) % n; draw(); } requestAnimationFrame(tick); }
  draw(); requestAnimationFrame(tick);
})();
"""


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


def _section(folder: Path, root: Path, depth: int = 0) -> tuple[str, dict | None, dict | None]:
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
    view = _hand3d_data(folder, root) if summary else None
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")):
        text, sub_anim, sub_view = _section(sub, root, depth + 1)
        parts.append(text)
        anim = _preferred(anim, sub_anim)
        view = _preferred(view, sub_view, key=lambda v: ("simulated" in v["series"], len(v["chains"])))
    parts.append("</section>")
    return "\n".join(parts), anim, view


def _preferred(a: dict | None, b: dict | None, key=lambda v: "simulated" in v["series"]) -> dict | None:
    """The animation to show of two (either may be None): the first, unless the second ranks higher by ``key``
    (default: only the second has a simulation; the 3-D view also prefers more chains, so a folder with the
    whole hand shows the whole hand)."""
    if a is None:
        return b
    return b if b is not None and key(b) > key(a) else a


def _script_json(obj) -> str:
    """JSON text safe inside a <script> element: no "</" (a name in a results file cannot close the element)."""
    return json.dumps(obj).replace("</", "<\\/")


def build_report(folder: str | Path) -> str:
    """The HTML text of the report of a results folder (recursing into result sub-folders)."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError("not a results folder", file=root)
    root = root.resolve()
    if not any(root.rglob("summary.json")):
        raise InputError("no summary.json found: not a handdyn results folder", file=root)
    body, anim, view = _section(root, root)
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
                     "<script type='application/json' id='anim-data'>" + _script_json(anim) + "</script>"
                     "<script>" + _JS + "</script></section>")
    view_html = ""
    if view is not None:
        legend = " vs ".join(view["series"])
        view_html = ("<section><h2>The hand in 3-D (" + html.escape(legend) + ")</h2>"
                     "<canvas id='hand3d' width='900' height='600' style='border:1px solid #ddd;cursor:grab'></canvas>"
                     "<p><button id='hand3d-play' type='button'>pause</button> "
                     "<input id='hand3d-time' type='range' min='0' max='0' value='0' style='width:600px'></p>"
                     "<p class='note'>frame <span id='hand3d-frame' data-frame='-1'>-</span>; drag to turn the hand, "
                     "wheel to zoom; blue measured, red simulated, grey the palm (wrist point and chain bases) and "
                     "the hand frame's axes; joints and fingertips as dots, positions in mm from the model's forward "
                     "kinematics (" + html.escape(view["model"]) + ").</p>"
                     "<script type='application/json' id='hand3d-data'>" + _script_json(view) + "</script>"
                     "<script>" + _JS3D + "</script></section>")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>handdyn report</title>"
            f"<style>{_CSS}</style>"
            "<script>window.__errors=[];window.addEventListener('error',function(e){window.__errors.push(String(e.message));"
            "var el=document.getElementById('js-errors');if(el){el.textContent=window.__errors.join('; ');}});</script>"
            f"</head><body><h1>handdyn report: {html.escape(root.name)}</h1>"
            f"<p class='note'>handdyn {__version__}; folder {html.escape(str(root))}</p>"
            "<p class='note'>script errors: <span id='js-errors'></span></p>"
            + view_html + anim_html + body + "</body></html>")
