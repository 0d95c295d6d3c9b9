"""ilqr_vertical: plan with iLQR, execute with TVLQR feedback on MuJoCo, plot and record (issue 4).

Writes, under ``--out`` (default ``runs/ilqr_vertical``): ``ilqr_vertical_plan.png`` (initial
guess and plan, states and thrusts, cost per iteration), ``ilqr_vertical.rrd`` (Rerun
recording of the closed loop), ``ilqr_vertical_closed_loop.png``, ``ilqr_vertical.npz`` and
``ilqr_vertical.json`` (plan statistics, waypoint errors, criteria).

    .venv/bin/python scripts/ilqr_vertical.py [--plant model] [--mismatch mass=1.1] [--disturbance --seed 3] [--quick]
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    from quadsim.scenarios.ilqr import script_main

    return script_main("ilqr_vertical", argv, default_out=ROOT / "runs" / "ilqr_vertical")


if __name__ == "__main__":
    main()
