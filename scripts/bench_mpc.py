"""Benchmark the looping MPC (N = 50) against CasADi on the same problem, in closed loop.

Each solver runs as the controller of ``mpc_loop`` for the 10 s on the chosen
plant (no disturbance, nominal plant, the thrust-gain estimate off so every
solver sees the same problem), warm-started from its own shifted previous
solution.  Per-step solve times (wall time of the controller call) are
reported as median and p95, with the closed-loop cost and the position RMS:

* ours, real-time iteration (one condensed ProxSuite QP per step);
* ours, converged SQP (filter line search, KKT tolerances of MPCConfig);
* CasADi ``sqpmethod`` with the ``qrqp`` QP solver (converged);
* CasADi + Ipopt (converged).

Then an interleaved pass: one more run driven by ours (RTI) in which every
solver solves the same problem at every step (each from its own warm start),
so that load changes on a shared machine hit all solvers alike; both timing
tables are printed with the ratios, and the load.

The CasADi problem is the same OCP: RK4 dynamics at dt = 0.04 s, the same
weights, thrust bounds and the altitude penalty as a slack with the same
L1 weight.  Writes ``runs/bench_mpc/bench_mpc.json``.

Usage: ``python scripts/bench_mpc.py [--plant model|mujoco] [--quick] [--out DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def casadi_mpc(params, z_ref, u_ref, cfg, solver: str):
    """A controller ``ctrl(z, i)`` solving the MPC OCP with CasADi (``"ipopt"`` or ``"sqpmethod"``)."""
    import casadi as ca

    N, dt = cfg.N, params.dt
    m, I, r, g = params.mass, params.inertia, params.arm, params.gravity

    def f(z, u):
        T = u[0] + u[1]
        return ca.vertcat(z[1], -T * ca.sin(z[4]) / m, z[3], T * ca.cos(z[4]) / m - g, z[5],
                          r * (u[0] - u[1]) / I)

    zs, us = ca.SX.sym("z", 6), ca.SX.sym("u", 2)
    k1 = f(zs, us)
    k2 = f(zs + dt / 2 * k1, us)
    k3 = f(zs + dt / 2 * k2, us)
    k4 = f(zs + dt * k3, us)
    F = ca.Function("F", [zs, us], [zs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    Z = ca.SX.sym("Z", 6, N + 1)
    U = ca.SX.sym("U", 2, N)
    S = ca.SX.sym("S", N)
    P = ca.SX.sym("P", 6 + 6 * (N + 1) + 2 * N)
    x0 = P[:6]
    ZR = ca.reshape(P[6:6 + 6 * (N + 1)], 6, N + 1)
    UR = ca.reshape(P[6 + 6 * (N + 1):], 2, N)
    Q = np.asarray(cfg.Q, float)
    R = np.broadcast_to(np.asarray(cfg.R, float), (2,))
    J = 0
    cons = [Z[:, 0] - x0]
    for k in range(N + 1):
        e = Z[:, k] - ZR[:, k]
        w = Q * (cfg.QN_factor if k == N else 1.0)
        J += 0.5 * ca.sum1(w * e ** 2)
        if k < N:
            du = U[:, k] - UR[:, k]
            J += 0.5 * ca.sum1(R * du ** 2)
            cons.append(F(Z[:, k], U[:, k]) - Z[:, k + 1])
    for k in range(1, N + 1):
        cons.append(Z[2, k] + S[k - 1])                      # y_k + s_k >= 0
        J += cfg.y_penalty * S[k - 1] + 0.5 * cfg.soft_quadratic * S[k - 1] ** 2
    xvar = ca.vertcat(ca.reshape(Z, -1, 1), ca.reshape(U, -1, 1), S)
    nlp = {"x": xvar, "f": J, "g": ca.vertcat(*cons), "p": P}
    ng = 6 * (N + 1) + N
    lbg = np.concatenate([np.zeros(6 * (N + 1)), np.zeros(N)])
    ubg = np.concatenate([np.zeros(6 * (N + 1)), np.full(N, np.inf)])
    nz = 6 * (N + 1)
    lbx = np.concatenate([np.full(nz, -np.inf), np.full(2 * N, params.u_min), np.zeros(N)])
    ubx = np.concatenate([np.full(nz, np.inf), np.full(2 * N, params.u_max), np.full(N, np.inf)])
    if solver == "ipopt":
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-6,
                "ipopt.warm_start_init_point": "yes"}
        S_ = ca.nlpsol("mpc", "ipopt", nlp, opts)
    else:
        opts = {"qpsol": "qrqp", "print_time": 0, "print_header": False, "print_iteration": False,
                "print_status": False, "qpsol_options": {"print_iter": False, "print_header": False,
                                                          "error_on_fail": False},
                "tol_pr": cfg.tol_feasibility, "tol_du": cfg.tol_stationarity, "max_iter": 50,
                "error_on_fail": False}
        S_ = ca.nlpsol("mpc", "sqpmethod", nlp, opts)

    class Ctrl:
        def __init__(self):
            self.prev = None
            self.info = {}
            self.plan = None

        def __call__(self, z, i):
            t0 = time.perf_counter()
            T = len(z_ref) - 1
            kz = np.minimum(np.arange(i, i + N + 1), T)
            ku = np.minimum(np.arange(i, i + N), len(u_ref) - 1)
            p = np.concatenate([z, z_ref[kz].reshape(-1), u_ref[ku].reshape(-1)])
            if self.prev is None:
                zg = z_ref[kz].copy()
                zg[0] = z
                x0g = np.concatenate([zg.reshape(-1), u_ref[ku].reshape(-1), np.zeros(N)])
                lam_x, lam_g = np.zeros(len(x0g)), np.zeros(ng)
            else:
                x0g, lam_x, lam_g = self.prev
            sol = S_(x0=x0g, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, lam_x0=lam_x, lam_g0=lam_g)
            x = np.array(sol["x"]).ravel()
            Zs = x[:nz].reshape(N + 1, 6)
            Us = x[nz:nz + 2 * N].reshape(N, 2)
            self.plan = Zs
            # shift the primal and dual solution one stage
            Zn = np.vstack([Zs[1:], Zs[-1:]])
            Un = np.vstack([Us[1:], Us[-1:]])
            Sn = np.concatenate([x[nz + 2 * N + 1:], x[-1:]])
            lx = np.array(sol["lam_x"]).ravel()
            lg = np.array(sol["lam_g"]).ravel()
            self.prev = (np.concatenate([Zn.reshape(-1), Un.reshape(-1), Sn]), lx, lg)
            st = S_.stats()
            self.info = {"solve_time": time.perf_counter() - t0, "iterations": float(st.get("iter_count", 0)),
                         "status": 0.0 if st.get("success", False) else 1.0}
            return np.clip(Us[0], params.u_min, params.u_max)

    return Ctrl()


def stats(traj, sc) -> dict:
    from quadsim.metrics import tracking_rms

    t = np.asarray(traj.solver["solve_time"]) * 1e3
    ref = sc.reference
    e = traj.states[: len(ref)] - ref[: len(traj.states)]
    cost = float(np.sum(np.asarray(sc.extras["design"]["Q"]) * e ** 2))
    return {"median_ms": float(np.median(t)), "p95_ms": float(np.percentile(t, 95)),
            "mean_ms": float(np.mean(t)), "max_ms": float(np.max(t)),
            "closed_loop_cost": cost, "position_rms_m": tracking_rms(traj),
            "failed_steps": int(np.sum(np.asarray(traj.solver.get("status", [0])) >= 2))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--quick", action="store_true", help="25 steps, ours and CasADi sqpmethod only")
    ap.add_argument("--out", default=str(ROOT / "runs" / "bench_mpc"))
    ap.add_argument("--skip-casadi", action="store_true")
    args = ap.parse_args(argv)
    import dataclasses

    import quadsim
    from controllers.mpc import MPC
    from quadsim.scenarios import loop as L

    sc = quadsim.scenario("mpc_loop")
    zr, ur = sc.extras["plan_fn"]()
    base = L._mpc_controller(sc, "rti").cfg
    base = dataclasses.replace(base, observer_gain=None)
    duration = 1.0 if args.quick else None
    runs = {
        "ours_rti": lambda: MPC(sc.params, zr, ur, base),
        "ours_converged": lambda: MPC(sc.params, zr, ur, dataclasses.replace(base, mode="converged")),
    }
    if not args.skip_casadi:
        runs["casadi_sqpmethod_qrqp"] = lambda: casadi_mpc(sc.params, zr, ur, base, "sqpmethod")
        if not args.quick:
            runs["casadi_ipopt"] = lambda: casadi_mpc(sc.params, zr, ur, base, "ipopt")
    results = {}
    for name, make in runs.items():
        ctrl = make()
        traj = quadsim.simulate(sc, controller=ctrl, plant=args.plant, duration=duration)
        results[name] = stats(traj, sc)
        r = results[name]
        print(f"{name:24s} median {r['median_ms']:7.2f} ms  p95 {r['p95_ms']:7.2f} ms  "
              f"cost {r['closed_loop_cost']:.4g}  pos RMS {r['position_rms_m']:.4f} m  "
              f"failed {r['failed_steps']}", flush=True)
    # Interleaved timing: at every step of one run (driven by ours, RTI) each solver
    # solves the same problem from its own warm start, so load changes on the shared
    # machine hit all of them alike.
    inter = {name: [] for name in runs}
    ctrls = {name: make() for name, make in runs.items()}
    from quadsim.planar import discrete_step

    z = sc.x0.copy()
    steps = 25 if args.quick else sc.steps
    for i in range(steps):
        u_drive = None
        for name, ctrl in ctrls.items():
            t0 = time.perf_counter()
            u = ctrl(z.copy(), i)
            inter[name].append(time.perf_counter() - t0)
            if name == "ours_rti":
                u_drive = u
        z = discrete_step(z, u_drive, sc.params, "rk4")
    interleaved = {name: {"median_ms": float(np.median(v) * 1e3), "p95_ms": float(np.percentile(v, 95) * 1e3)}
                   for name, v in inter.items()}
    for name, r in interleaved.items():
        print(f"interleaved {name:24s} median {r['median_ms']:7.2f} ms  p95 {r['p95_ms']:7.2f} ms", flush=True)
    out = {"results": results, "interleaved": interleaved, "plant": args.plant, "N": base.N, "steps": sc.steps if not args.quick else 25,
           "load_before": os.getloadavg(), "uptime": subprocess.run(["uptime"], capture_output=True,
                                                                    text=True).stdout.strip()}
    ratios = {}
    for ref in ("casadi_sqpmethod_qrqp", "casadi_ipopt"):
        if ref in results:
            for mine in ("ours_rti", "ours_converged"):
                for q in ("median_ms", "p95_ms"):
                    ratios[f"{mine}/{ref} {q}"] = results[mine][q] / results[ref][q]
                    ratios[f"{mine}/{ref} {q} (interleaved)"] = interleaved[mine][q] / interleaved[ref][q]
    out["ratios"] = ratios
    for k, v in ratios.items():
        print(f"ratio {k}: {v:.3f}")
    print("targets (closed-loop runs): RTI median <= 1.5 ms:", results["ours_rti"]["median_ms"] <= 1.5,
          "| converged p95 <= 5 ms:", results["ours_converged"]["p95_ms"] <= 5.0)
    print("targets (interleaved): RTI median <= 1.5 ms:", interleaved["ours_rti"]["median_ms"] <= 1.5,
          "| converged p95 <= 5 ms:", interleaved["ours_converged"]["p95_ms"] <= 5.0)
    print(out["uptime"])
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "bench_mpc.json").write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
