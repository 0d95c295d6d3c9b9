"""Seed 003, Exercise 2: the rotating vector, solved by the SQP and compared with the closed form.

``x_{k+1} = R(u_k) x_k`` from (1, 0) to (0, 1), cost ``sum_k alpha |x_k|^2 + beta u_k^2``;
the optimum is ``u_k = pi / (2N)``.  Prints the error and the solve time for
each N (default 2, 50, 2021) and writes ``runs/rotating_vector/rotating_vector.json``.

Usage: ``python scripts/rotating_vector.py [--N 2 50 2021] [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--N", type=int, nargs="+", default=[2, 50, 2021])
    ap.add_argument("--out", default=str(ROOT / "runs" / "rotating_vector"))
    args = ap.parse_args(argv)
    from controllers.sqp import SQP, SQPOptions
    from controllers.sqp import rotating_vector_ocp

    opts = SQPOptions(tol_stationarity=1e-10, tol_feasibility=1e-10, tol_complementarity=1e-10,
                      qp_eps_abs=1e-11)
    rows = []
    for N in args.N:
        ocp = rotating_vector_ocp(N)
        t0 = time.perf_counter()
        res = SQP(opts).solve(ocp, None, np.full((N, 1), 1.0 / N))
        wall = time.perf_counter() - t0
        err = float(np.max(np.abs(res.u[:, 0] - np.pi / (2 * N))))
        rows.append({"N": N, "status": res.status.value, "iterations": res.iterations, "max_error": err,
                     "solve_time_s": wall, "qp_time_s": res.qp_time,
                     "steps": [e.step for e in res.log], "load": os.getloadavg()})
        print(f"N = {N:5d}: {res.status.value}, {res.iterations} iterations, max |u - pi/2N| = {err:.2e}, "
              f"{wall:.3f} s (QP {res.qp_time:.3f} s), load {os.getloadavg()[0]:.1f}")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "rotating_vector.json").write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
