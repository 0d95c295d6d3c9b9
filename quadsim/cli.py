"""The command line: the same API as ``quadsim.scenario`` / ``quadsim.simulate``.

::

    quadsim list
    quadsim run NAME [--plant mujoco|model] [--disturbance] [--seed N]
                     [--mismatch k=v ...] [--duration S] [--record F.rrd] [--plot F.png]
                     [--out F.npz] [--json F.json] [--view]
    quadsim demo [--out runs] [--only NAME ...]
    quadsim sweep ...     (see quadsim sweep --help)
    quadsim report ...    (see quadsim report --help)

Exit codes: 0 success, 1 a run failed (its outputs are still written), 2 bad
input (unknown scenario, malformed mismatch, unwritable output path).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

__all__ = ["main"]


def _jsonable(obj):
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def _fail(msg: str, code: int = 2) -> int:
    print(f"quadsim: error: {msg}", file=sys.stderr)
    return code


def _outputs_writable(paths) -> str | None:
    from .recording import check_writable

    for p in paths:
        if p is None:
            continue
        try:
            existed = Path(p).exists()
            check_writable(p)
            if not existed:
                Path(p).unlink()
        except OSError as exc:
            return str(exc)
    return None


def _format_table(rows: list[dict]) -> str:
    cols = ["scenario", "plant", "status", "passed", "position_rms_m", "saturated_commands", "wall_s"]
    widths = {c: max(len(c), *(len(_cell(r.get(c))) for r in rows)) for c in cols}
    line = "  ".join(c.ljust(widths[c]) for c in cols)
    out = [line, "-" * len(line)]
    for r in rows:
        out.append("  ".join(_cell(r.get(c)).ljust(widths[c]) for c in cols))
    return "\n".join(out)


def _cell(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def run_one(name, *, plant="mujoco", disturbance=False, seed=0, mismatch=None, duration=None,
            record=None, plot=None, out=None, json_path=None, view=False, progress=True,
            quiet=False):
    """Run one scenario and write the requested outputs; returns ``(row, exit_code)``."""
    import quadsim
    from .mismatch import Mismatch
    from .sim import SimulationError

    sc = quadsim.scenario(name)
    mm = Mismatch.coerce(mismatch)
    t0 = time.perf_counter()
    code = 0
    try:
        traj = quadsim.simulate(sc, plant=plant, disturbance=disturbance, mismatch=mm, seed=seed,
                                duration=duration, record=record, view=view, progress=progress)
    except SimulationError as exc:
        traj = exc.trajectory
        code = 1
        print(f"quadsim: run failed: {exc}", file=sys.stderr)
        if traj is None:
            raise
    wall = time.perf_counter() - t0
    summary = traj.summary()
    evaluation = sc.evaluate(traj) if (sc.criteria or sc.disturbance_criteria) else None
    if out:
        traj.save(out)
    if plot:
        from .plots import plot_trajectory

        plot_trajectory(traj, plot)
    if json_path:
        Path(json_path).write_text(json.dumps(_jsonable({"summary": summary, "evaluation": evaluation,
                                                         "wall_time_s": wall}), indent=2))
    row = {"scenario": name, "plant": plant, "status": traj.status,
           "passed": None if evaluation is None else evaluation["passed"],
           "position_rms_m": summary.get("position_rms_m"),
           "saturated_commands": summary["saturated_commands"], "wall_s": wall}
    if not quiet:
        print(f"{name}: mismatch {mm}; {traj.steps} steps in {wall:.2f} s wall "
              f"({traj.steps * traj.dt / max(wall, 1e-9):.0f}x real time)")
        if evaluation is not None:
            for c in evaluation["checks"]:
                mark = "PASS" if c["passed"] else "FAIL"
                print(f"  [{mark}] {c['name']}: {c['value']:.4g} (target {c['op']} {c['target']:g})")
    return row, code


def cmd_list(args) -> int:
    import quadsim

    for name in quadsim.scenario_names():
        if args.verbose:
            sc = quadsim.scenario(name)
            print(f"{name:18s} {sc.params.name:14s} {sc.steps:5d} steps  {sc.description}")
        else:
            print(name)
    return 0


def cmd_run(args) -> int:
    import quadsim
    from .mismatch import Mismatch

    if args.name not in quadsim.scenario_names():
        return _fail(f"unknown scenario {args.name!r}; valid: {', '.join(quadsim.scenario_names())}")
    try:
        mm = Mismatch.coerce(args.mismatch or None)
    except (ValueError, TypeError) as exc:
        return _fail(str(exc))
    bad = _outputs_writable([args.record, args.plot, args.out, args.json])
    if bad:
        return _fail(bad)
    row, code = run_one(args.name, plant=args.plant, disturbance=args.disturbance, seed=args.seed,
                        mismatch=mm, duration=args.duration, record=args.record, plot=args.plot,
                        out=args.out, json_path=args.json, view=args.view, progress=not args.quiet)
    print()
    print(_format_table([row]))
    return code


def cmd_demo(args) -> int:
    import quadsim

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.only or quadsim.scenario_names()
    rows, code = [], 0
    for name in names:
        print(f"== {name}", flush=True)
        try:
            row, c = run_one(name, record=out / f"{name}.rrd", plot=out / f"{name}.png",
                             out=out / f"{name}.npz", json_path=out / f"{name}.json", progress=True)
        except Exception as exc:  # keep going: one broken scenario must not hide the others
            print(f"quadsim: {name} could not run: {type(exc).__name__}: {exc}", file=sys.stderr)
            row, c = {"scenario": name, "plant": "mujoco", "status": "error"}, 1
        rows.append(row)
        code = max(code, c)
    (out / "summary.json").write_text(json.dumps(_jsonable(rows), indent=2))
    print()
    print(_format_table(rows))
    try:
        from . import report

        path = report.write_report(out, out / "report.html")
        print(f"\nreport: {path}")
    except Exception as exc:
        print(f"quadsim: report not written: {type(exc).__name__}: {exc}", file=sys.stderr)
        code = max(code, 1)
    return code


def _add_optional_command(sub, name, module, help_text):
    import importlib

    try:
        mod = importlib.import_module(f"quadsim.{module}")
    except ModuleNotFoundError:
        return
    p = sub.add_parser(name, help=help_text)
    mod.add_arguments(p)
    p.set_defaults(func=mod.run_cli)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quadsim", description="Planar drone control validated in MuJoCo.")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("list", help="list the scenarios")
    p.add_argument("-v", "--verbose", action="store_true", help="also show parameters and descriptions")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("run", help="run one scenario in closed loop")
    p.add_argument("name")
    p.add_argument("--plant", choices=("mujoco", "model"), default="mujoco")
    p.add_argument("--disturbance", action="store_true", help="the course's kicks, once a second")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mismatch", nargs="*", metavar="K=V", default=[],
                   help="plant-only deviations, e.g. mass=1.2 motor_lag=0.03 delay=1")
    p.add_argument("--duration", type=float, default=None, help="simulated time [s]")
    p.add_argument("--record", metavar="F.rrd")
    p.add_argument("--plot", metavar="F.png")
    p.add_argument("--out", metavar="F.npz")
    p.add_argument("--json", metavar="F.json")
    p.add_argument("--view", action="store_true", help="watch live in the Rerun viewer (needs a display)")
    p.add_argument("-q", "--quiet", action="store_true")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("demo", help="run every scenario headless; outputs and a report under --out")
    p.add_argument("--out", default="runs")
    p.add_argument("--only", nargs="*", metavar="NAME")
    p.set_defaults(func=cmd_demo)

    _add_optional_command(sub, "sweep", "sweep", "robustness sweep over mismatches and seeds")
    _add_optional_command(sub, "report", "report", "one HTML page of every run under a folder")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return _fail("interrupted", 130)


if __name__ == "__main__":
    sys.exit(main())
