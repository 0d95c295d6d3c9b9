"""The HTML report: every scenario of a runs folder, failing checks marked, links that resolve, no network.

The page is parsed with the standard library's HTML parser (not by matching
the strings the report writes), so the checks read the page as a browser does.
"""

from __future__ import annotations

import argparse
import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from quadsim import report
from quadsim.sweep import run_sweep


class Page(HTMLParser):
    """Collects sections, check rows (class, name, text), image sources and links."""

    def __init__(self):
        super().__init__()
        self.sections, self.imgs, self.hrefs, self.scripts, self.styles = [], [], [], [], []
        self.rows = []  # (classes, data-check, text)
        self._row = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "section":
            self.sections.append(a.get("id"))
        elif tag == "img":
            self.imgs.append(a.get("src", ""))
        elif tag == "a":
            self.hrefs.append(a.get("href", ""))
        elif tag == "script":
            self.scripts.append(a)
        elif tag == "link":
            self.styles.append(a)
        elif tag == "tr" and "check" in (a.get("class") or "").split():
            self._row = [set(a["class"].split()), a.get("data-check"), ""]

    def handle_endtag(self, tag):
        if tag == "tr" and self._row is not None:
            self.rows.append(tuple(self._row))
            self._row = None

    def handle_data(self, data):
        if self._row is not None:
            self._row[2] += data


def _png(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.plot([0, 1], [0, 1])
    fig.savefig(path, dpi=50)
    plt.close(fig)


def _summary(name, status="ok", **kw):
    return {"scenario": name, "plant": "mujoco", "status": status, "steps": 100, "duration_s": 1.0,
            "seed": 0, "disturbance": False, "mismatch": {"mass": 1.0, "motor_lag": 0.0},
            "saturated_commands": 0, "thrust_violation_N": 0.0, "final_position": [0.0, 0.0],
            "position_rms_m": 0.01, "position_max_m": 0.02, **kw}


CHECKS = {
    "hover": [{"name": "max distance from the start [m]", "value": 0.0, "target": 1e-6, "op": "<=",
               "passed": True}],
    "lqr_hover": [{"name": "max distance from the origin [m]", "value": 0.05, "target": 0.1, "op": "<=",
                   "passed": True},
                  {"name": "worst distance 0.9 s after a kick [m]", "value": 0.31, "target": 0.1, "op": "<=",
                   "passed": False}],
    "ilqr_flip": [{"name": "waypoint position error [m]", "value": None, "target": 0.05, "op": "<=",
                   "passed": False, "error": "run stopped before the waypoint"}],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A runs folder as ``quadsim demo`` leaves it, plus one real (small) sweep of hover."""
    d = tmp_path_factory.mktemp("runs")
    for name, checks in CHECKS.items():
        status = "failed" if name == "ilqr_flip" else "ok"
        extra = {"error": "ControllerError at step 40: non-finite thrust"} if status == "failed" else {}
        doc = {"summary": _summary(name, status, **extra),
               "evaluation": {"passed": all(c["passed"] for c in checks) and status == "ok",
                              "status": status, "checks": checks},
               "wall_time_s": 0.5}
        (d / f"{name}.json").write_text(json.dumps(doc))
        _png(d / f"{name}.png")
        (d / f"{name}.rrd").write_bytes(b"\0" * 64)
    # a scenario without criteria and without plot
    (d / "tvlqr_circle.json").write_text(json.dumps({"summary": _summary("tvlqr_circle"), "evaluation": None}))
    (d / "summary.json").write_text(json.dumps([{"scenario": "hover"}]))  # the demo's table: not a scenario
    run_sweep("hover", ["mass=0.9:1.1:3"], 2, duration=0.2, disturbance=False, workers=0,
              out_dir=d / "sweeps" / "hover", progress=False, code="test")
    return d


@pytest.fixture(scope="module")
def page(runs):
    path = report.write_report(runs)
    p = Page()
    p.feed(path.read_text())
    return path, p


def test_every_scenario_has_a_section(runs, page):
    _, p = page
    assert set(p.sections) == set(CHECKS) | {"tvlqr_circle"}
    # in the registry's order (DESIGN.md), not alphabetical
    assert p.sections == ["hover", "lqr_hover", "tvlqr_circle", "ilqr_flip"]
    # every overview link points at a section
    anchors = {h[1:] for h in p.hrefs if h.startswith("#")}
    assert anchors == set(p.sections)


def test_failing_checks_are_marked_and_passing_ones_are_not(page):
    _, p = page
    expected = {(c["name"], c["passed"]) for cs in CHECKS.values() for c in cs}
    got = {(name, "pass" in cls) for cls, name, _ in p.rows}
    assert got == expected
    for cls, name, text in p.rows:
        assert ("fail" in cls) != ("pass" in cls)
        assert ("FAIL" in text) == ("fail" in cls)
        assert name in text  # the row names its criterion


def test_page_is_self_contained_and_links_resolve(runs, page):
    path, p = page
    assert not p.scripts and not p.styles  # inline CSS, no JS
    text = path.read_text()
    assert "http://" not in text and "https://" not in text
    files = [s for s in p.imgs + p.hrefs if s and not s.startswith("#")]
    assert files
    for f in files:
        assert (path.parent / f).exists(), f
    names = {Path(f).name for f in files}
    for name in CHECKS:  # plots and recordings of every scenario are linked
        assert {f"{name}.png", f"{name}.rrd"} <= names
    assert "heatmap.png" in names and "runs.csv" in names


def test_sweep_table_matches_the_sweep(runs, page):
    path, _ = page
    doc = json.loads((runs / "sweeps" / "hover" / "sweep.json").read_text())
    text = path.read_text()
    assert "Robustness sweep" in text
    # open-loop hover holds only on the exact model mass: 0 %, 100 %, 0 %
    assert [c["success_rate"] for c in doc["cells"]] == [0.0, 1.0, 0.0]
    section = text[text.index("<section id='hover'>"):text.index("<section id='lqr_hover'>")]
    assert section.count("<table class='cells'>") == 1
    assert section.count("<tr><td class='num'>") == len(doc["cells"])


def test_failed_run_shows_its_error(page):
    path, _ = page
    text = path.read_text()
    sec = text[text.index("<section id='ilqr_flip'>"):]
    assert "non-finite thrust" in sec and "run stopped before the waypoint" in sec


def test_embedded_report_has_no_relative_images(runs, tmp_path):
    out = report.write_report(runs, tmp_path / "elsewhere" / "r.html", embed=True)
    p = Page()
    p.feed(out.read_text())
    assert p.imgs and all(s.startswith("data:image/png;base64,") for s in p.imgs)
    # links to recordings still resolve from the other folder
    for h in p.hrefs:
        if h.endswith(".rrd"):
            assert (out.parent / h).exists()


def test_cli(runs, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    report.add_arguments(parser)
    out = tmp_path / "r.html"
    assert report.run_cli(parser.parse_args([str(runs), "--out", str(out)])) == 0
    assert out.exists() and str(out) in capsys.readouterr().out
    assert report.run_cli(parser.parse_args([str(tmp_path / "missing")])) == 2


def test_renders_in_headless_chromium(page, tmp_path):
    if report._chromium() is None:
        pytest.skip("no Chromium on this machine")
    path, _ = page
    png = report.render_png(path, tmp_path / "shot.png", width=900, height=1200)
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[:2] == (1200, 900)
    # the page's dark header band is drawn at the top (the page rendered, not a blank)
    assert np.mean(img[10:40, :, :3]) < 0.3 and np.mean(img[-200:, :, :3]) > 0.5
