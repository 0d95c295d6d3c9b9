"""How far the iLQR plans' waypoints land under the course disturbance (issue 4), over many seeds.

For each task, seed and executor -- ``tvlqr``: the scenario's controller (the
plan with TVLQR feedback, no re-planning); ``replan``: the same tracker that
re-plans the rest of the task with iLQR from the measured state when pushed
more than 2 cm / 0.05 rad off its plan -- on MuJoCo with the course
disturbance (uniform(-1, 1) kicks on vx, vy, omega after every second): the
position [m] / theta [rad] errors at t = 5 s and at T.  (Re-planning is
treated as instantaneous in simulated time; its wall time is reported.)  Prints per-seed rows and a summary (median, p90, max, share
within the nominal 5 cm / 0.05 rad and within 10 cm / 0.1 rad), and writes
``disturbance_study.json`` and ``disturbance_study.png`` under ``--out``
(default ``runs/ilqr_disturbance``).

    .venv/bin/python scripts/ilqr_disturbance_study.py [--seeds 20] [--tasks ilqr_flip ilqr_vertical] [--quick]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def run_task(name: str, seeds, plant: str = "mujoco", mode: str = "tvlqr") -> list[dict]:
    import quadsim
    from quadsim.metrics import waypoint_errors
    from quadsim.scenarios.ilqr import replanning_controller

    sc = quadsim.scenario(name)
    rows = []
    for seed in seeds:
        ctrl = sc.controller() if mode == "tvlqr" else replanning_controller(name)
        traj = quadsim.simulate(sc, controller=ctrl, plant=plant, disturbance=True, seed=seed)
        errs = waypoint_errors(traj)
        row = {"seed": int(seed), "status": traj.status,
               "saturated": int(np.nansum(traj.solver.get("saturated", [0])))}
        if mode == "replan":
            rt = traj.solver["replan_time"]
            row["replans"] = int(np.nanmax(traj.solver["replans"]))
            row["replan_time_median_s"] = float(np.median(rt[rt > 0])) if np.any(rt > 0) else 0.0
        for e in errs:
            tag = f"t{e['time']:g}"
            row[f"{tag}_position"] = e["position"]
            row[f"{tag}_angle"] = e["angle"]
        rows.append(row)
        print(f"{name} [{mode}] seed {seed:2d}: " + ", ".join(
            f"t={e['time']:g}s {100 * e['position']:.1f} cm / {e['angle']:.3f} rad" for e in errs)
            + f"  (saturated {row['saturated']}"
            + (f", {row['replans']} re-plans, median {1e3 * row['replan_time_median_s']:.0f} ms"
               if mode == "replan" else "") + ")", flush=True)
    return rows


def summarize(rows) -> dict:
    out = {}
    for key in [k for k in rows[0] if k.endswith(("_position", "_angle"))]:
        v = np.array([r[key] for r in rows])
        tight, loose = (0.05, 0.10)
        out[key] = {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                    "max": float(v.max()), "within_nominal": float(np.mean(v <= tight)),
                    "within_10cm_0.1rad": float(np.mean(v <= loose))}
    both = np.array([all(r[k] <= 0.05 for k in r if k.endswith(("_position", "_angle"))) for r in rows])
    out["all_waypoints_within_nominal"] = float(both.mean())
    return out


def plot(results, path):
    results = {f"{n} [{m}]": rows for (n, m), rows in results.items()}
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for name, rows in results.items():
        for j, (t, marker) in enumerate((("t5", "o"), ("t10", "s"))):
            axes[0].scatter([r[f"{t}_position"] * 100 for r in rows], [r[f"{t}_angle"] for r in rows],
                            marker=marker, label=f"{name} at {t[1:]} s", alpha=0.7)
    axes[0].axvline(5, color="k", lw=0.7, ls="--")
    axes[0].axhline(0.05, color="k", lw=0.7, ls="--")
    axes[0].set_xlabel("position error [cm]")
    axes[0].set_ylabel("theta error [rad]")
    axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3)
    names = list(results)
    data = [[r[f"{t}_position"] * 100 for r in results[n]] for n in names for t in ("t5", "t10")]
    axes[1].boxplot(data, tick_labels=[f"{n[5:]}\n{t} s" for n in names for t in ("5", "10")])
    axes[1].set_yscale("log")
    axes[1].tick_params(axis="x", labelsize=6)
    axes[1].axhline(5, color="k", lw=0.7, ls="--")
    axes[1].set_ylabel("position error [cm]")
    axes[1].grid(alpha=0.3)
    fig.suptitle("iLQR plans under the course disturbance (MuJoCo): TVLQR feedback only vs re-planning")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="*", default=["ilqr_flip", "ilqr_vertical"])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--modes", nargs="*", default=["tvlqr", "replan"], choices=["tvlqr", "replan"])
    ap.add_argument("--quick", action="store_true", help="2 seeds of ilqr_vertical (smoke test)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "ilqr_disturbance")
    a = ap.parse_args(argv)
    if a.quick:
        a.seeds, a.tasks = 2, ["ilqr_vertical"]
    a.out.mkdir(parents=True, exist_ok=True)
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    results = {(name, mode): run_task(name, seeds, a.plant, mode) for name in a.tasks for mode in a.modes}
    summary = {f"{name} [{mode}]": summarize(rows) for (name, mode), rows in results.items()}
    for name, s in summary.items():
        print(f"\n{name} over {a.seeds} seeds:")
        for key, v in s.items():
            if isinstance(v, dict):
                unit, scale = ("cm", 100) if key.endswith("position") else ("rad", 1)
                print(f"  {key}: median {scale * v['median']:.3g} {unit}, p90 {scale * v['p90']:.3g}, "
                      f"max {scale * v['max']:.3g}; within 5 cm/0.05 rad {100 * v['within_nominal']:.0f} %, "
                      f"within 10 cm/0.1 rad {100 * v['within_10cm_0.1rad']:.0f} %")
        print(f"  runs with every waypoint within 5 cm / 0.05 rad: {100 * s['all_waypoints_within_nominal']:.0f} %")
    rows = {f"{name} [{mode}]": r for (name, mode), r in results.items()}
    (a.out / "disturbance_study.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=1))
    plot(results, a.out / "disturbance_study.png")
    return summary


if __name__ == "__main__":
    main()
