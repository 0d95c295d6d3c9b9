"""Plan the looping with the SQP, execute it with TVLQR on MuJoCo, record it.

Writes ``runs/sqp_loop/`` : ``sqp_loop.rrd`` (Rerun), ``sqp_loop.npz``
(trajectory), ``sqp_loop.json`` (criteria, SQP statistics).

Usage: ``python scripts/sqp_loop.py [--plant mujoco|model] [--no-record] [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "runs" / "sqp_loop"))
    args = ap.parse_args(argv)
    import quadsim

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = quadsim.scenario("sqp_loop")
    z, u, res = sc.extras["plan"]()
    traj = quadsim.simulate(sc, plant=args.plant, record=None if args.no_record else out / "sqp_loop.rrd")
    traj.save(out / "sqp_loop.npz")
    ev = sc.evaluate(traj)
    report = {
        "evaluation": ev,
        "sqp": {"status": res.status.value, "iterations": res.iterations, "solve_time_s": res.solve_time,
                "cost": res.cost, "kkt": {"stationarity": res.kkt.stationarity,
                                          "feasibility": res.kkt.feasibility,
                                          "complementarity": res.kkt.complementarity},
                "steps": [e.step for e in res.log]},
        "plan": {"thrust_min": float(u.min()), "thrust_max": float(u.max()),
                 "altitude_min": float(z[:, 2].min()), "altitude_max": float(z[:, 2].max())},
    }
    (out / "sqp_loop.json").write_text(json.dumps(report, indent=2, default=float))
    for c in ev["checks"]:
        print(f"{'PASS' if c['passed'] else 'FAIL'}  {c['name']}: {c['value']:.4g} ({c['op']} {c['target']:.4g})")
    print(f"SQP: {res.status.value} in {res.iterations} iterations, {res.solve_time:.2f} s")
    return report


if __name__ == "__main__":
    main()
