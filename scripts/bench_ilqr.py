"""Benchmark the iLQR plans (issue 4) against CasADi + Ipopt on the same optimal control problem.

For each task: the scenario's solve (RK4 model, penalty continuation) repeated
``--repeats`` times (median, p95, iterations, final cost), the cost of one
iteration's parts (backward pass, forward rollout, Jacobians), and the same
OCP (same RK4 discretization, cost, thrust bounds, initial guess: the hover
thrust and its rollout) transcribed by multiple shooting for Ipopt (exact
Hessian through CasADi, ``expand=True``), with the time ratio.  Timings depend
on the machine's load: the script prints ``uptime`` beside them.

    .venv/bin/python scripts/bench_ilqr.py [--repeats 5] [--tasks ilqr_flip ilqr_vertical] [--quick]
    QUADSIM_NO_NUMBA=1 .venv/bin/python scripts/bench_ilqr.py --out runs/bench_ilqr_numpy   # numpy path

Writes ``bench_ilqr.json`` under ``--out`` (default ``runs/bench_ilqr``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _stats(times):
    t = np.asarray(times, float)
    return {"median_s": float(np.median(t)), "p95_s": float(np.percentile(t, 95)),
            "min_s": float(t.min()), "runs": len(t)}


def bench_ilqr(name: str, repeats: int) -> dict:
    from quadsim.scenarios import ilqr as S

    t0 = time.perf_counter()
    S.solve(name)  # warm-up: imports, and the numba kernels' compile or cache load
    first = time.perf_counter() - t0
    times, cpu, results = [], [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        res = S.solve(name)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        results.append(res)
    res = results[-1]
    out = {"status": res.status.name, "iterations": res.iterations,
           "stage_iterations": list(res.stage_iterations), "cost": res.cost,
           "rejected_steps": int(sum(r.alpha == 0.0 for r in res.log)),
           "iteration_time_median_s": float(np.median([r.time for r in res.log])), **_stats(times),
           "cpu_median_s": float(np.median(cpu)), "first_solve_in_process_s": first}
    out["parts"] = _parts(name, res)
    return out


def _parts(name: str, res, reps: int = 10) -> dict:
    """Median time of each part of one iteration, at the final plan."""
    from controllers.riccati import backward_pass
    from quadsim.scenarios import ilqr as S

    model, cost, z0, _, _ = S.problem(name)
    lo, hi = model.u_min, model.u_max

    def timed(fn):  # CPU time: less sensitive than wall time to a shared machine's load
        ts = []
        for _ in range(reps):
            t0 = time.process_time()
            fn()
            ts.append(time.process_time() - t0)
        return float(np.median(ts))

    A, B = model.jacobians(res.zs[:-1], res.us)
    Q, q, R, r, QN, qN = cost.quadratize(res.zs, res.us)
    bp = backward_pass(A, B, Q, q, R, r, QN, qN, du_lo=lo - res.us, du_hi=hi - res.us)
    return {
        "jacobians_s": timed(lambda: model.jacobians(res.zs[:-1], res.us)),
        "quadratize_s": timed(lambda: cost.quadratize(res.zs, res.us)),
        "backward_pass_s": timed(lambda: backward_pass(A, B, Q, q, R, r, QN, qN,
                                                       du_lo=lo - res.us, du_hi=hi - res.us)),
        "forward_rollout_s": timed(lambda: model.policy_rollout(z0, res.zs, res.us, bp.K, bp.k, 0.5)),
        "cost_value_s": timed(lambda: cost.value(res.zs, res.us)),
    }


def _ipopt_solver(model, cost, z0, max_iter):
    import casadi as ca

    p = model.params
    N, dt = cost.N, p.dt
    z = ca.SX.sym("z", 6)
    u = ca.SX.sym("u", 2)

    def f(z, u):
        a = (u[0] + u[1]) / p.mass
        return ca.vertcat(z[1], -a * ca.sin(z[4]), z[3], a * ca.cos(z[4]) - p.gravity, z[5],
                          p.arm * (u[0] - u[1]) / p.inertia)

    if model.method == "rk4":
        k1 = f(z, u)
        k2 = f(z + 0.5 * dt * k1, u)
        k3 = f(z + 0.5 * dt * k2, u)
        k4 = f(z + dt * k3, u)
        step = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    else:
        step = z + dt * f(z, u)
    F = ca.Function("F", [z, u], [step]).map(N)
    Z = ca.MX.sym("Z", 6, N + 1)
    U = ca.MX.sym("U", 2, N)
    Qd = np.einsum("nii->ni", cost.Q)  # the waypoint cost is diagonal
    Rd = np.einsum("nii->ni", cost.R)
    J = 0.5 * ca.sum1(ca.sum2(ca.DM(Qd.T) * (Z - ca.DM(cost.z_ref.T)) ** 2)) + \
        0.5 * ca.sum1(ca.sum2(ca.DM(Rd.T) * (U - ca.DM(cost.u_ref.T)) ** 2))
    g = ca.vertcat(ca.vec(Z[:, 0] - ca.DM(z0)), ca.vec(F(Z[:, :N], U) - Z[:, 1:]))
    x = ca.vertcat(ca.vec(Z), ca.vec(U))
    return ca.nlpsol("ocp", "ipopt", {"x": x, "f": J, "g": g},
                     {"expand": True, "print_time": False,
                      "ipopt": {"print_level": 0, "max_iter": max_iter, "sb": "yes"}})


def bench_ipopt(name: str, repeats: int, *, max_iter: int = 3000, continuation: bool = False) -> dict:
    """Ipopt on the same OCP; with ``continuation`` it also walks the iLQR's weight stages."""
    from quadsim.scenarios import ilqr as S

    model, cost, z0, us_init, wps = S.problem(name)
    p = model.params
    N = cost.N
    costs = S.stage_costs(name) if continuation else [cost]
    t_build = time.perf_counter()
    solvers = [_ipopt_solver(model, c, z0, max_iter) for c in costs]
    t_build = time.perf_counter() - t_build
    nz = 6 * (N + 1)
    lbx = np.concatenate([np.full(nz, -np.inf), np.full(2 * N, p.u_min)])
    ubx = np.concatenate([np.full(nz, np.inf), np.full(2 * N, p.u_max)])
    zs_init = model.rollout(z0, us_init)
    times, cpu, iters = [], [], 0
    for _ in range(repeats):
        # column-major vec of [6, N+1] is the row-major [N+1, 6]
        x = np.concatenate([zs_init.ravel(), us_init.ravel()])
        t0, c0 = time.perf_counter(), time.process_time()
        iters = 0
        for solver in solvers:
            sol = solver(x0=x, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
            x = np.asarray(sol["x"]).ravel()
            iters += int(solver.stats()["iter_count"])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    stats = solvers[-1].stats()
    zs = x[:nz].reshape(N + 1, 6)
    us = x[nz:].reshape(N, 2)
    out = {"status": stats["return_status"], "success": bool(stats["success"]),
           "iterations": iters, "cost": float(sol["f"]),
           "cost_of_its_controls_rolled_out": cost.value(model.rollout(z0, us), us),
           "build_s": t_build, **_stats(times), "cpu_median_s": float(np.median(cpu))}
    out["waypoint_errors"] = [{"position": float(np.hypot(*(zs[int(round(w.time / p.dt))] - w.state)[[0, 2]])),
                               "angle": float(abs(zs[int(round(w.time / p.dt))][4] - w.state[4]))} for w in wps]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tasks", nargs="*", default=["ilqr_flip", "ilqr_vertical"])
    ap.add_argument("--no-ipopt", action="store_true")
    ap.add_argument("--quick", action="store_true", help="one solve of ilqr_vertical, Ipopt capped at 3 iterations")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_ilqr")
    a = ap.parse_args(argv)
    if a.quick:
        a.repeats, a.tasks = 1, ["ilqr_vertical"]
    a.out.mkdir(parents=True, exist_ok=True)
    from controllers.riccati import _compiled_kernel

    backend = "numba" if _compiled_kernel() is not None else "numpy"
    report = {"load_before": os.getloadavg(), "cpus": os.cpu_count(), "backend": backend, "tasks": {}}
    print(f"iLQR inner loops: {backend} (QUADSIM_NO_NUMBA=1 forces numpy)")
    for name in a.tasks:
        entry = {"ilqr": bench_ilqr(name, a.repeats)}
        il = entry["ilqr"]
        print(f"{name} iLQR: median {il['median_s']:.3f} s (p95 {il['p95_s']:.3f}, n={il['runs']}), "
              f"{il['iterations']} iterations {tuple(il['stage_iterations'])}, cost {il['cost']:.3f}, "
              f"{il['status']}; per iteration {1e3 * il['iteration_time_median_s']:.1f} ms")
        print("   parts [ms]: " + ", ".join(f"{k[:-2]} {1e3 * v:.2f}" for k, v in il["parts"].items()))
        print(f"   CPU time median {il['cpu_median_s']:.3f} s; first solve in the process "
              f"{il['first_solve_in_process_s']:.2f} s (warm-up, not in the median)")
        if not a.no_ipopt:
            for key, cont in (("ipopt", False), ("ipopt_continuation", True)):
                if cont and a.quick:
                    continue
                ip = bench_ipopt(name, a.repeats, max_iter=3 if a.quick else 3000, continuation=cont)
                entry[key] = ip
                entry[f"ratio_{key}_over_ilqr"] = ip["median_s"] / il["median_s"]
                print(f"{name} {key}: median {ip['median_s']:.3f} s (p95 {ip['p95_s']:.3f}, CPU "
                      f"{ip['cpu_median_s']:.3f}), {ip['iterations']} iterations, cost {ip['cost']:.3f}, "
                      f"{ip['status']}; build {ip['build_s']:.2f} s; wall ratio Ipopt / iLQR = "
                      f"{entry[f'ratio_{key}_over_ilqr']:.2f}")
        report["tasks"][name] = entry
    report["load_after"] = os.getloadavg()
    print(f"load average before {np.round(report['load_before'], 2).tolist()}, "
          f"after {np.round(report['load_after'], 2).tolist()} on {report['cpus']} CPUs")
    (a.out / "bench_ilqr.json").write_text(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
