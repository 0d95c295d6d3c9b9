"""One self-contained HTML page of every run in a runs folder (``quadsim report``).

Reads what ``quadsim demo`` leaves per scenario in ``RUNS``: ``NAME.json``
(``{"summary": traj.summary(), "evaluation": scenario.evaluate(traj)}``),
``NAME.png`` (closed-loop plot), ``NAME.rrd`` (Rerun recording) and
``NAME.npz`` (trajectory), plus every sweep under ``RUNS/sweeps/*/sweep.json``
(:mod:`quadsim.sweep`).  Writes one HTML file: an overview table, then per
scenario its plot, each success criterion against its target (pass/fail
coloured), the key metrics, the robustness table and heat map of its sweeps,
and links to its recording.  No network: the CSS is inline and the PNGs are
linked relatively (or embedded in base64 with ``embed=True``), so the folder
can be copied or served as it is.
"""

from __future__ import annotations

import argparse
import base64
import datetime as _dt
import html
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["collect", "write_report", "render_png", "add_arguments", "run_cli"]

_SKIP_JSON = {"summary.json", "report.json"}

CSS = """
:root { --ok: #1a7f37; --ok-bg: #dafbe1; --bad: #b42318; --bad-bg: #fee4e2; --warn-bg: #fff4d6;
        --ink: #1f2328; --muted: #59636e; --line: #d1d9e0; --panel: #f6f8fa; }
* { box-sizing: border-box; }
body { font: 15px/1.5 -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif;
       color: var(--ink); margin: 0; background: #fff; }
header { background: #0d1b2a; color: #fff; padding: 22px 40px 18px; }
header h1 { margin: 0 0 4px; font-size: 26px; letter-spacing: .3px; }
header p { margin: 0; color: #c9d4e0; font-size: 13px; }
main { max-width: 1280px; margin: 0 auto; padding: 10px 40px 60px; }
h2 { font-size: 21px; margin: 38px 0 6px; padding-top: 14px; border-top: 2px solid var(--line);
     display: flex; align-items: center; gap: 12px; }
h3 { font-size: 16px; margin: 22px 0 8px; color: #24292f; }
p.desc { color: var(--muted); margin: 2px 0 12px; max-width: 900px; }
table { border-collapse: collapse; font-size: 13.5px; margin: 6px 0 12px; }
th, td { border: 1px solid var(--line); padding: 4px 9px; text-align: left; vertical-align: top; }
th { background: var(--panel); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.verdict { white-space: nowrap; }
tr.check.pass td { background: var(--ok-bg); }
tr.check.fail td { background: var(--bad-bg); }
tr.check.fail td.verdict { color: var(--bad); font-weight: 700; }
tr.check.pass td.verdict { color: var(--ok); font-weight: 600; }
.badge { display: inline-block; border-radius: 12px; padding: 1px 11px; font-size: 12.5px;
         font-weight: 700; letter-spacing: .4px; vertical-align: middle; }
.badge.pass { background: var(--ok); color: #fff; }
.badge.fail { background: var(--bad); color: #fff; }
.badge.none { background: #8c959f; color: #fff; }
.grid { display: grid; grid-template-columns: minmax(0, 1.35fr) minmax(0, 1fr); gap: 22px;
        align-items: start; }
.grid img, figure img { width: 100%; border: 1px solid var(--line); border-radius: 6px; }
figure { margin: 0; }
figcaption { color: var(--muted); font-size: 12.5px; }
.error { background: var(--bad-bg); border-left: 4px solid var(--bad); padding: 6px 12px;
         font-family: ui-monospace, monospace; font-size: 13px; white-space: pre-wrap; }
.links a { margin-right: 14px; }
code, .mono { font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: 12.5px; }
details { margin: 8px 0 14px; }
summary { cursor: pointer; color: #0969da; }
.muted { color: var(--muted); }
.sweep { background: var(--panel); border: 1px solid var(--line); border-radius: 8px;
         padding: 4px 16px 10px; margin: 10px 0 16px; }
.sweep img { max-width: min(100%, 820px); background: #fff; border: 1px solid var(--line); border-radius: 6px; }
table.overview td a { text-decoration: none; }
@media (max-width: 900px) { .grid { grid-template-columns: 1fr; } main { padding: 10px 14px; } }
"""


# ---------------------------------------------------------------------------- reading a runs folder

def _order(names):
    try:
        from .scenarios import SCENARIO_MODULES

        known = list(SCENARIO_MODULES)
    except Exception:  # pragma: no cover
        known = []
    return sorted(names, key=lambda n: (known.index(n) if n in known else len(known), n))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def collect(runs_dir) -> dict:
    """Everything the report shows: ``{"scenarios": {name: {...}}, "sweeps": {name: [sweep, ...]}}``."""
    runs_dir = Path(runs_dir)
    scenarios = {}
    for js in sorted(runs_dir.glob("*.json")):
        if js.name in _SKIP_JSON:
            continue
        doc = _read_json(js)
        if not isinstance(doc, dict) or "summary" not in doc:
            continue
        name = doc["summary"].get("scenario", js.stem)
        entry = {"name": name, "json": js, "summary": doc["summary"], "evaluation": doc.get("evaluation"),
                 "wall_time_s": doc.get("wall_time_s")}
        for kind, ext in (("plot", ".png"), ("recording", ".rrd"), ("trajectory", ".npz")):
            f = js.with_suffix(ext)
            entry[kind] = f if f.exists() else None
        scenarios[name] = entry
    sweeps: dict[str, list] = {}
    sweep_root = runs_dir / "sweeps"
    if sweep_root.is_dir():
        for sj in sorted(sweep_root.rglob("sweep.json")):
            doc = _read_json(sj)
            if not isinstance(doc, dict) or "cells" not in doc:
                continue
            doc["_dir"] = sj.parent
            sweeps.setdefault(doc.get("scenario", sj.parent.name), []).append(doc)
    return {"scenarios": scenarios, "sweeps": sweeps}


def _scenario_info(name: str) -> dict:
    """Description and declared envelope from the registry (cheap: no planning), if available."""
    try:
        from .scenarios import scenario

        sc = scenario(name)
    except Exception:
        return {}
    return {"description": sc.description, "params": getattr(sc.params, "name", ""), "steps": sc.steps,
            "envelope": list(sc.envelope), "envelope_disturbance": bool(sc.envelope_disturbance)}


# ---------------------------------------------------------------------------- formatting

def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(v, digits: int = 4) -> str:
    if v is None:
        return "&mdash;"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "&mdash;"
        return f"{v:.{digits}g}"
    return _e(v)


def _changed_mismatch(mm) -> str:
    if not mm:
        return "none"
    try:
        from .mismatch import Mismatch

        return str(Mismatch.coerce({k: v for k, v in mm.items()}))
    except Exception:
        return ", ".join(f"{k}={v}" for k, v in mm.items())


def _badge(passed) -> str:
    if passed is None:
        return '<span class="badge none">NO CRITERIA</span>'
    return '<span class="badge pass">PASS</span>' if passed else '<span class="badge fail">FAIL</span>'


class _Links:
    """Paths of the report's files relative to the page, or PNGs inlined in base64."""

    def __init__(self, page: Path, embed: bool):
        self.base = page.parent.resolve()
        self.embed = embed

    def href(self, path: Path) -> str:
        return _e(Path(os.path.relpath(Path(path).resolve(), self.base)).as_posix())

    def img(self, path: Path) -> str:
        if self.embed:
            data = base64.b64encode(Path(path).read_bytes()).decode()
            return f"data:image/png;base64,{data}"
        return self.href(path)


def _size(path: Path) -> str:
    n = path.stat().st_size
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024


def _success_colour(rate) -> str:
    """Red (0) -> amber (0.5) -> green (1), as a light background."""
    if rate is None:
        return "#ffffff"
    r = max(0.0, min(1.0, float(rate)))
    stops = [(0.0, (254, 205, 202)), (0.5, (255, 236, 179)), (1.0, (194, 240, 204))]
    for (a, ca), (b, cb) in zip(stops, stops[1:]):
        if r <= b:
            t = (r - a) / (b - a)
            c = [round(x + t * (y - x)) for x, y in zip(ca, cb)]
            return "#%02x%02x%02x" % tuple(c)
    return "#c2f0cc"


# ---------------------------------------------------------------------------- sections

def _checks_table(evaluation) -> str:
    if not evaluation:
        return '<p class="muted">This scenario declares no success criteria.</p>'
    rows = []
    for c in evaluation.get("checks", []):
        ok = bool(c.get("passed"))
        cls = "pass" if ok else "fail"
        verdict = "&#10004; pass" if ok else "&#10008; FAIL"
        err = f'<br><span class="muted">{_e(c["error"])}</span>' if c.get("error") else ""
        rows.append(f'<tr class="check {cls}" data-check="{_e(c.get("name", ""))}">'
                    f'<td>{_e(c.get("name", ""))}{err}</td><td class="num">{_num(c.get("value"))}</td>'
                    f'<td class="num">{_e(c.get("op", ""))} {_num(c.get("target"))}</td>'
                    f'<td class="verdict">{verdict}</td></tr>')
    if not rows:
        return '<p class="muted">No checks.</p>'
    return ('<table class="checks"><tr><th>criterion</th><th>value</th><th>target</th><th>result</th></tr>'
            + "".join(rows) + "</table>")


_METRIC_ROWS = [("plant", "plant"), ("status", "status"), ("steps", "control steps"),
                ("duration_s", "simulated time [s]"), ("seed", "seed"), ("disturbance", "course disturbance"),
                ("position_rms_m", "position RMS [m]"), ("position_max_m", "position max [m]"),
                ("saturated_commands", "saturated commands"), ("thrust_violation_N", "thrust violation [N]")]


def _metrics_table(entry) -> str:
    s = entry["summary"]
    rows = []
    for key, label in _METRIC_ROWS:
        if key in s:
            rows.append(f"<tr><th>{_e(label)}</th><td class='num'>{_num(s[key])}</td></tr>")
    rows.insert(6, f"<tr><th>plant mismatch</th><td>{_e(_changed_mismatch(_only_changed(s.get('mismatch'))))}</td></tr>")
    if "final_position" in s:
        fp = ", ".join(_num(v) for v in s["final_position"])
        rows.append(f"<tr><th>final position [m]</th><td class='num'>({fp})</td></tr>")
    shown = {k for k, _ in _METRIC_ROWS} | {"scenario", "mismatch", "final_position", "waypoints", "error"}
    for key in sorted(s):
        if key.endswith(("_median", "_p95")) and isinstance(s[key], (int, float)) and "time" in key:
            rows.append(f"<tr><th>{_e(key.replace('_', ' '))} [ms]</th>"
                        f"<td class='num'>{_num(s[key] * 1e3)}</td></tr>")
        elif key not in shown and isinstance(s[key], (int, float)) and not isinstance(s[key], bool):
            # scenario-family metrics (e.g. the Chardonnay's kept drink) shown as they come
            rows.append(f"<tr><th>{_e(key.replace('_', ' '))}</th><td class='num'>{_num(s[key])}</td></tr>")
    if entry.get("wall_time_s") is not None:
        rows.append(f"<tr><th>wall time [s]</th><td class='num'>{_num(entry['wall_time_s'], 3)}</td></tr>")
    out = "<table class='metrics'>" + "".join(rows) + "</table>"
    if s.get("waypoints"):
        wrows = "".join(f"<tr><td class='num'>{_num(w.get('time'))}</td><td class='num'>{_num(w.get('position'))}</td>"
                        f"<td class='num'>{_num(w.get('angle'))}</td></tr>" for w in s["waypoints"])
        out += ("<table class='waypoints'><tr><th>waypoint time [s]</th><th>position error [m]</th>"
                f"<th>angle error [rad]</th></tr>{wrows}</table>")
    return out


def _only_changed(mm):
    if not mm:
        return {}
    try:
        from .mismatch import Mismatch

        return Mismatch.coerce(dict(mm)).changed()
    except Exception:
        return mm


def _edge_lines(doc) -> str:
    edge = doc.get("envelope_edge") or []
    if not edge:
        return ""
    axes = [a["name"] for a in doc.get("axes", [])]
    hm = doc.get("heatmap_axes") or axes[:2]
    x = hm[0] if hm else ""
    y = hm[1] if len(hm) > 1 else None
    thr = doc.get("edge_threshold", 0.9)
    items = []
    for e in edge:
        where = "" if e.get("y") is None or y is None else f"{_e(y)} = {_num(e['y'])}: "
        if e.get("x_lo") is None:
            items.append(f"<li>{where}<b>none</b></li>")
        else:
            lo = ("&le; " if e.get("open_lo") else "") + _num(e["x_lo"])
            hi = _num(e["x_hi"]) + (" or more (grid edge)" if e.get("open_hi") else "")
            note = "" if e.get("nominal_inside", True) else f" <i>(the nominal {_e(x)} fails)</i>"
            items.append(f"<li>{where}{_e(x)} from {lo} to {hi}{note}</li>")
    dist = doc.get("disturbance") or [False]
    label = "with the course disturbance" if dist[-1] else "without disturbance"
    return (f"<p>Envelope edge ({label}): the range (around the nominal value when it succeeds) where at least "
            f"{100 * thr:.0f} % of the seeds succeed:</p><ul>{''.join(items)}</ul>")


def _sweep_block(doc, links: _Links) -> str:
    axes = doc.get("axes", [])
    axdesc = "; ".join(
        (f"{_e(a['name'])} in [{_num(a['low'])}, {_num(a['high'])}] (sampled)" if a.get("values") is None
         else f"{_e(a['name'])} = {', '.join(_num(v) for v in a['values'])}") + (f" [{_e(a.get('unit'))}]" if a.get("unit") else "")
        for a in axes)
    dist = doc.get("disturbance", [])
    dist_s = " and ".join("with" if d else "without" for d in dist) + " the course disturbance"
    seeds = doc.get("seeds", [])
    fixed = doc.get("fixed_mismatch") or {}
    head = (f"<p><b>{doc.get('n_runs', 0)}</b> runs"
            + ("" if doc.get("complete", True) else f" (<b>incomplete</b>: {doc.get('n_runs')} of {doc.get('n_planned')})")
            + f" on the {_e(doc.get('plant', 'mujoco'))} plant, {len(seeds)} seeds per cell, {dist_s}. "
            f"Axes: {axdesc}."
            + (f" Under every point: {_e(_changed_mismatch(fixed))}." if fixed else "")
            + f" Overall success rate <b>{100 * (doc.get('success_rate') or 0):.1f} %</b>, "
            f"runs that stopped with an error: {sum(c.get('failed_runs', 0) for c in doc.get('cells', []))}."
            f" <span class='muted mono'>code {_e(doc.get('code_version', ''))}</span></p>")
    img = ""
    files = doc.get("files", {})
    if files.get("heatmap") and (doc["_dir"] / files["heatmap"]).exists():
        img = (f"<figure><img src=\"{links.img(doc['_dir'] / files['heatmap'])}\" alt=\"success-rate heat map\">"
               "<figcaption>Success rate per cell (the scenario's own criteria); diamonds mark the "
               "declared envelope.</figcaption></figure>")
    names = [a["name"] for a in axes]
    many_dist = len(dist) > 1
    hdr = "".join(f"<th>{_e(n)}</th>" for n in names) + ("<th>dist.</th>" if many_dist else "")
    hdr += ("<th>n</th><th>success</th><th>95 % CI</th><th>errors</th><th>pos. RMS p50 / p95 [m]</th>"
            "<th>pos. max p95 [m]</th><th>after kicks p95 [m]</th><th>saturated p95</th>"
            "<th>solve p95 [ms]</th><th>most failed criterion</th>")
    rows = []
    for c in doc.get("cells", []):
        sr = c.get("success_rate")
        st = c.get("solve_time_p95_s_max")
        rows.append(
            "<tr>" + "".join(f"<td class='num'>{_num(c.get(n))}</td>" for n in names)
            + (f"<td>{'on' if c.get('disturbance') else 'off'}</td>" if many_dist else "")
            + f"<td class='num'>{c.get('n')}</td>"
            + f"<td class='num' style='background:{_success_colour(sr)}'><b>{100 * sr:.0f} %</b></td>"
            + f"<td class='num'>{100 * c['success_lo95']:.0f}&ndash;{100 * c['success_hi95']:.0f} %</td>"
            + f"<td class='num'>{c.get('failed_runs', 0)}</td>"
            + f"<td class='num'>{_num(c.get('position_rms_m_p50'), 3)} / {_num(c.get('position_rms_m_p95'), 3)}</td>"
            + f"<td class='num'>{_num(c.get('position_max_m_p95'), 3)}</td>"
            + f"<td class='num'>{_num(c.get('kick_distance_max_m_p95'), 3)}</td>"
            + f"<td class='num'>{_num(c.get('saturated_commands_p95'), 3)}</td>"
            + f"<td class='num'>{_num(None if st is None else st * 1e3, 3)}</td>"
            + f"<td>{_e(c.get('most_failed_check', ''))}</td></tr>")
    table = f"<table class='cells'><tr>{hdr}</tr>{''.join(rows)}</table>"
    d = doc["_dir"]
    flinks = " ".join(f"<a href=\"{links.href(d / files[k])}\">{_e(files[k])}</a>"
                      for k in ("runs_csv", "cells_csv", "sweep_json") if files.get(k) and (d / files[k]).exists())
    return (f"<div class='sweep'><h3>Robustness sweep <span class='muted mono'>{_e(d.name)}</span></h3>"
            f"{head}{_edge_lines(doc)}{img}"
            f"<details{' open' if len(rows) <= 30 else ''}><summary>Table per cell ({len(rows)} cells)</summary>{table}</details>"
            f"<p class='links'>Data: {flinks}</p></div>")


def _scenario_section(name, entry, sweeps, info, links: _Links) -> str:
    ev = entry.get("evaluation") if entry else None
    passed = None if not ev else bool(ev.get("passed"))
    parts = [f"<section id='{_e(name)}'><h2>{_e(name)} {_badge(passed) if entry else ''}</h2>"]
    desc = info.get("description")
    if desc:
        extra = f" <span class='muted'>(parameters {_e(info.get('params'))}, {info.get('steps')} steps)</span>"
        parts.append(f"<p class='desc'>{_e(desc)}{extra}</p>")
    if entry:
        s = entry["summary"]
        if s.get("status") not in (None, "ok") or s.get("error"):
            parts.append(f"<div class='error'>run stopped: {_e(s.get('error', s.get('status')))}</div>")
        left = (f"<figure><a href=\"{links.img(entry['plot'])}\"><img src=\"{links.img(entry['plot'])}\" "
                f"alt=\"closed-loop plot of {_e(name)}\"></a><figcaption>Closed loop on the "
                f"{_e(s.get('plant', ''))} plant (click for full size).</figcaption></figure>"
                if entry.get("plot") else "<p class='muted'>No plot in this folder.</p>")
        right = ["<h3>Success criteria</h3>", _checks_table(ev), "<h3>Key metrics</h3>", _metrics_table(entry)]
        lk = []
        if entry.get("recording"):
            r = entry["recording"]
            lk.append(f"<a href=\"{links.href(r)}\">Rerun recording {_e(r.name)}</a> "
                      f"<span class='muted'>({_size(r)}; open with <code>rerun {_e(r.name)}</code>)</span>")
        if entry.get("trajectory"):
            t = entry["trajectory"]
            lk.append(f"<a href=\"{links.href(t)}\">trajectory {_e(t.name)}</a>")
        lk.append(f"<a href=\"{links.href(entry['json'])}\">summary {_e(entry['json'].name)}</a>")
        right.append("<p class='links'>" + "<br>".join(lk) + "</p>")
        parts.append(f"<div class='grid'><div>{left}</div><div>{''.join(right)}</div></div>")
    else:
        parts.append("<p class='muted'>No closed-loop run of this scenario in this folder; "
                     "only its sweeps.</p>")
    if info.get("envelope"):
        env = "; ".join(_e(_changed_mismatch(e)) for e in info["envelope"])
        dist = " with the course disturbance" if info.get("envelope_disturbance") else ""
        parts.append(f"<p><b>Declared envelope</b>{dist}: {env}.</p>")
    for doc in sweeps:
        parts.append(_sweep_block(doc, links))
    parts.append("</section>")
    return "".join(parts)


def _overview(names, data) -> str:
    rows = []
    for n in names:
        e = data["scenarios"].get(n)
        ev = e.get("evaluation") if e else None
        checks = (ev or {}).get("checks", [])
        npass = sum(bool(c.get("passed")) for c in checks)
        failing = ", ".join(c.get("name", "") for c in checks if not c.get("passed"))
        sw = data["sweeps"].get(n, [])
        sw_s = "; ".join(f"{100 * (d.get('success_rate') or 0):.0f} % of {d.get('n_runs', 0)} runs" for d in sw) or "&mdash;"
        s = e["summary"] if e else {}
        rows.append(
            f"<tr><td><a href='#{_e(n)}'>{_e(n)}</a></td>"
            f"<td>{_badge(None if not ev else ev.get('passed')) if e else '<span class=muted>sweep only</span>'}</td>"
            f"<td class='num'>{f'{npass} / {len(checks)}' if checks else '&mdash;'}</td>"
            f"<td>{_e(failing)}</td>"
            f"<td class='num'>{_num(s.get('position_rms_m'), 3)}</td>"
            f"<td class='num'>{_num(s.get('saturated_commands'))}</td>"
            f"<td>{sw_s}</td></tr>")
    return ("<table class='overview'><tr><th>scenario</th><th>result</th><th>criteria met</th>"
            "<th>failing criteria</th><th>position RMS [m]</th><th>saturated</th><th>robustness sweeps</th></tr>"
            + "".join(rows) + "</table>")


def write_report(runs_dir, out_html=None, *, embed: bool = False, describe: bool = True) -> Path:
    """Write the report of ``runs_dir`` to ``out_html`` (default ``runs_dir/report.html``).

    Args:
        runs_dir: folder with ``NAME.json`` / ``.png`` / ``.rrd`` / ``.npz`` per scenario and
            ``sweeps/*/sweep.json``.
        out_html: the page to write.
        embed: inline the PNGs in base64 (one file to send) instead of relative links.
        describe: look up each scenario's description and declared envelope in the registry.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise FileNotFoundError(f"no runs folder {runs_dir}")
    out = Path(out_html) if out_html is not None else runs_dir / "report.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    data = collect(runs_dir)
    names = _order(set(data["scenarios"]) | set(data["sweeps"]))
    links = _Links(out, embed)
    try:
        from . import __version__ as version
    except Exception:  # pragma: no cover
        version = "?"
    n_pass = sum(1 for e in data["scenarios"].values() if (e.get("evaluation") or {}).get("passed"))
    n_eval = sum(1 for e in data["scenarios"].values() if e.get("evaluation"))
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = [f"<header><h1>quadsim report</h1><p>{len(names)} scenarios from <span class='mono'>"
            f"{_e(runs_dir.resolve())}</span> &middot; {n_pass} of {n_eval} pass their criteria &middot; "
            f"{sum(len(v) for v in data['sweeps'].values())} robustness sweeps &middot; quadsim {_e(version)} "
            f"&middot; {stamp}</p></header><main>"]
    if not names:
        body.append("<p>No runs found: run <code>quadsim demo</code> or <code>quadsim sweep</code> first.</p>")
    else:
        body.append("<h3>Overview</h3>" + _overview(names, data))
        body.append("<p class='muted'>Each scenario's success criteria are the targets of its issue, "
                    "declared in the scenario and evaluated on the MuJoCo run. Robustness sweeps repeat "
                    "the run over plant mismatches and seeds; see <code>quadsim sweep --help</code>.</p>")
    for n in names:
        info = _scenario_info(n) if describe else {}
        body.append(_scenario_section(n, data["scenarios"].get(n), data["sweeps"].get(n, []), info, links))
    body.append("</main>")
    page = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>quadsim report</title><style>{CSS}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")
    tmp = out.with_suffix(".html.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    return out


# ---------------------------------------------------------------------------- checking by eye

def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def render_png(html_path, png_path, *, width: int = 1400, height: int = 3000, timeout: float = 60) -> Path:
    """Screenshot the page with headless Chromium (to look at it); raises if none is installed."""
    exe = _chromium()
    if exe is None:
        raise RuntimeError("no Chromium found (apt-get install -y chromium)")
    png_path = Path(png_path).resolve()
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
           f"--window-size={width},{height}", f"--screenshot={png_path}",
           Path(html_path).resolve().as_uri()]
    subprocess.run(cmd, check=True, capture_output=True, timeout=timeout)
    return png_path


# ---------------------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``quadsim report``."""
    parser.add_argument("runs", nargs="?", default="runs", help="runs folder (default runs)")
    parser.add_argument("--out", default=None, help="HTML file (default RUNS/report.html)")
    parser.add_argument("--embed", action="store_true", help="inline the PNGs (one file to send)")
    parser.add_argument("--screenshot", default=None, metavar="F.png",
                        help="also render the page to a PNG with headless Chromium")


def run_cli(args) -> int:
    try:
        path = write_report(args.runs, args.out, embed=args.embed)
    except FileNotFoundError as exc:
        print(f"quadsim report: {exc}", file=sys.stderr)
        return 2
    print(f"report: {path}")
    if args.screenshot:
        try:
            print(f"screenshot: {render_png(path, args.screenshot)}")
        except (RuntimeError, subprocess.SubprocessError, OSError) as exc:
            print(f"quadsim report: no screenshot: {exc}", file=sys.stderr)
            return 1
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="quadsim report", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run_cli(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
