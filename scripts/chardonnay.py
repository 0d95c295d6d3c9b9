"""Flying Chardonnay: fly ``chardonnay`` / ``chardonnay_seated`` on MuJoCo, plot, record, report.

For each scenario: a closed-loop NLMPC run on the MuJoCo plant, its spill
measures (course rule, leaking variant, rod force, cup accelerometer), the
criteria, and a plot (states, thrusts, cup tilt, liquid level, rod force) and
a Rerun recording (drone, rod, cup with its liquid level, wind) under ``--out``.
``--cd 1`` flies the seed's drag value (model and plant), ``--wind -1`` a
headwind on the plant, ``--cup-mass 1.1`` a heavier cup on the plant,
``--slosh 0.05`` the liquid's first slosh mode as a damped pendulum in the
plant (damping ratio 0.05; the controller does not know about it): the report
then adds the kept drink the slosh body implies (rim rule on its angle) and
when it empties, next to the one-way estimate driven by the same motion.
``--multistart K`` plans from the best of 2 K Gauss-Newton first solves started
from K slightly perturbed states (seeded; ``--multistart-scale``; two warm
starts each) plus the default one, re-solved from the true start: under the
course rule it finds manoeuvres that invert the drone (README, "Why ... ~84 %").

    .venv/bin/python scripts/chardonnay.py [--scenario chardonnay chardonnay_seated]
        [--cd 0.01] [--wind 0] [--cup-mass 1] [--slosh ZETA] [--multistart K] [--out runs/chardonnay]
        [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402

import quadsim  # noqa: E402
from quadsim import spill  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def plot(traj, path: Path) -> Path:
    import matplotlib.pyplot as plt

    res = spill.spill_course_rule(traj)
    t, F = spill.rod_force_series(traj)
    x, u = traj.states, traj.controls
    tt = traj.times
    fig, ax = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    ax[0, 0].plot(tt, x[:, 6], label="rn [m]")
    ax[0, 0].plot(tt, x[:, 7], label="rd [m]")
    ax[0, 0].plot(tt, x[:, 0], "--", label="vn [m/s]")
    ax[0, 0].plot(tt, x[:, 1], "--", label="vd [m/s]")
    ax[0, 0].set_title("position and velocity (North-Down)")
    ax[0, 1].plot(tt, x[:, 2], label="theta")
    ax[0, 1].plot(tt, x[:, 4], label="gamma")
    ax[0, 1].plot(res.times, spill.tilt_series(traj)[1], label="alpha = theta + gamma")
    ax[0, 1].set_title("angles [rad]")
    ax[1, 0].step(tt[:-1], u[:, 0], where="post", label="T1")
    ax[1, 0].step(tt[:-1], u[:, 1], where="post", label="T2")
    ax[1, 0].set_title("thrusts [N]")
    with np.errstate(over="ignore"):
        ax[1, 1].plot(res.times, np.abs(np.tan(spill.tilt_series(traj)[1])), label="|tan alpha|")
    ax[1, 1].axhline(res.max_abs_tan, color="k", lw=0.5)
    ax[1, 1].set_title("cup tilt |tan alpha| (physics steps)")
    ax[2, 0].plot(res.times, 100 * res.level / (spill.CUP_HEIGHT * traj.params["l"]), label="course rule")
    leak = spill.spill_course_rule(traj, leak=True)
    ax[2, 0].plot(leak.times, 100 * leak.level / (spill.CUP_HEIGHT * traj.params["l"]), label="leaking 1.5 %/s")
    title = f"liquid level [%]: kept {res.kept_percent:.2f} %"
    if spill.has_slosh_body(traj):
        sl = spill.slosh_kept(traj)
        ax[0, 1].plot(sl.times, sl.phi, label="slosh phi (MJCF body)")
        lv = np.minimum.accumulate(spill.rim_level(sl.phi, traj.params["l"]))
        ax[2, 0].plot(sl.times, 100 * lv / (spill.CUP_HEIGHT * traj.params["l"]), label="slosh body")
        title += f", slosh body {sl.kept_percent:.1f} %"
    ax[2, 0].set_title(title)
    ax[2, 1].plot(t, F, label="rod force F [N]")
    ax[2, 1].axhline(0.0, color="k", lw=0.5)
    ax[2, 1].axhline(-1.0, color="r", lw=0.5, ls="--")
    ax[2, 1].set_title("rod force (< 0: cup pressed into its seat)")
    for a in ax.flat:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    for a in ax[-1]:
        a.set_xlabel("t [s]")
    fig.suptitle(f"{traj.scenario} on {traj.plant}, mismatch {traj.meta.get('mismatch_str', 'none')}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def multistart(sc, k: int, scale: float, seed: int = 0):
    """A controller planned from the best of the default first solve and ``2 k`` Gauss-Newton
    first solves from ``k`` starts perturbed by ``scale`` (seeded), each with the hover-LQR
    and the open-loop hover guess (``NLMPCOptions.first_guess``), each re-solved from the
    true start (``ChardonnayNLMPC.plan_from_guess``).

    A candidate counts when its plan, flown on the model from the true start, reaches
    the target within 2 cm / 2 cm/s / 0.02 rad; the smallest largest tilt wins.
    Returns ``(controller, summary)``.
    """
    from quadsim.chardonnay import cup_tilt
    from quadsim.scenarios.chardonnay import controller_for

    rng = np.random.default_rng(seed)
    x_true = np.asarray(sc.x0, float)
    starts = [x_true] + [x_true + scale * rng.standard_normal(len(x_true)) for _ in range(k)]
    probes = [(0, x_true, {})] + [(j, x0, {"first_lm": None, "effort_weight": 1e-6, "first_guess": guess})
                                  for j, x0 in enumerate(starts[1:], 1)
                                  for guess in ("hover_lqr", "hover_open_loop")]
    best, rows = None, []
    for j, x0, opts in probes:
        probe = controller_for(sc, cache_first_plan=False, **opts)
        probe.plan_from(x0)
        ctrl = probe
        if j:
            ctrl = controller_for(sc, cache_first_plan=False)
            ctrl.plan_from_guess(x_true, *probe.flown_plan(x0))
        xs, _ = ctrl.flown_plan(x_true)
        err = float(np.max(np.abs(xs[-1] - ctrl.target)))
        tilt = float(np.max(np.abs(cup_tilt(xs))))
        guess = opts.get("first_guess", "default")
        rows.append({"start": j, "guess": guess, "terminal_error": err, "max_tilt_rad": tilt,
                     "theta_range_rad": [float(xs[:, 2].min()), float(xs[:, 2].max())]})
        print(f"   multistart {j} ({guess}): max |alpha| {tilt:.4f} rad, terminal error {err:.3f}, "
              f"theta in [{xs[:, 2].min():+.2f}, {xs[:, 2].max():+.2f}] rad")
        if err <= 0.02 and (best is None or tilt < best[0]):
            best = (tilt, (j, guess), ctrl)
    if best is None:
        raise RuntimeError("no multistart plan reaches the target")
    return best[2], {"starts": rows, "chosen": best[1], "scale": scale, "seed": seed}


def report(sc, traj) -> dict:
    from quadsim.scenarios.chardonnay import terminal_errors

    cr = spill.spill_course_rule(traj)
    out = {
        "scenario": sc.name, "CD": sc.params.CD, "mismatch": traj.meta.get("mismatch_str", "none"),
        "kept_percent": cr.kept_percent, "max_abs_tan": cr.max_abs_tan, "worst_time_s": cr.worst_time,
        "kept_percent_leaking": spill.kept_percent(traj, leak=True),
        "max_rod_force_N": spill.max_rod_force(traj),
        "terminal": terminal_errors(traj),
        "evaluation": sc.evaluate(traj),
    }
    if traj.fine is not None:
        ph = spill.physical_spill(traj)
        out["physical"] = {"fraction_out": ph.fraction_out, "worst_axial": ph.worst_axial,
                           "worst_time_s": ph.worst_time, "max_angle_rad": ph.max_angle}
        zeta = traj.mismatch.get("slosh_zeta")
        zeta = 0.05 if zeta is None else zeta
        l, g = traj.params["l"], traj.params["g"]
        om = spill.slosh_frequency(2 * spill.CUP_HALF_WIDTH * l, spill.CUP_HEIGHT * l, g)
        ests = {"slosh_one_way": spill.slosh_estimate(traj, omega=om, zeta=zeta)}
        if spill.has_slosh_body(traj):
            ests["slosh_body"] = spill.slosh_kept(traj)
        for key, r in ests.items():
            out[key] = {"zeta": r.zeta, "omega": r.omega, "kept_percent": r.kept_percent,
                        "max_abs_tan_phi": r.max_abs_tan, "empty_time_s": r.empty_time,
                        "max_abs_phi_rad": float(np.max(np.abs(r.phi)))}
    st = traj.solver.get("solve_time")
    if st is not None and len(st):
        out["solve_time_first_s"] = float(st[0])
        out["solve_time_later_median_s"] = float(np.median(st[1:])) if len(st) > 1 else float("nan")
        out["status_counts"] = {str(int(k)): int(v) for k, v in zip(*np.unique(traj.solver["status"],
                                                                                return_counts=True))}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=["chardonnay", "chardonnay_seated"])
    ap.add_argument("--cd", type=float, default=None, help="drag coefficient of model and plant")
    ap.add_argument("--wind", type=float, default=0.0, help="plant wind wn [m/s] (negative: headwind)")
    ap.add_argument("--cup-mass", type=float, default=1.0, help="plant cup mass factor")
    ap.add_argument("--slosh", type=float, default=None, metavar="ZETA",
                    help="plant with the first slosh mode as a pendulum of damping ratio ZETA (MuJoCo only)")
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "model"])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "chardonnay")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--true-model", action="store_true",
                    help="the controller's model has the plant's cup mass (the best a controller could do)")
    ap.add_argument("--multistart", type=int, default=0, metavar="K",
                    help="plan from the best of K perturbed-start first solves and the default one")
    ap.add_argument("--multistart-scale", type=float, default=0.01,
                    help="standard deviation of the start perturbations (state units)")
    ap.add_argument("--quick", action="store_true", help="smoke test: few iterations, 0.1 s of flight")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    from quadsim.recording_chardonnay import record_chardonnay
    from quadsim.scenarios.chardonnay import controller_for

    mismatch = {"wind_n": args.wind, "cup_mass": args.cup_mass, "slosh_zeta": args.slosh}
    if args.slosh is not None and args.plant != "mujoco":
        ap.error("--slosh needs the MuJoCo plant")
    summary = []
    for name in args.scenario:
        sc = quadsim.scenario(name)
        if args.cd is not None:
            sc.params = sc.params.replace(CD=args.cd)
        tag = name + (f"_cd{args.cd:g}" if args.cd is not None else "") + \
            (f"_wind{args.wind:g}" if args.wind else "") + (f"_cup{args.cup_mass:g}" if args.cup_mass != 1 else "") + \
            (f"_slosh{args.slosh:g}" if args.slosh is not None else "") + \
            (f"_multistart{args.multistart}" if args.multistart else "")
        opts = {"first_iterations": 2, "iterations": 1} if args.quick else {}
        if args.true_model:
            from controllers.nlmpc import ChardonnayNLMPC, NLMPCOptions
            from quadsim.scenarios.chardonnay import STEPS, TARGET

            tag += "_truemodel"
            ctrl = ChardonnayNLMPC(sc.params.replace(mc=sc.params.mc * args.cup_mass), steps=STEPS,
                                   target=TARGET, options=NLMPCOptions(**dict(sc.extras["nlmpc_options"], **opts)))
        else:
            ctrl = controller_for(sc, **opts)
        ms = None
        if args.multistart:
            ctrl, ms = multistart(sc, args.multistart, args.multistart_scale)
        traj = quadsim.simulate(sc, controller=ctrl, plant=args.plant, mismatch=mismatch,
                                duration=0.1 if args.quick else None)
        traj.save(args.out / f"{tag}.npz")
        plot(traj, args.out / f"{tag}.png")
        if not args.no_record:
            record_chardonnay(traj, args.out / f"{tag}.rrd", sc)
        rep = report(sc, traj)
        if ms is not None:
            rep["multistart"] = ms
        if ctrl.first_plan_tilt is not None:  # the first plan's own optimum: course rule at the control steps
            rep["first_plan_kept_percent"] = float(100 * (1 - np.tan(ctrl.first_plan_tilt) / 3.9))
            print(f"{tag}: first plan keeps {rep['first_plan_kept_percent']:.2f} % (control steps)")
        summary.append(rep)
        ev = rep["evaluation"]
        print(f"{tag}: kept {rep['kept_percent']:.2f} % (leaking {rep['kept_percent_leaking']:.2f} %), "
              f"max F {rep['max_rod_force_N']:+.3f} N, passed={ev['passed']}")
        for c in ev["checks"]:
            print(f"   {'ok ' if c['passed'] else 'NO '} {c['name']}: {c['value']:.4g} ({c['op']} {c['target']:g})")
        for key in ("slosh_body", "slosh_one_way"):
            if key in rep:
                r = rep[key]
                print(f"   {key} (zeta {r['zeta']:g}): kept {r['kept_percent']:.2f} %, max |phi| "
                      f"{r['max_abs_phi_rad']:.3f} rad, empty at {r['empty_time_s']:.3f} s")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))


if __name__ == "__main__":
    main()
