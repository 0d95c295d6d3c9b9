"""The lqr_hover seed sweep (issue 3) and its mass-mismatch study, on MuJoCo.

For each case (a plant mismatch) and seed: run ``lqr_hover`` with the course
disturbance and record the worst distance from the origin 0.9 s after a kick
(``quadsim.metrics.distance_after_kicks(traj, 0.9, target=origin)``), the
largest distance, the commanded-thrust range and whether the run stayed
finite.  Prints a table (worst, median, p90 over seeds) and writes
``sweep_lqr_hover.json`` / ``.csv`` under ``--out`` (default ``runs/sweep_lqr_hover``).

    .venv/bin/python scripts/sweep_lqr_hover.py              # 100 seeds, the target cases
    .venv/bin/python scripts/sweep_lqr_hover.py --mass-study # + mass x0.5..x1.6, 20 seeds
    .venv/bin/python scripts/sweep_lqr_hover.py --quick      # smoke test
"""

from __future__ import annotations

import argparse
import csv
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

TARGET_CASES = [{}, {"mass": 0.8}, {"mass": 1.2}]
ENVELOPE_CASES = [{"mass": 0.7}, {"mass": 1.3}, {"motor_lag": 0.03}, {"delay": 1},
                  {"mass": 0.7, "motor_lag": 0.03, "delay": 1},
                  {"mass": 1.3, "motor_lag": 0.03, "delay": 1}]
MASS_STUDY = [0.5, 0.55, 0.6, 0.65, 1.4, 1.5, 1.6, 1.7]


def run_one(args):
    case, seed = args
    import quadsim
    from quadsim.scenarios.lqr import worst_distance_after_kicks

    sc = quadsim.scenario("lqr_hover")
    try:
        traj = quadsim.simulate(sc, plant="mujoco", disturbance=True, mismatch=case, seed=seed)
    except quadsim.SimulationError as exc:
        traj = exc.trajectory
    ok = bool(traj.ok and np.all(np.isfinite(traj.states)))
    dist = np.linalg.norm(traj.states[:, [0, 2]], axis=1)
    return {
        "case": json.dumps(case, sort_keys=True), "seed": seed, "ok": ok,
        "worst_after_kick_m": worst_distance_after_kicks(traj, 0.9),
        "max_distance_m": float(np.nanmax(dist)) if ok else float("inf"),
        "u_min": float(np.min(traj.controls)), "u_max": float(np.max(traj.controls)),
        "saturated_fraction": float(np.mean(np.any((traj.controls <= 1e-9) | (traj.controls >= 10 - 1e-9), axis=1))),
    }


def summarize(rows):
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        w = np.array([r["worst_after_kick_m"] for r in rs])
        out.append({
            "case": case, "seeds": len(rs), "diverged": int(sum(not r["ok"] or r["max_distance_m"] > 1.0 for r in rs)),
            "worst_m": float(np.max(w)), "median_m": float(np.median(w)), "p90_m": float(np.percentile(w, 90)),
            "seeds_over_0.40": int(np.sum(w > 0.40)),
            "max_distance_m": float(np.max([r["max_distance_m"] for r in rs])),
            "u_range": [float(min(r["u_min"] for r in rs)), float(max(r["u_max"] for r in rs))],
        })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--envelope-seeds", type=int, default=30)
    ap.add_argument("--mass-study", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="2 seeds, the nominal case only")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "sweep_lqr_hover")
    a = ap.parse_args(argv)
    jobs = []
    if a.quick:
        jobs = [({}, s) for s in range(2)]
    else:
        jobs += [(c, s) for c in TARGET_CASES for s in range(a.seeds)]
        jobs += [(c, s) for c in ENVELOPE_CASES for s in range(a.envelope_seeds)]
        if a.mass_study:
            jobs += [({"mass": m}, s) for m in MASS_STUDY for s in range(20)]
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            rows = list(ex.map(run_one, jobs, chunksize=4))
    else:
        rows = [run_one(j) for j in jobs]
    table = summarize(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "sweep_lqr_hover.json").write_text(json.dumps({"summary": table, "runs": rows}, indent=1))
    with open(a.out / "sweep_lqr_hover.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'case':45s} {'seeds':>5s} {'div':>4s} {'worst':>7s} {'median':>7s} {'p90':>7s} {'>0.40':>5s} {'maxdist':>7s}  u range")
    for t in table:
        print(f"{t['case']:45s} {t['seeds']:5d} {t['diverged']:4d} {t['worst_m']:7.3f} {t['median_m']:7.3f} "
              f"{t['p90_m']:7.3f} {t['seeds_over_0.40']:5d} {t['max_distance_m']:7.3f}  "
              f"[{t['u_range'][0]:.2f}, {t['u_range'][1]:.2f}]")
    return table


if __name__ == "__main__":
    main()
