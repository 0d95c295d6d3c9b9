"""Speed of the Chardonnay NLMPC: the first full-horizon solve and every later step.

Runs the closed loop on MuJoCo (the controller's RK4 model matches it to
1e-7; the analytic ``--plant model`` steps with Euler, a real mismatch at
dt = 0.02 s) ``--repeat`` times and prints, per scenario,
the first solve's time and the median / p95 / max of the later steps' solve
times, with SQP iterations and fallback counts.  Targets (issue 6): first
solve <= 2 s, later steps <= 20 ms median.

BLAS threads are pinned to one (``OMP_NUM_THREADS=1``) before numpy loads:
on a 2-core machine shared with other jobs, multi-threaded BLAS on these
100 x 300 products was measured 2-5x slower than one thread.

    .venv/bin/python scripts/bench_nlmpc.py [--scenario chardonnay chardonnay_seated]
        [--repeat 3] [--plant mujoco] [--gauss-newton] [--options JSON] [--out runs/bench_nlmpc]

Wall times are the targets; the CPU-time columns (``time.process_time`` of each
controller call) say what the solve costs when other jobs share the cores.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import quadsim  # noqa: E402
from controllers.nlmpc import clear_plan_cache  # noqa: E402
from quadsim import spill  # noqa: E402
from quadsim.scenarios.chardonnay import controller_for  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def calibration() -> float:
    """Seconds for a fixed numpy workload (100 products of 300 x 300 matrices), taken right
    before each run: this machine's speed drifts by tens of percent between runs (a shared
    host), and the column says whether a slow run was the machine or the code."""
    a = np.random.default_rng(0).random((300, 300))
    t = time.perf_counter()
    for _ in range(100):
        a @ a
    return time.perf_counter() - t


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


class _CPUTimed:
    """The controller, with the CPU time of each call recorded (robust to other jobs' load)."""

    def __init__(self, ctrl):
        self.ctrl, self.cpu = ctrl, []

    @property
    def info(self):
        return self.ctrl.info

    def __call__(self, z, i):
        t = time.process_time()
        u = self.ctrl(z, i)
        self.cpu.append(time.process_time() - t)
        return u


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["chardonnay", "chardonnay_seated"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--plant", default="mujoco", choices=["model", "mujoco"])
    ap.add_argument("--steps", type=int, default=None, help="only the first STEPS control steps (smoke test)")
    ap.add_argument("--quick", action="store_true", help="smoke test: a 3-iteration first solve")
    ap.add_argument("--gauss-newton", action="store_true",
                    help="the older undamped Gauss-Newton first solve (first_lm=None, effort 1e-6) beside "
                         "the default Levenberg-Marquardt one")
    ap.add_argument("--options", type=json.loads, default={},
                    help='further NLMPCOptions as JSON, e.g. \'{"qp_eps_abs": 1e-5, "first_iterations": 24}\'')
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_nlmpc")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    print(f"load average before: {load()}  (2 cores; the machine may be shared)")
    print(f"{'scenario':18s} {'run':>3s} {'first [s]':>9s} {'median [ms]':>11s} {'p95 [ms]':>9s} "
          f"{'max [ms]':>9s} {'CPU first [s]':>13s} {'CPU median [ms]':>15s} {'SQP it.':>7s} "
          f"{'fallbacks':>9s} {'kept %':>7s} {'calib [s]':>9s}")
    for name in args.scenario:
        sc = quadsim.scenario(name)
        for r in range(args.repeat):
            dur = None if args.steps is None else args.steps * sc.params.dt
            clear_plan_cache()  # time the first solve itself, not the in-process plan cache
            kw = dict(args.options, **({"first_iterations": 3} if args.quick else {}))
            if args.gauss_newton:
                kw.update(first_lm=None, effort_weight=1e-6, first_iterations=kw.get("first_iterations", 30))
            calib = calibration()
            ctrl = _CPUTimed(controller_for(sc, **kw))
            traj = quadsim.simulate(sc, controller=ctrl, plant=args.plant, duration=dur)
            cpu = np.asarray(ctrl.cpu[:len(traj.solver["solve_time"])])
            st = traj.solver["solve_time"]
            later = st[1:] * 1e3
            row = {"scenario": name, "run": r, "first_s": float(st[0]),
                   "median_ms": float(np.median(later)) if len(later) else float("nan"),
                   "p95_ms": float(np.percentile(later, 95)) if len(later) else float("nan"),
                   "max_ms": float(np.max(later)) if len(later) else float("nan"),
                   "first_cpu_s": float(cpu[0]),
                   "median_cpu_ms": float(np.median(cpu[1:]) * 1e3) if len(cpu) > 1 else float("nan"),
                   "iterations_first": float(traj.solver["iterations"][0]),
                   "fallbacks": int(np.sum(traj.solver["status"] == 5)),
                   "kept_percent": spill.kept_percent(traj), "load": load(), "calibration_s": calib}
            rows.append(row)
            print(f"{name:18s} {r:3d} {row['first_s']:9.2f} {row['median_ms']:11.1f} {row['p95_ms']:9.1f} "
                  f"{row['max_ms']:9.1f} {row['first_cpu_s']:13.2f} {row['median_cpu_ms']:15.1f} "
                  f"{row['iterations_first']:7.0f} {row['fallbacks']:9d} "
                  f"{row['kept_percent']:7.2f} {calib:9.3f}")
    print(f"load average after: {load()}")
    (args.out / "bench_nlmpc.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
