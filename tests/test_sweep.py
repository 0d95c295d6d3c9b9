"""Sweeps: axis parsing, run keys, identical tables from every executor, resume, aggregation, CLI.

The test scenario is a 1 s LQR hover built here (so these tests do not depend
on the scenario families being written elsewhere); it is sent to the worker
processes by value with cloudpickle.  Its success threshold is chosen so a
mass grid of 0.8 / 1.0 / 4.0 gives a fail, a pass and a crash (the controller
returns NaN once the drone has fallen 0.5 m: a failed run, not a crash).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys

import numpy as np
import pytest
import scipy.linalg

from quadsim import sweep
from quadsim.metrics import tracking_max
from quadsim.params import get_params
from quadsim.planar import hover_control, jacobians
from quadsim.scenarios import Criterion, Scenario
from quadsim.sweep import Axis, RunSpec, parse_axis, parse_seeds, run_sweep

cloudpickle = pytest.importorskip("cloudpickle")
cloudpickle.register_pickle_by_value(sys.modules[__name__])

GRID = ["mass=0.8,1.0,4.0", "motor_lag=0,0.03"]
SEEDS = 2
KW = dict(disturbance="both", code="test")  # a fixed code version: keys do not move with edits


class LinearFeedback:
    """``u = u0 - K z``; NaN once the drone has fallen (|y| > 0.5 m), which the sim reports."""

    def __init__(self, K, u0):
        self.K, self.u0 = K, u0

    def __call__(self, z, i):
        if abs(z[2]) > 0.5:
            return np.full(2, np.nan)
        return self.u0 - self.K @ z


def tiny_hover() -> Scenario:
    p = get_params("ilqr2022")
    u0 = hover_control(p)
    A, B = jacobians(np.zeros(6), u0, p)
    Q, R = np.diag([10.0, 1, 10, 1, 10, 1]), 0.1 * np.eye(2)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return Scenario("tiny_hover", p, np.zeros(6), 100, lambda sc: LinearFeedback(K, u0),
                    reference=np.zeros((101, 6)),
                    criteria=[Criterion("max position error [m]", tracking_max, 0.08)],
                    disturbance_criteria=[Criterion("max position error [m]", tracking_max, 0.19)],
                    envelope=[{"mass": 0.9}, {"mass": 1.1}])


@pytest.fixture(scope="module")
def reference():
    """The sweep computed in this process, one run after the other."""
    return run_sweep(tiny_hover, GRID, SEEDS, workers=0, progress=False, **KW)


# ---------------------------------------------------------------------------- parsing and keys

def test_parse_axis_grids_and_boxes():
    ax = parse_axis("mass=0.5:1.5:11")
    np.testing.assert_allclose(ax.values, np.linspace(0.5, 1.5, 11), rtol=0, atol=1e-12)
    assert ax.values[1] == 0.6  # no linspace last-bit noise in the table or the keys
    assert parse_axis("motor_lag=0,0.01,0.05").values == (0.0, 0.01, 0.05)
    assert parse_axis("delay=0:3").values == (0, 1, 2, 3)
    assert all(isinstance(v, int) for v in parse_axis("delay=0:2:3").values)
    box = parse_axis("mass=0.5:1.5", sampled=True)
    assert box.sampled and (box.low, box.high) == (0.5, 1.5)
    with pytest.raises(ValueError, match="unknown mismatch axis 'masss'"):
        parse_axis("masss=1:2:3")
    with pytest.raises(ValueError, match="name=lo:hi:n"):
        parse_axis("mass")
    with pytest.raises(ValueError, match="lo < hi"):
        parse_axis("mass=2:1", sampled=True)


def test_parse_seeds():
    assert parse_seeds(3) == (0, 1, 2)
    assert parse_seeds("10") == tuple(range(10))
    assert parse_seeds("3:6") == (3, 4, 5)
    assert parse_seeds("1,5,9") == (1, 5, 9)
    with pytest.raises(ValueError):
        parse_seeds(0)


def test_sample_points_are_seeded_and_inside_the_box():
    axes = [parse_axis("mass=0.5:1.5", sampled=True), parse_axis("delay=0:2", sampled=True),
            parse_axis("motor_lag=0,0.02")]
    a = sweep.sample_points(axes, 20, seed=3)
    assert a == sweep.sample_points(axes, 20, seed=3)
    assert a != sweep.sample_points(axes, 20, seed=4)
    assert len(a) == 40  # 20 samples x 2 grid values
    assert all(0.5 <= p["mass"] <= 1.5 and p["delay"] in (0, 1, 2) for p in a)


def test_run_key_depends_on_everything_a_result_depends_on():
    base = RunSpec(0, 0, "hover", (("mass", 1.2),), 3, True, "mujoco", None, "v1")
    same = RunSpec(7, 4, "hover", (("mass", 1.2),), 3, True, "mujoco", None, "v1")
    assert base.key == same.key  # place in the plan is not identity
    variants = [RunSpec(0, 0, "lqr_hover", (("mass", 1.2),), 3, True, "mujoco", None, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.3),), 3, True, "mujoco", None, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.2),), 4, True, "mujoco", None, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.2),), 3, False, "mujoco", None, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.2),), 3, True, "model", None, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.2),), 3, True, "mujoco", 2.0, "v1"),
                RunSpec(0, 0, "hover", (("mass", 1.2),), 3, True, "mujoco", None, "v2")]
    keys = {v.key for v in variants} | {base.key}
    assert len(keys) == len(variants) + 1
    assert sweep.code_version() == sweep.code_version()


def test_wilson_bounds_solve_the_score_equation():
    # the Wilson bounds are the roots p of (p_hat - p)^2 = z^2 p (1 - p) / n
    for k, n in [(0, 10), (3, 10), (10, 10), (47, 120)]:
        lo, hi = sweep.wilson(k, n)
        ph, z = k / n, 1.96
        for p in (lo, hi):
            if p in (0.0, 1.0) and p == ph:
                continue
            assert (ph - p) ** 2 == pytest.approx(z * z * p * (1 - p) / n, abs=1e-12)
        assert lo <= ph <= hi


# ---------------------------------------------------------------------------- executors agree

def test_reference_sweep_has_passes_fails_and_failed_runs(reference):
    runs = reference.runs
    assert len(runs) == 3 * 2 * 2 * SEEDS and reference.complete
    assert [r["index"] for r in runs] == list(range(len(runs)))
    crashed = [r for r in runs if r["mismatch"].get("mass") == 4.0]
    assert crashed and all(r["status"] == "failed" and not r["passed"] for r in crashed)
    assert all("non-finite thrust" in r["error"] and r["failed_step"] > 0 for r in crashed)
    nominal = [r for r in runs if r["mismatch"].get("mass", 1.0) == 1.0 and not r["disturbance"]]
    assert all(r["passed"] for r in nominal)
    light = [r for r in runs if r["mismatch"].get("mass") == 0.8 and not r["disturbance"]]
    assert not any(r["passed"] for r in light)  # 8 cm sag > 8 cm target (see the module doc)
    # the success flag is the scenario's own evaluation of the criteria
    for r in runs:
        assert r["passed"] == (r["status"] == "ok" and all(c["passed"] for c in r["checks"]))


def test_process_pool_gives_the_same_table(reference):
    pooled = run_sweep(tiny_hover, GRID, SEEDS, workers=2, progress=False, chunksize=3, **KW)
    assert pooled.table() == reference.table()
    # really other processes (how many of the two got work depends on their start-up)
    assert all(int(r["worker"].rsplit(":", 1)[1]) != os.getpid() for r in pooled.runs)


def test_dask_local_cluster_gives_the_same_table(reference):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        res = run_sweep(tiny_hover, GRID, SEEDS, scheduler=cluster.scheduler_address,
                        progress=False, **KW)
    assert res.table() == reference.table()


# ---------------------------------------------------------------------------- resume

def test_interrupted_sweep_resumes_without_recomputing(reference, tmp_path):
    out = tmp_path / "sw"
    part = run_sweep(tiny_hover, GRID, SEEDS, workers=0, out_dir=out, progress=False, limit=5, **KW)
    assert not part.complete and part.computed == 5 and len(part.runs) == 5
    log = (out / "runs.jsonl").read_text().splitlines()
    assert len(log) == 5
    # a kill in the middle of writing a line leaves a torn last line: it is dropped, not trusted
    with open(out / "runs.jsonl", "a") as fh:
        fh.write(log[0][: len(log[0]) // 2])
    full = run_sweep(tiny_hover, GRID, SEEDS, workers=0, out_dir=out, progress=False, **KW)
    assert full.complete and full.reused == 5 and full.computed == len(reference.runs) - 5
    assert full.table() == reference.table()
    again = run_sweep(tiny_hover, GRID, SEEDS, workers=0, out_dir=out, progress=False, **KW)
    assert again.computed == 0 and again.table() == reference.table()
    # more seeds: only the new seed's runs are computed
    more = run_sweep(tiny_hover, GRID, SEEDS + 1, workers=0, out_dir=out, progress=False, **KW)
    assert more.computed == 3 * 2 * 2 and more.reused == len(reference.runs)
    # another code version invalidates every run
    new = run_sweep(tiny_hover, GRID, SEEDS, workers=0, out_dir=out, progress=False, limit=1,
                    disturbance="both", code="test2")
    assert new.reused == 0 and new.computed == 1


# ---------------------------------------------------------------------------- tables and files

def test_outputs_agree_with_the_runs(reference, tmp_path):
    res = run_sweep(tiny_hover, GRID, SEEDS, workers=0, out_dir=tmp_path, progress=False, **KW)
    assert res.table() == reference.table()
    with open(tmp_path / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(res.runs)
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["n_runs"] == len(rows) and doc["complete"]
    # cell success rates recomputed from the CSV, independently of the aggregation code
    by_cell: dict[int, list[int]] = {}
    for r in rows:
        by_cell.setdefault(int(r["cell"]), []).append(int(r["passed"]))
    assert len(doc["cells"]) == len(by_cell) == 12
    for c in doc["cells"]:
        assert c["success_rate"] == pytest.approx(np.mean(by_cell[c["cell"]]))
        assert c["n"] == SEEDS and c["success_lo95"] <= c["success_rate"] <= c["success_hi95"]
        vals = [float(r["position_max_m"]) for r in rows
                if int(r["cell"]) == c["cell"] and r["position_max_m"] != ""]
        assert c["position_max_m_p95"] == pytest.approx(np.percentile(vals, 95))
        assert c["position_max_m_max"] == pytest.approx(max(vals))
    with open(tmp_path / "cells.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 12
    png = (tmp_path / "heatmap.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    # envelope edge (with the disturbance, the last setting): the mass range whose success
    # rate is >= 0.9, for each motor lag
    g = sweep.success_grid(res.cells, res.axes[0], res.axes[1], disturbance=True)
    for j, e in enumerate(doc["envelope_edge"]):
        inside = [v for v, s in zip(res.axes[0].values, g[j]) if s >= 0.9]
        if e["x_lo"] is None:
            assert not inside
        else:
            assert e["x_lo"] in inside and e["x_hi"] in inside and 4.0 not in inside
            assert e["nominal_inside"] == (1.0 in inside)


def test_envelope_edge_ranges():
    x = Axis("mass", values=(0.6, 0.8, 1.0, 1.2, 1.4, 1.6))
    y = Axis("motor_lag", values=(0.0, 0.1, 0.2))
    rates = [[1, 1, 1, 0, 1, 1],   # around the nominal: 0.6..1.0, open at the low end
             [1, 0, 0, 1, 1, 1],   # nominal fails: the widest range, 1.2..1.6
             [0, 0, 0, 0, 0, 0]]   # nothing
    cells = [{"mass": xv, "motor_lag": yv, "disturbance": True, "n": 10, "passed": 10 * rates[j][i]}
             for j, yv in enumerate(y.values) for i, xv in enumerate(x.values)]
    e = sweep.envelope_edge(cells, x, y, threshold=0.9)
    assert (e[0]["x_lo"], e[0]["x_hi"], e[0]["nominal_inside"], e[0]["open_lo"], e[0]["open_hi"]) == \
        (0.6, 1.0, True, True, False)
    assert (e[1]["x_lo"], e[1]["x_hi"], e[1]["nominal_inside"], e[1]["open_hi"]) == (1.2, 1.6, False, True)
    assert e[2]["x_lo"] is None and [d["y"] for d in e] == [0.0, 0.1, 0.2]


def test_success_grid_pools_other_axes():
    ax_x = Axis("mass", values=(1.0, 2.0))
    cells = [{"mass": 1.0, "motor_lag": 0.0, "disturbance": True, "n": 4, "passed": 4},
             {"mass": 1.0, "motor_lag": 0.1, "disturbance": True, "n": 4, "passed": 0},
             {"mass": 2.0, "motor_lag": 0.0, "disturbance": True, "n": 4, "passed": 1}]
    g = sweep.success_grid(cells, ax_x, None)
    np.testing.assert_allclose(g, [[0.5, 0.25]])


def test_cli_sweep_hover(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    sweep.add_arguments(parser)
    out = tmp_path / "cli"
    args = parser.parse_args(["hover", "--grid", "mass=0.9:1.1:3", "--seeds", "2", "--duration", "0.3",
                              "--workers", "0", "--disturbance", "off", "--out", str(out),
                              "--no-progress"])
    assert sweep.run_cli(args) == 0
    text = capsys.readouterr().out
    assert "6 runs (6 computed, 0 reused)" in text and "envelope" in text
    doc = sweep.load_sweep(out)
    # open-loop hover holds only on the exact model mass
    assert [c["success_rate"] for c in doc["cells"]] == [0.0, 1.0, 0.0]
    bad = parser.parse_args(["hover", "--grid", "weight=1:2:3", "--out", str(out)])
    assert sweep.run_cli(bad) == 1
    assert "unknown mismatch axis 'weight'" in capsys.readouterr().err
    assert math.isfinite(doc["success_rate"])


def test_bench_script_quick(tmp_path):
    from support import load_script

    mod = load_script("bench_sweep")
    assert mod.main(["--quick", "--scenario", "hover", "--executors", "inprocess", "--target",
                     "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "bench_sweep.json").read_text())
    assert doc["throughput"]["in-process (workers=0)"]["runs"] == 4
    assert doc["target"]["runs"] == 4 and (tmp_path / "sweeps" / "hover" / "heatmap.png").exists()
