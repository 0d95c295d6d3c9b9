"""The lqr_hover seed sweep (issue 3) and its mass-mismatch study, on MuJoCo.

For each case (a plant mismatch) and seed: run ``lqr_hover`` with the course
disturbance and record the worst distance from the origin 0.9 s after a kick
(``quadsim.metrics.distance_after_kicks(traj, 0.9, target=origin)``), the
largest distance, the commanded-thrust range and whether the run stayed
finite.  Prints a table (worst, median, p90 over seeds) and writes
``sweep_lqr_hover.json`` / ``.csv`` under ``--out`` (default ``runs/sweep_lqr_hover``).

    .venv/bin/python scripts/sweep_lqr_hover.py              # 100 seeds, the target cases
    .venv/bin/python scripts/sweep_lqr_hover.py --mass-study # + mass x0.5..x1.6, 20 seeds
    .venv/bin/python scripts/sweep_lqr_hover.py --quick      # smoke test
    .venv/bin/python scripts/sweep_lqr_hover.py --bound 60,93,86 --bound-mass 0.8

``--bound SEEDS`` computes, for each kick of those seeds, physical reference
points instead (:func:`kick_bound`): what an open-loop optimal thrust sequence
in [u_min, u_max]^2 achieves on the true plant (mass known exactly, no lag),
starting at rest at the origin when the kick arrives: ``reach``, the distance
0.9 s after the kick when only that instant counts, and ``hold``, the largest
distance from 0.9 s to 1.5 s when the drone must stay back.  Found by
box-constrained iLQR from several initial guesses: local optima, so each is
what is known to be achievable, not a proven lower bound.
"""

from __future__ import annotations

import argparse
import csv
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

TARGET_CASES = [{}, {"mass": 0.8}, {"mass": 1.2}]
ENVELOPE_CASES = [{"mass": 0.7}, {"mass": 1.3}, {"motor_lag": 0.03}, {"delay": 1},
                  {"mass": 0.7, "motor_lag": 0.03, "delay": 1},
                  {"mass": 1.3, "motor_lag": 0.03, "delay": 1}]
MASS_STUDY = [0.5, 0.55, 0.6, 0.65, 1.4, 1.5, 1.6, 1.7]


def run_one(args):
    case, seed, recovery, actuator = (args + (None, None))[:4]
    import quadsim
    from quadsim.scenarios.lqr import worst_distance_after_kicks

    sc = quadsim.scenario("lqr_hover")
    if actuator:
        sc.extras["actuator"] = dict(sc.extras["actuator"], **actuator)
    if recovery is not None:
        # The controller variant under test: the actuator-identifying hover with (a dict) or
        # without ({} / False) the supervised kick re-plan (controllers.lqr.KickRecoveryHover).
        sc.extras["actuator"] = dict(sc.extras["actuator"], recovery=recovery)
    try:
        traj = quadsim.simulate(sc, plant="mujoco", disturbance=True, mismatch=case, seed=seed)
    except quadsim.SimulationError as exc:
        traj = exc.trajectory
    ok = bool(traj.ok and np.all(np.isfinite(traj.states)))
    dist = np.linalg.norm(traj.states[:, [0, 2]], axis=1)
    return {
        "case": json.dumps(case, sort_keys=True), "seed": seed, "ok": ok,
        "worst_after_kick_m": worst_distance_after_kicks(traj, 0.9),
        "max_distance_m": float(np.nanmax(dist)) if ok else float("inf"),
        "u_min": float(np.min(traj.controls)), "u_max": float(np.max(traj.controls)),
        "saturated_fraction": float(np.mean(np.any((traj.controls <= 1e-9) | (traj.controls >= 10 - 1e-9), axis=1))),
    }


def kick_bound(p, kick, steps: int = 90, stay: int = 60):
    """Reference points [m] for one kick from rest at the origin, on the true plant ``p``.

    Box-constrained iLQR (``controllers.ilqr``, RK4 model, 5 initial guesses,
    the best local optimum kept).  Returns ``(reach, hold)``:

    * ``reach``: the distance ``steps`` after the kick when only that instant
      counts (terminal cost on the position alone).  The optimum typically
      *swings through* the origin at several m/s, which is not a recovery.
    * ``hold``: the largest distance over ``[steps, steps + stay]`` when the
      position is penalized on that whole window and the drone must be at rest
      at its end: being back *and staying* back.
    """
    from controllers.ilqr import PlanarModel, ilqr
    from quadsim.costs import QuadraticCost

    model = PlanarModel(p, "rk4")
    z0 = np.zeros(6)
    z0[[1, 3, 5]] = kick
    out = []
    for N, mode in ((steps, "reach"), (steps + stay, "hold")):
        Q = np.zeros((N + 1, 6, 6))
        Q[:] = np.diag([0, 0, 0, 0, 1e-3, 1e-3])
        Q[steps:] = np.diag([1e4, 0, 1e4, 0, 1e-3, 1e-3])
        if mode == "hold":
            Q[-1] = np.diag([1e4, 1e3, 1e4, 1e3, 1e2, 10.0])
        hover = np.full((N, 2), 0.5 * p.mass * p.gravity)
        cost = QuadraticCost(Q=Q, z_ref=np.zeros((N + 1, 6)), R=np.broadcast_to(1e-4 * np.eye(2), (N, 2, 2)).copy(),
                             u_ref=hover)
        best = None
        for guess in (hover, 0.3 * hover, 2.0 * hover, np.tile([p.u_max, p.u_min], (N, 1)),
                      np.tile([p.u_min, p.u_max], (N, 1))):
            r = ilqr(model, cost, z0, np.asarray(guess, float), max_iter=400)
            if best is None or r.cost < best.cost:
                best = r
        d = np.hypot(best.zs[:, 0], best.zs[:, 2])
        out.append(float(d[steps] if mode == "reach" else np.max(d[steps:])))
    return tuple(out)


def generic_recovery_bound(p, kick, steps: int = 90, horizon: int = 150):
    """Best distance [m] ``steps`` after one kick (from rest, mass known, no lag) over a grid of
    *generic* recovery costs: constant-in-time regulation weights, optionally time-weighted
    (ITSE-like, ``Q (1 + (t/t_w)^k)``), none of which singles out the metric's instant.

    The grid: position weight 100 / 1000, velocity 0.1 / 1 / 10, tilt 0.1 / 1 / 10 (rate a tenth),
    R 0.002 / 0.02, time weight none / (1, 0.1 s) / (2, 0.3 s); RK4 model, terminal the stationary
    cost-to-go, box-constrained iLQR from 4 initial guesses per cost.  Returns ``(best distance, cost)``.
    """
    from controllers.ilqr import PlanarModel, ilqr
    from controllers.lqr import dlqr
    from quadsim.costs import QuadraticCost
    from quadsim.planar import hover_control, jacobians

    model, H = PlanarModel(p, "rk4"), horizon
    hov = np.tile(hover_control(p), (H, 1))
    A, B = jacobians(np.zeros(6), hover_control(p), p, "rk4")
    z0 = np.zeros(6)
    z0[[1, 3, 5]] = kick
    best = (np.inf, None)
    for qp in (100.0, 1000.0):
        for qv in (0.1, 1.0, 10.0):
            for qth in (0.1, 1.0, 10.0):
                for R in (0.002, 0.02):
                    for tw in (None, (1.0, 0.1), (2.0, 0.3)):
                        Qd = np.diag([qp, qv, qp, qv, qth, qth / 10])
                        Q = np.broadcast_to(Qd, (H + 1, 6, 6)).copy()
                        Q[-1] = dlqr(A, B, Qd, R * np.eye(2)).P
                        if tw:
                            Q *= (1 + (np.arange(H + 1) * p.dt / tw[1]) ** tw[0])[:, None, None]
                        cost = QuadraticCost(Q=Q, z_ref=np.zeros((H + 1, 6)),
                                             R=np.broadcast_to(R * np.eye(2), (H, 2, 2)).copy(), u_ref=hov)
                        r = min((ilqr(model, cost, z0, g, max_iter=200)
                                 for g in (hov, 0.3 * hov, np.tile([p.u_max, p.u_min], (H, 1)),
                                           np.tile([p.u_min, p.u_max], (H, 1)))), key=lambda r: r.cost)
                        d = float(np.hypot(r.zs[steps, 0], r.zs[steps, 2]))
                        if d < best[0]:
                            best = (d, dict(Q=[qp, qv, qp, qv, qth, qth / 10], R=R, time_weight=tw))
    return best


def bound_study(seeds, mass):
    import quadsim
    from quadsim.disturbance import kick_bound_study

    p0 = quadsim.get_params("ilqr2022")
    p = p0.replace(mass=p0.mass * mass)
    return kick_bound_study(p, seeds, lambda k, kick: kick_bound(p, kick), mass=mass,
                            log=lambda line: print(line, flush=True))


def summarize(rows):
    out = []
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        w = np.array([r["worst_after_kick_m"] for r in rs])
        out.append({
            "case": case, "seeds": len(rs), "diverged": int(sum(not r["ok"] or r["max_distance_m"] > 1.0 for r in rs)),
            "worst_m": float(np.max(w)), "median_m": float(np.median(w)), "p90_m": float(np.percentile(w, 90)),
            "seeds_over_0.40": int(np.sum(w > 0.40)),
            "max_distance_m": float(np.max([r["max_distance_m"] for r in rs])),
            "u_range": [float(min(r["u_min"] for r in rs)), float(max(r["u_max"] for r in rs))],
        })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--envelope-seeds", type=int, default=30)
    ap.add_argument("--mass-study", action="store_true")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="2 seeds, the nominal case only")
    ap.add_argument("--bound", type=str, default=None, help="comma-separated seeds: physical bound study")
    ap.add_argument("--bound-mass", type=float, default=1.0)
    ap.add_argument("--generic-bound", type=str, default=None,
                    help="comma-separated seed:kick pairs: best 0.9 s distance over a grid of generic "
                         "recovery costs (generic_recovery_bound), at --bound-mass")
    ap.add_argument("--cases", type=str, default=None,
                    help="only these cases, ';'-separated k=v,k=v lists ('nominal' for none), e.g. 'mass=0.8;nominal'")
    ap.add_argument("--seed-list", type=str, default=None, help="comma-separated seeds instead of 0..N-1")
    ap.add_argument("--recovery", type=str, default=None,
                    help="JSON dict of KickRecoveryHover options ('default': the scenario's HOVER_RECOVERY; "
                         "'off': without the re-plan); default: the scenario's controller as it is")
    ap.add_argument("--actuator", type=str, default=None,
                    help="JSON dict merged into the scenario's HOVER_ACTUATOR (ActuatorIdentifyingHover options)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "sweep_lqr_hover")
    a = ap.parse_args(argv)
    if a.generic_bound:
        import quadsim
        from quadsim.disturbance import CourseDisturbance

        p0 = quadsim.get_params("ilqr2022")
        p = p0.replace(mass=p0.mass * a.bound_mass)
        rows = []
        for pair in a.generic_bound.split(","):
            seed, k = (int(v) for v in pair.split(":"))
            kick = CourseDisturbance(p.dt, 1000, (1, 3, 5), seed=seed).kick(100 * k)
            d, c = generic_recovery_bound(p, kick)
            rows.append({"seed": seed, "kick": k, "mass": a.bound_mass, "best_distance_m": d, "cost": c})
            print(f"mass x{a.bound_mass} seed {seed} kick {k} {np.round(kick, 2).tolist()}: best generic "
                  f"recovery {d:.3f} m at 0.9 s ({c})", flush=True)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / f"generic_bound_mass{a.bound_mass:g}.json").write_text(json.dumps(rows, indent=1))
        return rows
    if a.bound:
        rows = bound_study([int(s) for s in a.bound.split(",")], a.bound_mass)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / f"bound_mass{a.bound_mass:g}.json").write_text(json.dumps(rows, indent=1))
        return rows
    jobs = []
    recovery = None
    if a.recovery == "off":
        recovery = False
    elif a.recovery == "default":
        from quadsim.scenarios.lqr import HOVER_RECOVERY
        recovery = dict(HOVER_RECOVERY)
    elif a.recovery:
        recovery = json.loads(a.recovery)
    if a.quick:
        jobs = [({}, s) for s in range(2)]
    elif a.cases:
        seeds = [int(s) for s in a.seed_list.split(",")] if a.seed_list else list(range(a.seeds))
        cases = [{} if c.strip() == "nominal" else
                 {k: (int(v) if k == "delay" else float(v)) for k, v in (kv.split("=") for kv in c.split(","))}
                 for c in a.cases.split(";")]
        jobs = [(c, s) for c in cases for s in seeds]
    else:
        jobs += [(c, s) for c in TARGET_CASES for s in range(a.seeds)]
        jobs += [(c, s) for c in ENVELOPE_CASES for s in range(a.envelope_seeds)]
        if a.mass_study:
            jobs += [({"mass": m}, s) for m in MASS_STUDY for s in range(20)]
    actuator = json.loads(a.actuator) if a.actuator else None
    jobs = [j + (recovery, actuator) for j in jobs]
    if a.workers > 1:
        with ProcessPoolExecutor(a.workers) as ex:
            rows = list(ex.map(run_one, jobs, chunksize=4))
    else:
        rows = [run_one(j) for j in jobs]
    table = summarize(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "sweep_lqr_hover.json").write_text(json.dumps({"summary": table, "runs": rows}, indent=1))
    with open(a.out / "sweep_lqr_hover.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"{'case':45s} {'seeds':>5s} {'div':>4s} {'worst':>7s} {'median':>7s} {'p90':>7s} {'>0.40':>5s} {'maxdist':>7s}  u range")
    for t in table:
        print(f"{t['case']:45s} {t['seeds']:5d} {t['diverged']:4d} {t['worst_m']:7.3f} {t['median_m']:7.3f} "
              f"{t['p90_m']:7.3f} {t['seeds_over_0.40']:5d} {t['max_distance_m']:7.3f}  "
              f"[{t['u_range'][0]:.2f}, {t['u_range'][1]:.2f}]")
    return table


if __name__ == "__main__":
    main()
