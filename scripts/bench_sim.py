"""Closed-loop speed of a 10 s hover run: simulated seconds per wall-clock second.

Each plant, with and without recording, median of ``--repeat`` runs after one
warm-up run.  Target (issue 2): at least 100x real time on the MuJoCo plant
without recording.

    .venv/bin/python scripts/bench_sim.py [--repeat 7]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import quadsim


def measure(sc, plant: str, record: bool, repeat: int, folder: Path, duration=None) -> float:
    times = []
    for k in range(repeat + 1):
        path = folder / f"bench_{plant}_{k}.rrd" if record else None
        t0 = time.perf_counter()
        traj = quadsim.simulate(sc, plant=plant, record=path, duration=duration)
        times.append(time.perf_counter() - t0)
    sim_seconds = traj.steps * traj.dt
    return sim_seconds / statistics.median(times[1:])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--duration", type=float, default=None, help="simulated time [s] (default: 10 s)")
    args = ap.parse_args(argv)
    sc = quadsim.scenario("hover")
    print(f"hover, {sc.steps} steps of {sc.params.dt} s; median of {args.repeat} runs")
    print(f"{'plant':8s} {'recording':10s} {'x real time':>12s}")
    speeds = {}
    with tempfile.TemporaryDirectory() as tmp:
        for plant in ("mujoco", "model"):
            for record in (False, True):
                speed = measure(sc, plant, record, args.repeat, Path(tmp), args.duration)
                speeds[(plant, record)] = speed
                print(f"{plant:8s} {'yes' if record else 'no':10s} {speed:12.0f}")
    return speeds


if __name__ == "__main__":
    main()
