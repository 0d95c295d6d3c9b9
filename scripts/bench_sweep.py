"""Sweep throughput (runs/s) by executor, and the issue-7 target sweep of lqr_hover.

    python scripts/bench_sweep.py                  # throughput: 1 / 2 local workers, 2-worker Dask
    python scripts/bench_sweep.py --target         # + mass 0.5..1.5 x motor lag 0..50 ms x 10 seeds
    python scripts/bench_sweep.py --quick          # a few runs of each (smoke test)

Throughput: the same fixed set of runs (``--runs``, with the course disturbance)
is swept ``--repeat`` times by each executor, and the script prints the median
(and slow-end p5) of runs/s and the median and p95 of the wall time.  The
wall time of a local pool includes starting its worker processes (what
``quadsim sweep`` costs a user); the Dask cluster is started before the
clock starts (a cluster is normally already up), the client's
connection is timed.  "Steady" runs/s leaves out each worker's once-per-process
set-up (building the scenario and its controller): runs / (sum of the runs'
wall times / workers).  The load average is printed next to the numbers: the
machine may be shared.  Results go to ``OUT/bench_sweep.json``; the target
sweep's table, heat map and log to ``OUT/sweeps/lqr_hover`` (where
``quadsim report OUT`` finds them).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGET_GRID = ["mass=0.5:1.5:11", "motor_lag=0:0.05:11"]


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"


def _scenario(name: str) -> str:
    import quadsim

    if name in quadsim.scenario_names():
        return name
    print(f"{name} is not available yet; benchmarking 'hover' instead")
    return "hover"


def nworkers(kw) -> int:
    return 2 if "workers" not in kw else max(1, kw["workers"])


def throughput(scenario: str, runs: int, repeat: int, executors, code: str, duration=None) -> dict:
    from quadsim.sweep import run_sweep

    seeds = max(1, runs // 4)
    grid = ["mass=0.9,1.1", "motor_lag=0,0.02"]  # 4 cells x seeds
    out = {}
    for label, kw, setup in executors:
        rates, walls, steady = [], [], []
        ctx = setup() if setup else None
        try:
            for _ in range(repeat):
                extra = dict(kw)
                if ctx is not None:
                    extra["scheduler"] = ctx.scheduler_address
                t0 = time.perf_counter()
                res = run_sweep(scenario, grid, seeds, disturbance=True, progress=False, code=code,
                                duration=duration, **extra)
                wall = time.perf_counter() - t0
                walls.append(wall)
                rates.append(len(res.runs) / wall)
            per_run = float(np.median([r["wall_s"] for r in res.runs]))
            cpu_run = float(np.median([r["cpu_s"] for r in res.runs]))
            setup = float(max(r["setup_s"] for r in res.runs))
            # steady state: the workers' busy time without the once-per-process set-up
            busy = sum(r["wall_s"] for r in res.runs) / max(1, nworkers(kw))
            steady.append(len(res.runs) / busy)
        finally:
            if ctx is not None:
                ctx.close()
        out[label] = {"runs": len(res.runs), "repeat": repeat, "runs_per_s_median": float(np.median(rates)),
                      "runs_per_s_p5": float(np.percentile(rates, 5)), "wall_s_median": float(np.median(walls)),
                      "wall_s_p95": float(np.percentile(walls, 95)),
                      "sim_s_per_run_median": per_run, "cpu_s_per_run_median": cpu_run,
                      "setup_s_max": setup, "steady_runs_per_s_median": float(np.median(steady)),
                      "load": _load()}
        r = out[label]
        print(f"{label:28s} {r['runs']:4d} runs  {r['runs_per_s_median']:6.2f} runs/s median "
              f"(p5 {r['runs_per_s_p5']:.2f}), wall median {r['wall_s_median']:.1f} s p95 {r['wall_s_p95']:.1f} s, "
              f"per run in the worker {1e3 * per_run:.0f} ms wall / {1e3 * cpu_run:.0f} ms CPU; "
              f"set-up per process {setup:.1f} s; steady {r['steady_runs_per_s_median']:.2f} runs/s; "
              f"load {r['load']}", flush=True)
    return out


def target(scenario: str, out: Path, seeds: int, workers, code: str, duration=None) -> dict:
    from quadsim.sweep import run_sweep, _summary_lines

    load0 = _load()
    t0 = time.perf_counter()
    res = run_sweep(scenario, TARGET_GRID, seeds, disturbance=True, workers=workers,
                    out_dir=out / "sweeps" / scenario, resume=False, progress=True, code=code,
                    duration=duration)
    wall = time.perf_counter() - t0
    for line in _summary_lines(res):
        print(line)
    return {"scenario": scenario, "grid": TARGET_GRID, "seeds": seeds, "runs": len(res.runs),
            "wall_s": wall, "runs_per_s": len(res.runs) / wall, "success_rate": res.success_rate,
            "envelope_edge": list(res.edge), "load_before": load0, "load_after": _load(),
            "out": str(out / "sweeps" / scenario)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="lqr_hover")
    ap.add_argument("--out", default=str(ROOT / "runs"))
    ap.add_argument("--runs", type=int, default=80, help="runs per throughput measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--target", action="store_true", help="also run the 1,210-run target sweep")
    ap.add_argument("--target-only", action="store_true", help="only the target sweep")
    ap.add_argument("--seeds", type=int, default=10, help="seeds per cell of the target sweep")
    ap.add_argument("--executors", default="inprocess,pool1,pool2,dask",
                    help="comma list of inprocess, pool1, pool2, dask (default all)")
    ap.add_argument("--quick", action="store_true",
                    help="tiny sizes, 1 s runs, target sweep in-process (smoke test)")
    args = ap.parse_args(argv)
    if args.quick:
        args.runs, args.repeat, args.seeds = 4, 1, 1

    from quadsim.sweep import code_version

    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = _scenario(args.scenario)
    code = code_version()
    ncpu = os.cpu_count()
    print(f"scenario {scenario}, {ncpu} cores, code {code}, load {_load()}")
    result = {"scenario": scenario, "cores": ncpu, "code": code}

    def dask_cluster():
        from distributed import LocalCluster

        return LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)

    if not args.target_only:
        wanted = set(args.executors.split(","))
        executors = [e for key, e in (("inprocess", ("in-process (workers=0)", {"workers": 0}, None)),
                                      ("pool1", ("local pool, 1 worker", {"workers": 1}, None)),
                                      ("pool2", ("local pool, 2 workers", {"workers": 2}, None)))
                     if key in wanted]
        if "dask" in wanted:
            try:
                import distributed  # noqa: F401

                executors.append(("Dask LocalCluster, 2 workers", {}, dask_cluster))
            except ImportError:
                print("dask.distributed not installed: no Dask measurement")
        result["throughput"] = throughput(scenario, args.runs, args.repeat, executors, code,
                                          1.0 if args.quick else None)
    if args.target or args.target_only:
        if args.quick:
            global TARGET_GRID
            TARGET_GRID = ["mass=0.9,1.1", "motor_lag=0,0.05"]
        result["target"] = target(scenario, out, args.seeds, 0 if args.quick else None, code,
                                  1.0 if args.quick else None)
        t = result["target"]
        print(f"target sweep: {t['runs']} runs in {t['wall_s']:.1f} s ({t['runs_per_s']:.2f} runs/s), "
              f"load {t['load_before']} -> {t['load_after']}")
    (out / "bench_sweep.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {out / 'bench_sweep.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
