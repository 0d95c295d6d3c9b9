"""Time-varying LQR tracking of the unit circle on MuJoCo (issue 3): tvlqr_circle and tvlqr_circle_pi4.

For each scenario, without and with the course disturbance: saves the run
(``.npz``), a plot (``.png``) and, unless ``--no-record``, the Rerun recording
(``.rrd``: the reference circle, the travelled path, the kicks); prints the
position RMS after 1 s, the time back within 5 cm after each kick and the
scenario's criteria.  ``--compare-naive`` adds the seeds' naive linearization
(theta held, hover thrust; plain TVLQR without the nested saturations, which
are centred on the linearization point) next to the flat one.

    .venv/bin/python scripts/track_circle.py [--seed 0] [--mismatch mass=0.8] [--compare-naive] [--quick]
    .venv/bin/python scripts/track_circle.py --study 20 [--seed0 20] [--bounds runs/track_circle]  # kick recovery, mass study
    .venv/bin/python scripts/track_circle.py --study 5 --mismatch delay=1   # the same at mass x1 with an actuator mismatch
    .venv/bin/python scripts/track_circle.py --bound 0,1,2,3,4 --bound-mass 0.8   # physical reference points
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def study(n_seeds: int, out: Path, workers: int = 1, seed0: int = 0, calm: bool = True, bounds: Path | None = None,
          extra: dict | None = None, masses_kick=(1.0, 0.8, 1.2)):
    """tvlqr_circle: recovery from kicks over seeds ``seed0 .. seed0 + n_seeds - 1`` (mass x0.8, x1,
    x1.2) and RMS over a mass range; lists every missed kick (seed, kick index, distance 1 s after
    it) next to its hold reference point when ``bounds`` holds ``bound_mass<m>.json`` files."""
    from concurrent.futures import ProcessPoolExecutor

    seeds = range(seed0, seed0 + n_seeds)
    jobs = [(m, s, extra or {}) for m in masses_kick for s in seeds]
    masses = [0.5, 0.6, 0.7, 0.8, 1.2, 1.3, 1.4, 1.5, 1.6]
    with ProcessPoolExecutor(workers) as ex:
        kicks = list(ex.map(_kick_run, jobs))
        calm = list(ex.map(_calm_run, masses)) if calm else []
    table = {"seeds": [seed0, seed0 + n_seeds - 1], "mismatch": extra or {}, "kicks": [], "calm": []}
    for m in masses_kick:
        rec = np.concatenate([r for mm, r, _, _ in kicks if mm == m])
        d1 = np.concatenate([d for mm, _, (d, _), _ in kicks if mm == m])
        hold = {}
        if bounds is not None and (bounds / f"bound_mass{m:g}.json").exists():
            hold = {r["seed"]: r["hold_m"] for r in json.loads((bounds / f"bound_mass{m:g}.json").read_text())}
        misses = []
        for (mm, r, (_, d), _), (_, s, _) in zip(kicks, jobs):
            if mm != m:
                continue
            for k in np.nonzero(r > 1.0)[0]:
                misses.append({"seed": s, "kick": int(k), "distance_at_next_kick_m": round(float(d[k]), 3),
                               "previous_missed": bool(k > 0 and r[k - 1] > 1.0),
                               "hold_bound_m": round(hold[s][k], 3) if s in hold else None})
        row = {"mass": m, "seeds": n_seeds, "kicks": int(len(rec)), "misses": misses,
               "max_distance_m": float(max(md for mm, _, _, (_, md) in kicks if mm == m)),
               "runs_fallen_back_to_tracker": int(sum(f for mm, _, _, (f, _) in kicks if mm == m)),
               "recovered_within_1s": float(np.mean(rec <= 1.0)),
               "distance_1s_after_kick_median_m": float(np.median(d1)),
               "distance_1s_after_kick_p90_m": float(np.percentile(d1, 90)),
               "distance_1s_after_kick_worst_m": float(np.max(d1))}
        table["kicks"].append(row)
        print(f"mass x{m}: {row['recovered_within_1s']:.1%} of {row['kicks']} kicks back within 5 cm within 1 s "
              f"({row['runs_fallen_back_to_tracker']} runs fell back to the plain tracker, largest error "
              f"{row['max_distance_m']:.3f} m); "
              f"distance 1 s after a kick median {row['distance_1s_after_kick_median_m']:.3f} m, "
              f"p90 {row['distance_1s_after_kick_p90_m']:.3f} m, worst {row['distance_1s_after_kick_worst_m']:.3f} m")
        print("  missed (seed-kick: distance when the next kick comes [m], hold bound [m], * = previous kick "
              "missed too):", " ".join(f"{x['seed']}-{x['kick']}: {x['distance_at_next_kick_m']:.3f}"
                       + (f" (hold {x['hold_bound_m']:.3f})" if x["hold_bound_m"] is not None else "")
                       + ("*" if x["previous_missed"] else "") for x in misses) or "none")
    for m, rms, ok in calm:
        table["calm"].append({"mass": m, "position_rms_after_1s_m": rms, "ok": ok})
        print(f"mass x{m}: no disturbance, position RMS after 1 s {rms:.4f} m {'' if ok else '(run failed)'}")
    tag = "".join(f"_{k}{v:g}" for k, v in (extra or {}).items())
    (out / f"track_circle_study_seeds{seed0}-{seed0 + n_seeds - 1}{tag}.json").write_text(json.dumps(table, indent=1))
    return table


def circle_kick_bound(p_true, k0: int, kick, *, steps: int = 99, stay: int = 51):
    """Open-loop reference points [m] for the kick after step ``k0``, from the reference state.

    Box-constrained iLQR (RK4 model of the true plant ``p_true``, 5 initial
    guesses, best local optimum) on the time-indexed flat reference:
    ``(reach, hold)`` = the error ``steps`` after the kick when only that
    instant counts, and the largest error over ``[steps, steps + stay]`` when
    the error is penalized on that window and the drone is back on the
    reference state at its end.
    """
    import quadsim
    from controllers.ilqr import PlanarModel, ilqr
    from quadsim.costs import QuadraticCost
    from quadsim.references import circle, flat_reference

    p0 = quadsim.get_params("ilqr2022")
    ref = flat_reference(circle(1.0, 10.0), p0, 1000 + steps + stay + 2)
    model = PlanarModel(p_true, "rk4")
    out = []
    for N, hold in ((steps, False), (steps + stay, True)):
        zr = ref.states[k0 + 1: k0 + 2 + N]
        ur = ref.controls[k0 + 1: k0 + 1 + N] * (p_true.mass / p0.mass)
        z0 = zr[0].copy()
        z0[[1, 3, 5]] += kick
        Q = np.zeros((N + 1, 6, 6))
        Q[:] = np.diag([0, 0, 0, 0, 1e-3, 1e-3])
        Q[steps:] = np.diag([1e4, 0, 1e4, 0, 1e-3, 1e-3])
        if hold:
            Q[-1] = np.diag([1e4, 1e3, 1e4, 1e3, 1e2, 10.0])
        cost = QuadraticCost(Q=Q, z_ref=zr, R=np.broadcast_to(1e-4 * np.eye(2), (N, 2, 2)).copy(), u_ref=ur)
        best = None
        for g in (ur, 0.3 * ur, 2.0 * ur, np.tile([10.0, 0.0], (N, 1)), np.tile([0.0, 10.0], (N, 1))):
            r = ilqr(model, cost, z0, np.asarray(g, float), max_iter=400)
            if best is None or r.cost < best.cost:
                best = r
        e = np.hypot(*(best.zs[:, [0, 2]] - zr[:, [0, 2]]).T)
        out.append(float(e[steps] if not hold else np.max(e[steps:])))
    return tuple(out)


def bound_study(seeds, mass):
    import quadsim
    from quadsim.disturbance import kick_bound_study

    p0 = quadsim.get_params("ilqr2022")
    p = p0.replace(mass=p0.mass * mass)
    return kick_bound_study(p, seeds, lambda k, kick: circle_kick_bound(p, k, kick), mass=mass,
                            log=lambda line: print(line, flush=True))


def _kick_run(job):
    import quadsim
    from quadsim.metrics import distance_after_kicks, position_error
    from quadsim.scenarios.lqr import recovery_times

    m, seed, extra = job
    traj = quadsim.simulate("tvlqr_circle", disturbance=True, mismatch={"mass": m, **extra}, seed=seed)
    fallback = bool(np.any(traj.solver.get("fallback", np.zeros(1)) > 0))
    e = position_error(traj)
    at_next = np.array([e[min(k + 100, len(e) - 1)] for k in traj.kick_steps])  # the state the next kick hits
    return m, recovery_times(traj), (distance_after_kicks(traj, 1.0), at_next), (fallback, float(np.max(e)))


def _calm_run(m):
    import quadsim
    from quadsim.metrics import tracking_rms

    try:
        traj = quadsim.simulate("tvlqr_circle", mismatch={"mass": m})
    except quadsim.SimulationError as exc:
        traj = exc.trajectory
    return m, tracking_rms(traj, t_from=1.0) if traj.ok else float("inf"), traj.ok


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
    ap.add_argument("--study", type=int, default=0, metavar="SEEDS",
                    help="only the kick-recovery and mass study over SEEDS seeds")
    ap.add_argument("--workers", type=int, default=1, help="processes for --study")
    ap.add_argument("--seed0", type=int, default=0, help="first seed of --study (e.g. 20 to validate on 20..39)")
    ap.add_argument("--no-calm", action="store_true", help="--study: skip the no-disturbance mass range")
    ap.add_argument("--bounds", type=Path, default=None,
                    help="--study: directory with bound_mass<m>.json (from --bound) to list each miss's hold bound")
    ap.add_argument("--bound", type=str, default=None, metavar="SEEDS",
                    help="comma-separated seeds: open-loop optimal reach/hold reference points per kick")
    ap.add_argument("--bound-mass", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "track_circle")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.study:
        extra = {k: (int(v) if k == "delay" else float(v)) for k, v in (kv.split("=") for kv in a.mismatch)}
        if "mass" in extra:
            raise SystemExit("--study runs the masses x1, x0.8, x1.2 itself; --mismatch adds the rest")
        return study(a.study, a.out, a.workers, a.seed0, calm=not a.no_calm and not extra, bounds=a.bounds,
                     extra=extra, masses_kick=(1.0,) if extra else (1.0, 0.8, 1.2))
    if a.bound:
        rows = bound_study([int(x) for x in a.bound.split(",")], a.bound_mass)
        (a.out / f"bound_mass{a.bound_mass:g}.json").write_text(json.dumps(rows, indent=1))
        return rows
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
