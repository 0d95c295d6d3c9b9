"""Run the looping MPC on MuJoCo (optionally with the course disturbance), record it.

The recording draws the MPC's planned horizon (``ctrl.plan``) at every step.
Writes ``runs/mpc_loop/<scenario>[_dist<seed>].{rrd,npz,json}``.

Usage: ``python scripts/mpc_loop.py [--scenario mpc_loop|mpc_loop_seed] [--mode rti|converged]
[--disturbance] [--seeds 20] [--plant mujoco|model] [--no-record] [--quick] [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="mpc_loop", choices=["mpc_loop", "mpc_loop_seed"])
    ap.add_argument("--mode", default="rti", choices=["rti", "converged"])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--disturbance", action="store_true")
    ap.add_argument("--seeds", type=int, default=1, help="with --disturbance: seeds 0..n-1")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--quick", action="store_true", help="2 s only, no recording")
    ap.add_argument("--out", default=str(ROOT / "runs" / "mpc_loop"))
    args = ap.parse_args(argv)
    import quadsim
    from quadsim.scenarios.loop import _mpc_controller, closed_loop_cost, full_horizon_optimum

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = quadsim.scenario(args.scenario)
    results = []
    for seed in range(args.seeds if args.disturbance else 1):
        tag = f"{args.scenario}_{args.mode}" + (f"_dist{seed}" if args.disturbance else "")
        ctrl = _mpc_controller(sc, args.mode)
        record = None if (args.no_record or args.quick) else out / f"{tag}.rrd"
        traj = quadsim.simulate(sc, controller=ctrl, plant=args.plant, disturbance=args.disturbance,
                                seed=seed, record=record, duration=2.0 if args.quick else None)
        traj.save(out / f"{tag}.npz")
        ev = sc.evaluate(traj) if not args.quick else {"passed": None, "checks": []}
        t = np.asarray(traj.solver["solve_time"]) * 1e3
        r = {"tag": tag, "seed": seed, "evaluation": ev, "solve_time_median_ms": float(np.median(t)),
             "solve_time_p95_ms": float(np.percentile(t, 95)),
             "qp_failures": int(np.sum(np.asarray(traj.solver["status"]) >= 2))}
        if args.scenario == "mpc_loop_seed" and not args.quick:
            opt = full_horizon_optimum(sc.params.name, sc.steps)[0]
            r["closed_loop_cost"] = closed_loop_cost(traj)
            r["full_horizon_optimum"] = opt
        results.append(r)
        print(f"{tag}: passed={ev['passed']}  solve median {r['solve_time_median_ms']:.2f} ms, "
              f"p95 {r['solve_time_p95_ms']:.2f} ms, QP failures {r['qp_failures']}")
        for c in ev["checks"]:
            print(f"   {'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {c['value']:.4g} "
                  f"({c['op']} {c['target']:.4g})")
    (out / f"{args.scenario}_{args.mode}.json").write_text(json.dumps(results, indent=2, default=float))
    if args.disturbance:
        print(f"passed on {sum(bool(r['evaluation']['passed']) for r in results)} of {len(results)} seeds")
    return results


if __name__ == "__main__":
    main()
