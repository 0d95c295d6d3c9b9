"""lqr_hover on MuJoCo, without and with the course disturbance (issue 3).

Writes, under ``--out`` (default ``runs/lqr_hover``): ``lqr_hover_<case>.npz``,
``.png`` and, unless ``--no-record``, the Rerun recording ``.rrd`` (the kicks
are drawn as arrows); prints the scenario's criteria and, with the
disturbance, the distance from the origin 0.9 s after every kick.

    .venv/bin/python scripts/lqr_hover.py [--seed 0] [--mismatch mass=1.2] [--quick]
    .venv/bin/python scripts/lqr_hover.py --mismatch mass=0.7 --seed 25 --recovery   # the supervised re-plan option
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    import quadsim
    from quadsim.metrics import distance_after_kicks

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mismatch", nargs="*", default=[], help="plant mismatch, k=v (e.g. mass=1.2)")
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--no-record", action="store_true", help="skip the Rerun recordings")
    ap.add_argument("--quick", action="store_true", help="2 s runs, no recording or plots (smoke test)")
    ap.add_argument("--recovery", action="store_true",
                    help="with the supervised kick re-plan (HOVER_RECOVERY, controllers.lqr.KickRecoveryHover)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "lqr_hover")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    sc = quadsim.scenario("lqr_hover")
    if a.recovery:
        from quadsim.scenarios.lqr import HOVER_RECOVERY
        sc.extras["actuator"] = dict(sc.extras["actuator"], recovery=dict(HOVER_RECOVERY))
    results = {}
    for case, dist in (("calm", False), ("kicks", True)):
        stem = a.out / f"lqr_hover_{case}"
        record = None if (a.no_record or a.quick) else stem.with_suffix(".rrd")
        traj = quadsim.simulate(sc, plant=a.plant, disturbance=dist, mismatch=a.mismatch or None,
                                seed=a.seed, duration=2.0 if a.quick else None, record=record)
        traj.save(stem.with_suffix(".npz"))
        if not a.quick:
            from quadsim.plots import plot_trajectory

            plot_trajectory(traj, stem.with_suffix(".png"), title=f"lqr_hover ({case}, seed {a.seed})")
        ev = sc.evaluate(traj)
        d = distance_after_kicks(traj, 0.9, target=(0.0, 0.0)) if dist else np.array([])
        results[case] = {"passed": ev["passed"], "checks": [{k: c[k] for k in ("name", "value", "target", "passed")}
                                                            for c in ev["checks"]],
                         "distance_0.9s_after_kicks_m": d.tolist()}
        print(f"{case}: {'PASS' if ev['passed'] else 'FAIL'}")
        for c in ev["checks"]:
            print(f"  {c['name']}: {c['value']:.4f} ({c['op']} {c['target']})")
        if dist:
            print("  distance 0.9 s after each kick [m]:", np.round(d, 3).tolist())
    (a.out / "lqr_hover.json").write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
