"""Time-varying LQR tracking of the unit circle on MuJoCo (issue 3): tvlqr_circle and tvlqr_circle_pi4.

For each scenario, without and with the course disturbance: saves the run
(``.npz``), a plot (``.png``) and, unless ``--no-record``, the Rerun recording
(``.rrd``: the reference circle, the travelled path, the kicks); prints the
position RMS after 1 s, the time back within 5 cm after each kick and the
scenario's criteria.  ``--compare-naive`` adds the seeds' naive linearization
(theta held, hover thrust; plain TVLQR without the nested saturations, which
are centred on the linearization point) next to the flat one.

    .venv/bin/python scripts/track_circle.py [--seed 0] [--mismatch mass=0.8] [--compare-naive] [--quick]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    import quadsim
    from quadsim.metrics import tracking_rms
    from quadsim.scenarios.lqr import circle_plan, recovery_times

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mismatch", nargs="*", default=[], help="plant mismatch, k=v (e.g. mass=0.8)")
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--compare-naive", action="store_true")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--quick", action="store_true", help="tvlqr_circle only, 2 s, no files but the npz")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "track_circle")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    names = ["tvlqr_circle"] if a.quick else ["tvlqr_circle", "tvlqr_circle_pi4"]
    variants = ["flat"] + (["naive"] if a.compare_naive else [])
    results = {}
    for name in names:
        sc = quadsim.scenario(name)
        for lin in variants:
            ctrl_factory = sc.controller
            if lin == "naive":
                from controllers.tvlqr import TVLQRController

                # No nested saturations here: they are centred on the linearization
                # point, and around theta = pi/4 they exclude the tilt the circle needs.
                _, plan = circle_plan(sc.params, theta=sc.extras["theta_des"] or 0.0, linearize="naive")
                ctrl_factory = lambda plan=plan: TVLQRController(sc.params, plan)  # noqa: E731
            for case, dist in (("calm", False), ("kicks", True)):
                stem = a.out / f"{name}_{lin}_{case}"
                record = None if (a.no_record or a.quick) else stem.with_suffix(".rrd")
                traj = quadsim.simulate(sc, controller=ctrl_factory(), plant=a.plant, disturbance=dist,
                                        mismatch=a.mismatch or None, seed=a.seed,
                                        duration=2.0 if a.quick else None, record=record)
                traj.save(stem.with_suffix(".npz"))
                if not a.quick:
                    from quadsim.plots import plot_trajectory

                    plot_trajectory(traj, stem.with_suffix(".png"), title=f"{name} ({lin}, {case})")
                ev = sc.evaluate(traj)
                rec = recovery_times(traj) if dist else np.array([])
                key = f"{name}/{lin}/{case}"
                results[key] = {
                    "passed": ev["passed"], "position_rms_after_1s_m": tracking_rms(traj, t_from=1.0),
                    "theta_rms_error_rad": tracking_rms(traj, t_from=1.0, component="angle"),
                    "recovery_to_5cm_s": rec.tolist(),
                    "checks": [{k: c[k] for k in ("name", "value", "target", "passed")} for c in ev["checks"]],
                }
                r = results[key]
                print(f"{key}: {'PASS' if ev['passed'] else 'FAIL'}  position RMS {r['position_rms_after_1s_m']:.4f} m"
                      f"  theta RMS error {r['theta_rms_error_rad']:.3f} rad")
                if dist:
                    print("  time back within 5 cm after each kick [s]:", np.round(rec, 2).tolist())
    (a.out / "track_circle.json").write_text(json.dumps(results, indent=1))
    return results


if __name__ == "__main__":
    main()
