"""Robustness sweeps: a scenario x plant mismatches x seeds, on local cores or a Dask cluster.

A sweep is the Monte Carlo study

    S(m) = P_seed[ scenario succeeds on a plant with mismatch m ]

estimated on a set of mismatch points ``m`` (a grid, ``mass=0.5:1.5:11``, or a
seeded uniform random sample of boxes) with ``n`` seeds each (the seed draws
the course-disturbance kicks and the measurement noise).  Success is the
scenario's own declared criteria (:meth:`quadsim.Scenario.evaluate`, which
picks ``disturbance_criteria`` when the disturbance is on); a run whose
simulation raises :class:`quadsim.SimulationError` is a failed run, recorded
with its error, never a crash of the sweep.

Each run is a pure function of its :class:`RunSpec` (scenario, mismatch, seed,
disturbance, plant, duration, code version), so the table is identical run
for run whichever executes it: in this process (``workers=0``), a local
process pool (``workers=N``, default all cores) or a Dask cluster
(``scheduler=ADDRESS``).  The run key is a hash of the spec; every finished
run is appended as one JSON line to ``runs.jsonl``, so an interrupted sweep
resumes without recomputing finished runs, and a change of the simulation
code (the key's code version) recomputes everything.

Per cell (one mismatch point and disturbance setting) the table reports the
success rate with its Wilson 95 % interval

    p_hat +- ..., centre (p_hat + z^2/2n) / (1 + z^2/n), half-width
    z sqrt(p_hat (1 - p_hat)/n + z^2/4n^2) / (1 + z^2/n),  z = 1.96,

and p50 / p95 / max over seeds of each per-run metric (position RMS and max
error, distance 0.9 s after each kick, saturated commands, solver time).

Outputs in ``out_dir``: ``runs.jsonl`` (the resume log), ``runs.csv``,
``cells.csv``, ``sweep.json`` (configuration, runs, cells, envelope edge) and
``heatmap.png`` (success rate over two chosen axes).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import csv
import hashlib
import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from .mismatch import Mismatch

__all__ = ["Axis", "RunSpec", "SweepResult", "parse_axis", "parse_seeds", "grid_points",
           "sample_points", "plan_runs", "run_one", "run_sweep", "code_version", "load_sweep",
           "add_arguments", "run_cli", "VOLATILE_FIELDS"]

MISMATCH_FIELDS = tuple(f.name for f in fields(Mismatch))
# record fields that depend on who ran it and when, not on the run itself
VOLATILE_FIELDS = ("wall_s", "cpu_s", "setup_s", "worker")
# per-run metrics aggregated per cell (p50, p95, max over the cell's runs)
METRICS = ("position_rms_m", "position_max_m", "kick_distance_max_m", "kick_distance_median_m",
           "saturated_commands", "thrust_violation_N", "solve_time_p50_s", "solve_time_p95_s",
           "solve_time_max_s", "iterations_max")
UNITS = {"mass": "x model", "inertia": "x model", "arm": "x model", "thrust_gain": "x model",
         "cup_mass": "x model", "motor_lag": "s", "delay": "steps", "noise": "state units",
         "wind_n": "m/s", "wind_d": "m/s"}
# files whose edits cannot change a run's result (they only present results)
_PRESENTATION = {"report.py", "cli.py", "plots.py", "recording.py", "progress.py", "viewer.py"}


# ---------------------------------------------------------------------------- axes and plans

@dataclass(frozen=True)
class Axis:
    """One mismatch axis: ``values`` (a grid) or ``[low, high]`` (uniform random samples).

    Attributes:
        name: a :class:`~quadsim.mismatch.Mismatch` field (``"mass"``, ``"motor_lag"`` [s], ...).
        values: grid values, or None for a sampled axis.
        low, high: the sampling box of a sampled axis.
    """

    name: str
    values: tuple | None = None
    low: float | None = None
    high: float | None = None

    def __post_init__(self):
        if self.name not in MISMATCH_FIELDS:
            raise ValueError(f"unknown mismatch axis {self.name!r}; valid: {', '.join(MISMATCH_FIELDS)}")
        if self.values is None and (self.low is None or self.high is None):
            raise ValueError(f"axis {self.name}: give grid values or a [low, high] box")
        if self.values is not None and len(self.values) == 0:
            raise ValueError(f"axis {self.name}: empty grid")

    @property
    def sampled(self) -> bool:
        return self.values is None

    def spec(self) -> str:
        if self.sampled:
            return f"{self.name}={self.low:g}:{self.high:g}"
        return f"{self.name}=" + ",".join(f"{v:g}" for v in self.values)

    def as_dict(self) -> dict:
        return {"name": self.name, "values": None if self.values is None else list(self.values),
                "low": self.low, "high": self.high, "unit": UNITS.get(self.name, "")}


def _number(name: str, text: str):
    try:
        return int(text) if name == "delay" else float(text)
    except ValueError:
        raise ValueError(f"axis {name}: {text!r} is not a number") from None


def parse_axis(text: str, *, sampled: bool = False) -> Axis:
    """Parse ``name=lo:hi:n`` (``n`` points, ends included), ``name=v1,v2,...`` or,
    with ``sampled=True``, ``name=lo:hi`` (a uniform sampling box).

    ``delay`` (whole steps) accepts ``delay=0:3`` as the integer range 0..3 on a grid.
    """
    name, sep, spec = str(text).partition("=")
    name, spec = name.strip(), spec.strip()
    if not sep or not spec:
        raise ValueError(f"axis must be written name=lo:hi:n, name=v1,v2,... or name=lo:hi; got {text!r}")
    if name not in MISMATCH_FIELDS:
        raise ValueError(f"unknown mismatch axis {name!r}; valid: {', '.join(MISMATCH_FIELDS)}")
    parts = spec.split(":")
    if sampled:
        if len(parts) != 2:
            raise ValueError(f"a sampled axis is name=lo:hi, got {text!r}")
        lo, hi = (float(_number(name, p)) for p in parts)
        if not hi > lo:
            raise ValueError(f"axis {name}: need lo < hi, got {text!r}")
        return Axis(name, low=lo, high=hi)
    if len(parts) == 3:
        lo, hi = float(parts[0]), float(parts[1])
        n = int(parts[2])
        if n < 1:
            raise ValueError(f"axis {name}: need at least one point, got {text!r}")
        vals = np.linspace(lo, hi, n)
        # round away the last-bit noise of linspace so 0.5:1.5:11 gives 0.6, not 0.6000000000000001
        vals = [float(f"{v:.12g}") for v in vals]
        if name == "delay":
            vals = sorted({int(round(v)) for v in vals})
        return Axis(name, values=tuple(vals))
    if len(parts) == 2 and name == "delay":
        lo, hi = int(parts[0]), int(parts[1])
        return Axis(name, values=tuple(range(lo, hi + 1)))
    if len(parts) == 1:
        return Axis(name, values=tuple(_number(name, v) for v in spec.split(",") if v.strip()))
    raise ValueError(f"cannot parse axis {text!r}; use name=lo:hi:n or name=v1,v2,...")


def parse_seeds(spec) -> tuple[int, ...]:
    """``10`` -> seeds 0..9; ``"3:8"`` -> 3..7; ``"1,5,9"`` -> those; an iterable -> itself."""
    if isinstance(spec, int):
        if spec < 1:
            raise ValueError(f"need at least one seed, got {spec}")
        return tuple(range(spec))
    if not isinstance(spec, str):
        return tuple(int(s) for s in spec)
    spec = spec.strip()
    if ":" in spec:
        lo, hi = (int(p) for p in spec.split(":"))
        return tuple(range(lo, hi))
    if "," in spec:
        return tuple(int(s) for s in spec.split(",") if s.strip())
    return parse_seeds(int(spec))


def grid_points(axes: Sequence[Axis]) -> list[dict]:
    """The Cartesian product of the axes' grids, last axis fastest."""
    pts = [{}]
    for ax in axes:
        pts = [{**p, ax.name: v} for p in pts for v in ax.values]
    return pts


def sample_points(axes: Sequence[Axis], n: int, seed: int = 0) -> list[dict]:
    """``n`` points drawn uniformly in the box of the sampled axes (seeded, so reproducible);
    grid axes of ``axes`` are crossed with the samples."""
    sampled = [a for a in axes if a.sampled]
    grid = [a for a in axes if not a.sampled]
    rng = np.random.default_rng([seed, 0x5EE9])
    draws = []
    for _ in range(n):
        d = {}
        for a in sampled:
            v = float(rng.uniform(a.low, a.high))
            d[a.name] = int(round(v)) if a.name == "delay" else float(f"{v:.12g}")
        draws.append(d)
    return [{**g, **d} for g in grid_points(grid) for d in draws]


def code_version() -> str:
    """``quadsim.__version__`` plus a hash of the simulation code (quadsim, controllers, models).

    Part of every run key: after an edit that could change a result, a resumed
    sweep recomputes.  Files that only present results (report, CLI, plots,
    recording) are left out.
    """
    import quadsim

    root = Path(quadsim.__file__).resolve().parent
    h = hashlib.sha256()
    files = sorted(p for p in root.rglob("*.py") if p.name not in _PRESENTATION)
    try:
        import controllers

        croot = Path(controllers.__file__).resolve().parent
        files += sorted(croot.rglob("*.py"))
    except ImportError:
        croot = None
    models = root.parent / "models"
    if not models.is_dir():
        models = root / "models"
    files += sorted(models.glob("*.xml")) if models.is_dir() else []
    for p in files:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return f"{quadsim.__version__}+{h.hexdigest()[:12]}"


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of a sweep (everything its result depends on, plus its place)."""

    index: int
    cell: int
    scenario: str
    mismatch: tuple  # ((field, value), ...) of the changed fields, sorted
    seed: int
    disturbance: bool
    plant: str = "mujoco"
    duration: float | None = None
    code: str = ""

    @property
    def key(self) -> str:
        ident = {"scenario": self.scenario, "mismatch": Mismatch.coerce(dict(self.mismatch)).as_dict(),
                 "seed": self.seed, "disturbance": self.disturbance, "plant": self.plant,
                 "duration": self.duration, "code": self.code}
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:20]


def plan_runs(scenario: str, points: Sequence[dict], seeds: Iterable[int], disturbances=(True,), *,
              base: dict | None = None, plant: str = "mujoco", duration: float | None = None,
              code: str = "") -> list[RunSpec]:
    """Every (point, disturbance, seed) as a :class:`RunSpec`; ``base`` mismatch under every point."""
    seeds = tuple(seeds)
    specs, cell = [], 0
    for pt in points:
        mm = Mismatch.coerce({**(base or {}), **pt})  # validates every value here, in the parent
        items = tuple(sorted(mm.changed().items()))
        for dist in disturbances:
            for s in seeds:
                specs.append(RunSpec(len(specs), cell, scenario, items, int(s), bool(dist), plant,
                                     duration, code))
            cell += 1
    return specs


# ---------------------------------------------------------------------------- one run (in a worker)

_CACHE: dict[str, tuple] = {}


def _scenario_and_controller(ref):
    """The scenario and a pristine controller, built once per process and cached by name.

    ``ref`` is a registry name or ``(name, pickled zero-argument factory)``.  Each run
    gets a deep copy of the pristine controller (as fresh as ``scenario.controller()``,
    without re-planning); a controller that cannot be copied is rebuilt per run.
    """
    name = ref if isinstance(ref, str) else ref[0]
    cache_key = name if isinstance(ref, str) else f"{name}#{hashlib.sha256(ref[1]).hexdigest()[:16]}"
    hit = _CACHE.get(cache_key)
    if hit is None:
        if isinstance(ref, str):
            from .scenarios import scenario as get

            sc = get(ref)
        else:
            import pickle

            sc = pickle.loads(ref[1])()
        _ = sc.reference  # plan a lazy reference once
        template = sc.controller()
        try:
            copy.deepcopy(template)
            copyable = True
        except Exception:
            copyable = False
        hit = _CACHE[cache_key] = (sc, template, copyable)
    sc, template, copyable = hit
    return sc, (copy.deepcopy(template) if copyable else sc.controller())


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _percentile(values, q):
    v = np.asarray([x for x in values if x is not None], float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def run_metrics(traj) -> dict:
    """Per-run metrics of a (possibly partial) trajectory; None where not defined."""
    from .metrics import distance_after_kicks, saturation_count, thrust_violation, tracking_max, tracking_rms

    m = {k: None for k in METRICS}
    m["saturated_commands"] = saturation_count(traj)
    m["thrust_violation_N"] = _finite(thrust_violation(traj))
    if traj.reference is not None and traj.steps:
        m["position_rms_m"] = _finite(tracking_rms(traj))
        m["position_max_m"] = _finite(tracking_max(traj))
    if len(traj.kick_steps):
        d = distance_after_kicks(traj)
        if d.size:
            m["kick_distance_max_m"] = _finite(np.max(d))
            m["kick_distance_median_m"] = _finite(np.median(d))
    times = [np.asarray(v, float) for k, v in traj.solver.items() if k.endswith("time")]
    if times:
        t = np.concatenate(times)
        t = t[np.isfinite(t)]
        if t.size:
            m["solve_time_p50_s"] = float(np.percentile(t, 50))
            m["solve_time_p95_s"] = float(np.percentile(t, 95))
            m["solve_time_max_s"] = float(np.max(t))
    if "iterations" in traj.solver:
        it = np.asarray(traj.solver["iterations"], float)
        it = it[np.isfinite(it)]
        m["iterations_max"] = float(np.max(it)) if it.size else None
    return m


def run_one(ref, spec: RunSpec) -> dict:
    """Run one spec and return its record (a flat, JSON-ready dict)."""
    from .sim import SimulationError, simulate

    ts = time.perf_counter()
    sc, ctrl = _scenario_and_controller(ref)
    setup = time.perf_counter() - ts  # building the scenario and controller: once per process
    mm = dict(spec.mismatch)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        traj = simulate(sc, controller=ctrl, plant=spec.plant, disturbance=spec.disturbance,
                        mismatch=mm, seed=spec.seed, duration=spec.duration)
    except SimulationError as exc:
        traj = exc.trajectory
        if traj is None:
            raise
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ev = sc.evaluate(traj, disturbance=spec.disturbance)
    checks = [{"name": c["name"], "value": _finite(c["value"]), "target": c["target"], "op": c["op"],
               "passed": bool(c["passed"])} for c in ev["checks"]]
    rec = {"key": spec.key, "index": spec.index, "cell": spec.cell, "scenario": spec.scenario,
           "plant": spec.plant, "mismatch": mm, "seed": spec.seed, "disturbance": spec.disturbance,
           "duration": spec.duration, "code": spec.code, "status": traj.status,
           "passed": bool(ev["passed"]), "error": traj.error, "failed_step": int(traj.failed_step),
           "steps": int(traj.steps), "checks": checks}
    rec.update(run_metrics(traj))
    rec["wall_s"] = wall
    rec["cpu_s"] = cpu  # CPU time of this process: wall >> cpu means the cores are shared
    rec["setup_s"] = setup
    rec["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return rec


def _run_chunk(ref, specs) -> list[dict]:
    return [run_one(ref, s) for s in specs]


def _worker_threads() -> None:
    """Keep numerical libraries single-threaded in a worker (one process per core)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        os.environ[var] = "1"


@contextlib.contextmanager
def _single_thread_env():
    """Child processes start with single-threaded BLAS/OpenMP (read when they import numpy)."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
    old = {k: os.environ.get(k) for k in names}
    os.environ.update({k: "1" for k in names})
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# ---------------------------------------------------------------------------- the resume log

def _read_log(path: Path) -> dict[str, dict]:
    """Records of ``runs.jsonl`` by key; a torn last line (a kill mid-write) is cut off."""
    done: dict[str, dict] = {}
    if not path.exists():
        return done
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        cut = raw.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)
        raw = raw[:cut]
    for line in raw.decode().splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "key" in rec:
            done[rec["key"]] = rec
    return done


# ---------------------------------------------------------------------------- executors

class _InProcess:
    nworkers = 1

    def submit(self, fn, *args):
        from concurrent.futures import Future

        f = Future()
        try:
            f.set_result(fn(*args))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller like a pool would
            f.set_exception(exc)
        return f

    def wait_one(self, pending):
        return pending.popleft()

    def close(self, pending=(), cancel=False):
        pass


class _Pool:
    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.nworkers = workers
        # spawn, not fork: the parent may hold threads (progress bar, Dask) and MuJoCo state
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                        initializer=_worker_threads)

    def submit(self, fn, *args):
        return self.pool.submit(fn, *args)

    def wait_one(self, pending):
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        f = next(iter(done))
        pending.remove(f)
        return f

    def close(self, pending=(), cancel=False):
        self.pool.shutdown(wait=True, cancel_futures=cancel)


class _Dask:
    def __init__(self, scheduler):
        try:
            from distributed import Client
        except ImportError:  # pragma: no cover - the cluster extra is missing
            raise RuntimeError("--scheduler needs dask[distributed]: pip install 'quadsim[cluster]'") from None
        if hasattr(scheduler, "submit"):  # a Client
            self.client, self.own = scheduler, False
        else:  # an address, or a Cluster object (LocalCluster, dask-jobqueue SLURMCluster, ...)
            addr = getattr(scheduler, "scheduler_address", scheduler)
            self.client, self.own = Client(addr), True
        self.nworkers = max(1, sum(self.client.nthreads().values()))

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait_one(self, pending):
        from distributed import wait

        done = wait(list(pending), return_when="FIRST_COMPLETED").done
        f = next(iter(done))
        pending.remove(f)
        return f

    def close(self, pending=(), cancel=False):
        if cancel and pending:
            self.client.cancel(list(pending))
        if self.own:
            self.client.close()


# ---------------------------------------------------------------------------- aggregation

def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def aggregate(runs: Sequence[dict], axes: Sequence[Axis]) -> list[dict]:
    """One row per cell: its mismatch, n, success rate (+ Wilson 95 %), failures, metric percentiles."""
    by_cell: dict[int, list[dict]] = {}
    for r in runs:
        by_cell.setdefault(r["cell"], []).append(r)
    cells = []
    for cid in sorted(by_cell):
        rs = by_cell[cid]
        mm = Mismatch.coerce(rs[0]["mismatch"]).as_dict()
        n, k = len(rs), sum(r["passed"] for r in rs)
        lo, hi = wilson(k, n)
        row = {"cell": cid, **{a.name: mm[a.name] for a in axes}, "mismatch": rs[0]["mismatch"],
               "disturbance": rs[0]["disturbance"], "n": n, "passed": k, "success_rate": k / n,
               "success_lo95": lo, "success_hi95": hi,
               "failed_runs": sum(r["status"] != "ok" for r in rs)}
        for m in METRICS:
            vals = [r.get(m) for r in rs]
            row[f"{m}_p50"] = _percentile(vals, 50)
            row[f"{m}_p95"] = _percentile(vals, 95)
            row[f"{m}_max"] = _percentile(vals, 100)
        # the criterion that fails most often in this cell
        fails: dict[str, int] = {}
        for r in rs:
            for c in r["checks"]:
                if not c["passed"]:
                    fails[c["name"]] = fails.get(c["name"], 0) + 1
        row["most_failed_check"] = max(fails, key=fails.get) if fails else ""
        cells.append(row)
    return cells


def success_grid(cells: Sequence[dict], x: Axis, y: Axis | None, *, disturbance=None) -> np.ndarray:
    """``[len(y.values), len(x.values)]`` success rate, pooled over any other axes (NaN: no runs)."""
    ny = 1 if y is None else len(y.values)
    k = np.zeros((ny, len(x.values)))
    n = np.zeros_like(k)
    xi = {v: i for i, v in enumerate(x.values)}
    yi = {v: i for i, v in enumerate(y.values)} if y is not None else None
    for c in cells:
        if disturbance is not None and c["disturbance"] != disturbance:
            continue
        i = xi.get(c[x.name])
        j = 0 if y is None else yi.get(c[y.name])
        if i is None or j is None:
            continue
        k[j, i] += c["passed"]
        n[j, i] += c["n"]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, k / np.maximum(n, 1), np.nan)


def envelope_edge(cells, x: Axis, y: Axis | None, *, threshold: float = 0.9, disturbance=None) -> list[dict]:
    """For each value of ``y``: the contiguous range of ``x`` where the success rate is
    >= ``threshold``: the one around the nominal value (the grid value nearest to no
    mismatch) if the nominal succeeds, else the widest one (``nominal_inside`` False);
    ``x_lo``/``x_hi`` None when no grid value succeeds.  ``open_lo``/``open_hi`` flag a
    range that reaches the grid's end (the envelope may go further)."""
    if x.sampled or (y is not None and y.sampled):
        return []
    g = success_grid(cells, x, y, disturbance=disturbance)
    nominal = getattr(Mismatch(), x.name)
    i0 = int(np.argmin([abs(v - nominal) for v in x.values]))
    out = []
    for j in range(g.shape[0]):
        inside = g[j] >= threshold  # NaN (no runs) counts as outside
        yv = None if y is None else y.values[j]
        runs, i = [], 0
        while i < len(inside):
            if inside[i]:
                k = i
                while k + 1 < len(inside) and inside[k + 1]:
                    k += 1
                runs.append((i, k))
                i = k + 1
            else:
                i += 1
        if not runs:
            out.append({"y": yv, "x_lo": None, "x_hi": None, "nominal_inside": False})
            continue
        around = [r for r in runs if r[0] <= i0 <= r[1]]
        lo, hi = around[0] if around else max(runs, key=lambda r: (r[1] - r[0], -abs((r[0] + r[1]) / 2 - i0)))
        out.append({"y": yv, "x_lo": x.values[lo], "x_hi": x.values[hi], "nominal_inside": bool(around),
                    "open_lo": lo == 0, "open_hi": hi == len(inside) - 1})
    return out


# ---------------------------------------------------------------------------- the heat map

def _fmt(v) -> str:
    return f"{v:g}"


def _outline(ax, inside: np.ndarray) -> None:
    """Draw the border between cells inside the envelope (``inside[j, i]``) and the rest."""
    ny, nx = inside.shape
    segs = []
    for j in range(ny):
        for i in range(nx):
            if not inside[j, i]:
                continue
            if i == nx - 1 or not inside[j, i + 1]:
                segs.append(((i + 0.5, i + 0.5), (j - 0.5, j + 0.5)))
            if i == 0 or not inside[j, i - 1]:
                segs.append(((i - 0.5, i - 0.5), (j - 0.5, j + 0.5)))
            if j == ny - 1 or not inside[j + 1, i]:
                segs.append(((i - 0.5, i + 0.5), (j + 0.5, j + 0.5)))
            if j == 0 or not inside[j - 1, i]:
                segs.append(((i - 0.5, i + 0.5), (j - 0.5, j - 0.5)))
    for xs, ys in segs:
        ax.plot(xs, ys, color="black", lw=2.0, solid_capstyle="round")


def plot_heatmap(result: "SweepResult", path, x: str | None = None, y: str | None = None) -> Path | None:
    """Success rate over two axes (pooled over the others), one panel per disturbance setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = {a.name: a for a in result.axes}
    if not axes:
        return None
    names = list(axes)
    x = x or names[0]
    y = y if y is not None else (names[1] if len(names) > 1 and names[1] != x else None)
    if x not in axes or (y is not None and y not in axes):
        raise ValueError(f"heat map axes must be swept axes ({', '.join(names)}), got {x!r}, {y!r}")
    ax_x, ax_y = axes[x], (axes[y] if y else None)
    dists = sorted({c["disturbance"] for c in result.cells})
    fig, panels = plt.subplots(1, len(dists), figsize=(6.4 * len(dists), 5.0), squeeze=False)
    cmap = plt.get_cmap("RdYlGn")
    pooled = [a for a in names if a not in (x, y)]
    for ax, dist in zip(panels[0], dists):
        label = "with the course disturbance" if dist else "without disturbance"
        if ax_x.sampled or (ax_y is not None and ax_y.sampled):
            pts = [c for c in result.cells if c["disturbance"] == dist]
            xs = [c[x] for c in pts]
            ys = [c[y] if y else 0.0 for c in pts]
            sc = ax.scatter(xs, ys, c=[c["success_rate"] for c in pts], cmap=cmap, vmin=0, vmax=1,
                            s=60, edgecolors="k", linewidths=0.4)
        else:
            g = success_grid(result.cells, ax_x, ax_y, disturbance=dist)
            sc = ax.imshow(g, origin="lower", cmap=cmap, vmin=0, vmax=1, aspect="auto",
                           interpolation="nearest")
            ax.set_xticks(range(len(ax_x.values)), [_fmt(v) for v in ax_x.values],
                          rotation=45 if len(ax_x.values) > 8 else 0)
            if ax_y is not None:
                ax.set_yticks(range(len(ax_y.values)), [_fmt(v) for v in ax_y.values])
            else:
                ax.set_yticks([])
            _outline(ax, g >= result.config.get("edge_threshold", 0.9))
            if g.size <= 400:
                for (j, i), v in np.ndenumerate(g):
                    if np.isfinite(v):
                        ax.text(i, j, f"{100 * v:.0f}", ha="center", va="center", fontsize=7,
                                color="black" if 0.15 < v < 0.85 else "white")
            # the scenario's declared envelope points that lie in this plane
            for e in result.envelope:
                if not e or not set(e) <= {x, y}:
                    continue
                if True:
                    ex = e.get(x, getattr(Mismatch(), x))
                    ey = e.get(y, getattr(Mismatch(), y)) if y else 0
                    try:
                        px = np.interp(ex, ax_x.values, range(len(ax_x.values)))
                        py = np.interp(ey, ax_y.values, range(len(ax_y.values))) if ax_y else 0
                    except Exception:
                        continue
                    ax.plot(px, py, marker="D", ms=9, mfc="none", mec="black", mew=1.6)
        ax.set_xlabel(f"{x} [{UNITS.get(x, '')}]")
        ax.set_ylabel(f"{y} [{UNITS.get(y, '')}]" if y else "")
        n_seeds = len(result.seeds)
        title = f"{result.scenario}: success rate [%], {label}\n{n_seeds} seeds per cell"
        if pooled:
            title += f", pooled over {', '.join(pooled)}"
        ax.set_title(title, fontsize=10)
        fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.03, label="success rate")
    thr = result.config.get("edge_threshold", 0.9)
    sampled = ax_x.sampled or (ax_y is not None and ax_y.sampled)
    note = "" if sampled else f"black line: border of the cells with success >= {100 * thr:.0f} %"
    if result.envelope and not sampled:
        note += "; diamonds: the scenario's declared envelope"
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.text(0.01, 0.01, note, fontsize=8)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------- results

@dataclass(frozen=True)
class SweepResult:
    """A sweep's table.

    Attributes:
        scenario: scenario name.
        axes: the swept axes.
        seeds: the seeds of every cell.
        runs: per-run records, in plan order (``index``).
        cells: per-cell aggregates.
        out_dir: where the files are (None for a sweep not written to disk).
        complete: every planned run is in ``runs`` (False after ``limit`` or an interruption).
        computed, reused: runs computed by this call / taken from the resume log.
        wall_s: wall time of this call [s].
        config: the sweep's configuration (as written to ``sweep.json``).
        envelope: the scenario's declared envelope (for the heat map).
        edge: the envelope edge over the heat-map axes (see :func:`envelope_edge`).
    """

    scenario: str
    axes: tuple
    seeds: tuple
    runs: tuple
    cells: tuple
    out_dir: Path | None = None
    complete: bool = True
    computed: int = 0
    reused: int = 0
    wall_s: float = 0.0
    config: dict = field(default_factory=dict)
    envelope: tuple = ()
    edge: tuple = ()

    @property
    def success_rate(self) -> float:
        return float(np.mean([r["passed"] for r in self.runs])) if self.runs else float("nan")

    @property
    def runs_per_s(self) -> float:
        return self.computed / self.wall_s if self.wall_s > 0 else float("nan")

    def table(self, *, volatile: bool = False) -> list[dict]:
        """The per-run records; without ``volatile`` fields (wall time, worker) by default,
        so tables from different executors compare equal."""
        if volatile:
            return [dict(r) for r in self.runs]
        return [{k: v for k, v in r.items() if k not in VOLATILE_FIELDS} for r in self.runs]


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, dict):
        return str(Mismatch.coerce(v)) if set(v) <= set(MISMATCH_FIELDS) else json.dumps(v)
    return v


def _write_csv(path: Path, rows: Sequence[dict], columns: Sequence[str]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in columns])
    tmp.replace(path)


def _write_outputs(res: SweepResult, out: Path, heatmap_axes) -> dict:
    files = {}
    axes_names = [a.name for a in res.axes]
    check_names = []
    for r in res.runs:
        for c in r["checks"]:
            if c["name"] not in check_names:
                check_names.append(c["name"])
    run_rows = []
    for r in res.runs:
        row = dict(r)
        mm = Mismatch.coerce(r["mismatch"]).as_dict()
        for a in axes_names:
            row[a] = mm[a]
        for c in r["checks"]:
            row[c["name"]] = c["value"]
        run_rows.append(row)
    run_cols = (["index", "cell", "key", "scenario", "plant", *axes_names, "mismatch", "seed",
                 "disturbance", "status", "passed", "failed_step", "steps", *METRICS, *check_names,
                 "error", "wall_s", "cpu_s", "setup_s", "worker"])
    _write_csv(out / "runs.csv", run_rows, run_cols)
    files["runs_csv"] = "runs.csv"
    cell_cols = ["cell", *axes_names, "mismatch", "disturbance", "n", "passed", "success_rate",
                 "success_lo95", "success_hi95", "failed_runs", "most_failed_check"]
    cell_cols += [f"{m}_{q}" for m in METRICS for q in ("p50", "p95", "max")]
    _write_csv(out / "cells.csv", res.cells, cell_cols)
    files["cells_csv"] = "cells.csv"
    if res.cells:
        hx, hy = heatmap_axes if heatmap_axes else (None, None)
        png = plot_heatmap(res, out / "heatmap.png", hx, hy)
        if png is not None:
            files["heatmap"] = png.name
    doc = {**res.config, "complete": res.complete, "n_runs": len(res.runs),
           "success_rate": res.success_rate, "envelope": list(res.envelope),
           "envelope_edge": list(res.edge), "files": {**files, "sweep_json": "sweep.json",
                                                      "log": "runs.jsonl"},
           "cells": list(res.cells), "runs": list(res.runs)}
    tmp = out / "sweep.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=False, default=_json_default))
    tmp.replace(out / "sweep.json")
    files["sweep_json"] = "sweep.json"
    return files


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def _clean_nan(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _clean_nan(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_nan(v) for v in obj]
    return obj


def load_sweep(path) -> dict:
    """Read a sweep's ``sweep.json`` (``path``: the file or its folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / "sweep.json"
    return json.loads(path.read_text())


# ---------------------------------------------------------------------------- the driver

def _scenario_ref(scenario):
    """(name, ref for the workers, the scenario itself)."""
    if isinstance(scenario, str):
        from .scenarios import scenario as get

        sc = get(scenario)
        return sc.name, scenario, sc
    if callable(scenario) and not hasattr(scenario, "controller"):
        try:
            import cloudpickle as pickler
        except ImportError:  # pragma: no cover
            import pickle as pickler
        sc = scenario()
        return sc.name, (sc.name, pickler.dumps(scenario)), sc
    raise TypeError("scenario must be a registry name or a zero-argument function returning a Scenario "
                    "(a Scenario object holds closures and cannot be sent to worker processes)")


def _default_chunk(n: int, nworkers: int) -> int:
    # about 16 tasks per worker keeps the load balanced and the progress bar moving,
    # while amortizing the ~1 ms per-task cost of a pool or a Dask scheduler
    return max(1, min(16, n // max(1, 16 * nworkers)))


def run_sweep(scenario, grid: Sequence | None = None, seeds=10, *, samples: int | None = None,
              sample_seed: int = 0, disturbance="auto", fixed: dict | Sequence | None = None,
              plant: str = "mujoco", duration: float | None = None, workers: int | None = None,
              scheduler=None, out_dir=None, resume: bool = True, progress: bool = True,
              limit: int | None = None, chunksize: int | None = None, heatmap=None,
              edge_threshold: float = 0.9, code: str | None = None) -> SweepResult:
    """Run a robustness sweep and write its table.

    Args:
        scenario: a registry name (``"lqr_hover"``) or a zero-argument function that
            builds a :class:`~quadsim.Scenario` (it is pickled to the workers).
        grid: axes, as :class:`Axis` or strings: ``"mass=0.5:1.5:11"`` (11 points),
            ``"delay=0,1,2"``; with ``samples``, ``"mass=0.5:1.5"`` is a sampling box.
        seeds: ``10`` (0..9), ``"3:8"``, ``"1,5"`` or a list; each cell runs every seed.
        samples: draw this many uniform random points in the box of the sampled axes
            (seeded by ``sample_seed``) instead of a grid.
        disturbance: ``True``, ``False``, ``"both"``, or ``"auto"`` (the scenario's
            ``envelope_disturbance``).
        fixed: a mismatch applied under every point (``{"delay": 1}`` or ``["delay=1"]``).
        plant: ``"mujoco"`` or ``"model"``.
        duration: simulated time per run [s] (default: the scenario's).
        workers: local processes; None: all cores; 0: in this process.
        scheduler: a Dask scheduler address (``"tcp://host:8786"``), ``Client`` or
            cluster object; overrides ``workers``.
        out_dir: folder for the outputs and the resume log; None keeps everything in memory.
        resume: reuse the finished runs in ``out_dir/runs.jsonl`` with the same key.
        progress: show a tqdm progress bar (only on a terminal).
        limit: compute at most this many new runs, then stop (``complete=False``).
        chunksize: runs per task (default: about 16 tasks per worker).
        heatmap: ``(x, y)`` axis names of the heat map (default the first two axes).
        edge_threshold: success rate that counts as inside the envelope.
        code: the code version in the run keys (default :func:`code_version`).
    """
    t0 = time.perf_counter()
    name, ref, sc = _scenario_ref(scenario)
    axes = tuple(a if isinstance(a, Axis) else parse_axis(a, sampled=samples is not None)
                 for a in (grid or ()))
    if len({a.name for a in axes}) != len(axes):
        raise ValueError("each mismatch axis may appear once")
    if samples is not None:
        if not any(a.sampled for a in axes):
            raise ValueError("samples needs at least one sampled axis (name=lo:hi)")
        points = sample_points(axes, int(samples), sample_seed)
    else:
        points = grid_points(axes)
    seeds = parse_seeds(seeds)
    if disturbance == "auto":
        disturbance = bool(sc.envelope_disturbance)
    dists = (False, True) if disturbance == "both" else (bool(disturbance),)
    base = Mismatch.coerce(fixed).changed() if fixed is not None else {}
    code = code_version() if code is None else code
    specs = plan_runs(name, points, seeds, dists, base=base, plant=plant, duration=duration, code=code)
    config = {"scenario": name, "plant": plant, "axes": [a.as_dict() for a in axes],
              "samples": samples, "sample_seed": sample_seed if samples is not None else None,
              "seeds": list(seeds), "disturbance": list(dists), "fixed_mismatch": base,
              "duration": duration, "code_version": code, "n_planned": len(specs),
              "edge_threshold": edge_threshold, "heatmap_axes": list(heatmap) if heatmap else None,
              "description": sc.description}

    out = None if out_dir is None else Path(out_dir)
    done: dict[str, dict] = {}
    log = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if resume:
            done = _read_log(out / "runs.jsonl")
        elif (out / "runs.jsonl").exists():
            (out / "runs.jsonl").unlink()
        log = open(out / "runs.jsonl", "a")
    results: dict[int, dict] = {}
    todo = []
    for s in specs:
        rec = done.get(s.key)
        if rec is not None:
            # a reused record takes this plan's place (index/cell), its result is unchanged
            results[s.index] = {**rec, "index": s.index, "cell": s.cell}
        else:
            todo.append(s)
    reused = len(results)
    if limit is not None:
        todo = todo[: max(0, int(limit))]

    computed = 0
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(specs), initial=reused, desc=f"sweep {name}", unit="run",
                   disable=not sys.stderr.isatty(), mininterval=0.5, smoothing=0.05)
    executor = None
    pending: deque = deque()
    interrupted = False
    try:
        if todo:
            if scheduler is not None:
                executor = _Dask(scheduler)
            elif workers == 0:
                executor = _InProcess()
            else:
                n = (os.cpu_count() or 1) if workers is None else int(workers)
                executor = _Pool(max(1, min(n, len(todo))))
            chunk = chunksize or _default_chunk(len(todo), executor.nworkers)
            chunks = deque(todo[i:i + chunk] for i in range(0, len(todo), chunk))
            window = 4 * executor.nworkers
            with _single_thread_env() if isinstance(executor, _Pool) else contextlib.nullcontext():
                while chunks or pending:
                    while chunks and len(pending) < window:
                        pending.append(executor.submit(_run_chunk, ref, chunks.popleft()))
                    fut = executor.wait_one(pending)
                    for rec in fut.result():
                        rec = _clean_nan(rec)
                        results[rec["index"]] = rec
                        computed += 1
                        if log is not None:
                            log.write(json.dumps(rec, allow_nan=False) + "\n")
                    if log is not None:
                        log.flush()
                    if bar is not None:
                        bar.update(len(fut.result()))
    except BaseException:  # Ctrl-C or a bug in a run: drop the queued work, keep what finished
        interrupted = True
        raise
    finally:
        if executor is not None:
            executor.close(pending, cancel=interrupted)
        if bar is not None:
            bar.close()
        if log is not None:
            log.close()
        runs = tuple(results[i] for i in sorted(results))
        cells = tuple(aggregate(runs, axes))
        hx, hy = heatmap if heatmap else ((axes[0].name if axes else None),
                                          (axes[1].name if len(axes) > 1 else None))
        ax_by = {a.name: a for a in axes}
        edge = ()
        if hx in ax_by:
            edge = tuple(envelope_edge(cells, ax_by[hx], ax_by.get(hy), threshold=edge_threshold,
                                       disturbance=dists[-1]))
        res = SweepResult(scenario=name, axes=axes, seeds=seeds, runs=runs, cells=cells, out_dir=out,
                          complete=len(runs) == len(specs), computed=computed, reused=reused,
                          wall_s=time.perf_counter() - t0, config=config,
                          envelope=tuple(sc.envelope), edge=edge)
        if out is not None and runs:
            _write_outputs(res, out, (hx, hy) if hx else None)
    return res


# ---------------------------------------------------------------------------- CLI

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``quadsim sweep``."""
    parser.add_argument("scenario", help="scenario name (quadsim list)")
    parser.add_argument("--grid", "-g", action="append", default=[], metavar="AXIS=LO:HI:N",
                        help="a grid axis: mass=0.5:1.5:11, motor_lag=0:0.05:11, delay=0,1,2 "
                             "(any Mismatch field; repeat for more axes)")
    parser.add_argument("--sample", action="append", default=[], metavar="AXIS=LO:HI",
                        help="a sampled axis (uniform in [LO, HI]); needs --samples")
    parser.add_argument("--samples", type=int, default=None, help="number of random mismatch points")
    parser.add_argument("--sample-seed", type=int, default=0, help="seed of the random mismatch points")
    parser.add_argument("--seeds", default="10", help="N (seeds 0..N-1), A:B or a,b,c (default 10)")
    parser.add_argument("--disturbance", choices=("auto", "on", "off", "both"), default="auto",
                        help="course disturbance: on, off, both, or auto = the scenario's envelope setting")
    parser.add_argument("--set", dest="fixed", action="append", default=[], metavar="K=V",
                        help="a mismatch applied to every run (e.g. delay=1)")
    parser.add_argument("--plant", choices=("mujoco", "model"), default="mujoco")
    parser.add_argument("--duration", type=float, default=None, help="simulated time per run [s]")
    parser.add_argument("--workers", "-j", type=int, default=None,
                        help="local processes (default: all cores; 0: in this process)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler address (tcp://host:8786): run on that cluster")
    parser.add_argument("--out", default=None, help="output folder (default runs/sweeps/SCENARIO)")
    parser.add_argument("--no-resume", action="store_true", help="recompute every run")
    parser.add_argument("--limit", type=int, default=None, help="compute at most N new runs, then stop")
    parser.add_argument("--chunksize", type=int, default=None, help="runs per task")
    parser.add_argument("--heatmap", default=None, metavar="X,Y", help="heat-map axes (default: first two)")
    parser.add_argument("--edge-threshold", type=float, default=0.9,
                        help="success rate counted as inside the envelope (default 0.9)")
    parser.add_argument("--code-version", default=None,
                        help="code version in the run keys (default: a hash of the simulation code); "
                             "pass an old sweep's to reuse its runs after edits you know change no result")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _summary_lines(res: SweepResult) -> list[str]:
    lines = [f"{res.scenario}: {len(res.runs)} runs ({res.computed} computed, {res.reused} reused) "
             f"in {res.wall_s:.1f} s" + (f", {res.runs_per_s:.2f} runs/s" if res.computed else ""),
             f"success rate {100 * res.success_rate:.1f} % over {len(res.cells)} cells; "
             f"failed runs (errors): {sum(r['status'] != 'ok' for r in res.runs)}"]
    if res.edge:
        thr = res.config.get("edge_threshold", 0.9)
        xname = (res.config.get("heatmap_axes") or [res.axes[0].name])[0]
        dist = "with" if (res.config.get("disturbance") or [False])[-1] else "without"
        lines.append(f"envelope (success >= {100 * thr:.0f} %, {dist} the course disturbance) along {xname}:")
        for e in res.edge:
            where = "  " if e["y"] is None else f"  at {_edge_y_name(res)}={e['y']:g}: "
            if e["x_lo"] is None:
                lines.append(f"{where}none")
            else:
                lo = ("<=" if e.get("open_lo") else "") + f"{e['x_lo']:g}"
                hi = f"{e['x_hi']:g}" + ("+" if e.get("open_hi") else "")
                note = "" if e.get("nominal_inside", True) else f" (not the nominal {xname})"
                lines.append(f"{where}{xname} {lo} .. {hi}{note}")
    if not res.complete:
        lines.append(f"incomplete: {len(res.runs)} of {res.config['n_planned']} runs; "
                     "run the same command again to resume")
    if res.out_dir is not None:
        lines.append(f"wrote {res.out_dir}/sweep.json, runs.csv, cells.csv, heatmap.png")
    return lines


def _edge_y_name(res: SweepResult) -> str:
    hm = res.config.get("heatmap_axes")
    if hm and len(hm) > 1 and hm[1]:
        return hm[1]
    return res.axes[1].name if len(res.axes) > 1 else ""


def run_cli(args) -> int:
    """``quadsim sweep``: returns the exit code (0 done, 1 bad arguments, 130 interrupted)."""
    grid = list(args.grid)
    if args.sample:
        if args.samples is None:
            print("quadsim sweep: --sample needs --samples N", file=sys.stderr)
            return 1
    try:
        axes = [parse_axis(g) for g in grid] + [parse_axis(s, sampled=True) for s in args.sample]
        dist = {"auto": "auto", "on": True, "off": False, "both": "both"}[args.disturbance]
        heat = tuple(args.heatmap.split(",")) if args.heatmap else None
        out = args.out or str(Path("runs") / "sweeps" / args.scenario)
        res = run_sweep(args.scenario, axes, args.seeds, samples=args.samples,
                        sample_seed=args.sample_seed, disturbance=dist,
                        fixed=args.fixed or None, plant=args.plant, duration=args.duration,
                        workers=args.workers, scheduler=args.scheduler, out_dir=out,
                        resume=not args.no_resume, progress=not args.no_progress, limit=args.limit,
                        chunksize=args.chunksize, heatmap=heat, edge_threshold=args.edge_threshold,
                        code=args.code_version)
    except KeyboardInterrupt:
        print("\nquadsim sweep: interrupted; finished runs are saved, run the same command to resume",
              file=sys.stderr)
        return 130
    except (ValueError, TypeError, KeyError) as exc:
        print(f"quadsim sweep: {exc}", file=sys.stderr)
        return 1
    for line in _summary_lines(res):
        print(line)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="quadsim sweep", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run_cli(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
