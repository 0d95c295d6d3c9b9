"""The closed loop: a controller against a plant, producing a :class:`Trajectory`.

Per control step ``i``: the controller gets the measured state (the true state
plus measurement noise, if any) and the step index; its command is validated,
delayed (mismatch ``delay``), clipped to the thrust range (and counted), held
for one period by the plant; then the course disturbance, when on, adds its
kick to the state reached.  A controller that returns a wrong shape, NaN or
infinity stops the run with :class:`ControllerError`, which carries the
trajectory so far (``exc.trajectory``); the recording, if any, is flushed.
"""

from __future__ import annotations

import time as _time
from typing import Callable

import numpy as np

from .disturbance import CourseDisturbance
from .mismatch import Mismatch
from .trajectory import Trajectory

__all__ = ["simulate", "ControllerError", "SimulationError", "kick_indices"]


class SimulationError(RuntimeError):
    """A run stopped early; ``trajectory`` holds everything up to the failure."""

    def __init__(self, message: str, trajectory: Trajectory | None = None):
        super().__init__(message)
        self.trajectory = trajectory


class ControllerError(SimulationError):
    """The controller returned something that is not a finite ``(nu,)`` thrust vector."""


def kick_indices(kind: str) -> tuple[int, ...]:
    """State indices the course disturbance acts on."""
    if kind == "planar":
        from .planar import KICK_INDICES
    else:
        from .chardonnay import KICK_INDICES
    return tuple(KICK_INDICES)


def _check_command(u, nu: int, i: int):
    try:
        arr = np.asarray(u, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(f"controller returned {u!r} at step {i}, not a number array") from None
    if arr.shape != (nu,):
        raise ControllerError(f"controller returned shape {arr.shape} at step {i}, expected ({nu},): {arr!r}")
    if not np.all(np.isfinite(arr)):
        raise ControllerError(f"controller returned a non-finite thrust at step {i}: {arr.tolist()}")
    return arr


def simulate(scenario, controller: Callable | None = None, plant: str = "mujoco",
             disturbance: bool = False, mismatch=None, seed: int = 0, duration: float | None = None,
             *, record=None, view: bool = False, progress: bool = False, substeps_log: bool | None = None,
             physics_dt: float | None = None, physics_integrator: str | None = None) -> Trajectory:
    """Run ``scenario`` in closed loop and return its :class:`Trajectory`.

    Args:
        scenario: a :class:`quadsim.Scenario` (or its name).
        controller: ``ctrl(z, i) -> u``; None builds ``scenario.controller()``.
        plant: ``"mujoco"`` (the physics engine) or ``"model"`` (the analytic model).
        disturbance: apply the course disturbance (seeded by ``seed``).
        mismatch: a :class:`Mismatch`, a dict or ``["k=v", ...]``; changes the plant only.
        seed: seeds the kicks and the measurement noise.
        duration: simulated time [s]; default the scenario's ``steps``.
        record: path of a Rerun ``.rrd`` file written while the run goes.
        view: also stream the run live to a Rerun viewer (where a display exists).
        progress: show a progress bar.
        substeps_log: keep the state at every physics step (default: the scenario's choice).
        physics_dt: MuJoCo timestep [s] (default :data:`quadsim.plant.PHYSICS_DT`).
        physics_integrator: MuJoCo's integrator (default ``"rk4"``;
            :attr:`quadsim.plant.MujocoPlant.INTEGRATORS`).
    """
    from .plant import make_plant
    from .scenarios import scenario as _get

    sc = _get(scenario) if isinstance(scenario, str) else scenario
    p = sc.params
    mm = Mismatch.coerce(mismatch)
    steps = sc.steps if duration is None else int(round(duration / p.dt))
    if steps < 0:
        raise ValueError(f"duration must be >= 0, got {duration}")
    if substeps_log is None:
        substeps_log = sc.substeps_log
    kw = {"substeps_log": substeps_log}
    if physics_dt is not None:
        kw["physics_dt"] = physics_dt
    if physics_integrator is not None:
        kw["integrator"] = physics_integrator
    pl = make_plant(plant, p, mm, **kw)
    ctrl = sc.controller() if controller is None else controller
    nx, nu = p.nx, p.nu
    kidx = kick_indices(p.kind)
    dist = CourseDisturbance(p.dt, steps, kidx, seed=seed) if disturbance else None
    noise_rng = np.random.default_rng([seed, 0x0015E])

    states = np.full((steps + 1, nx), np.nan)
    measured = np.full((steps, nx), np.nan)
    controls = np.full((steps, nu), np.nan)
    applied = np.full((steps, nu), np.nan)
    clipped = np.zeros((steps, nu), dtype=bool)
    kick_steps: list[int] = []
    kick_values: list[np.ndarray] = []
    solver: dict[str, np.ndarray] = {}
    queue: list[np.ndarray] = []

    states[0] = pl.reset(sc.x0)
    recorder = None
    if record is not None:
        from .recording import Recorder

        recorder = Recorder(record, sc, plant=plant, view=view)
    bar = None
    if progress:
        from .progress import progress_bar

        bar = progress_bar(total=steps, desc=f"{sc.name} [{plant}]")
    status, error, failed = "ok", "", -1
    k = 0
    traj = None
    wall0 = _time.perf_counter()

    def build(n: int) -> Trajectory:
        return Trajectory(
            scenario=sc.name, plant=plant, dt=p.dt, times=np.arange(n + 1) * p.dt,
            states=states[: n + 1].copy(), measured=measured[:n].copy(), controls=controls[:n].copy(),
            applied=applied[:n].copy(), clipped=clipped[:n].copy(),
            reference=None if sc.reference is None else np.asarray(sc.reference),
            kick_steps=np.array(kick_steps, dtype=int),
            kick_values=np.array(kick_values).reshape(len(kick_values), len(kidx)),
            kick_indices=kidx,
            fine=np.array(pl.fine_log) if pl.fine_log else None,
            solver={key: v[:n].copy() for key, v in solver.items()},
            waypoints=sc.waypoints, mismatch=mm.as_dict(), params=p.as_dict(), kind=p.kind,
            seed=int(seed), disturbance=bool(disturbance), status=status, error=error,
            failed_step=failed,
            meta={"wall_time_s": _time.perf_counter() - wall0, "mismatch_str": str(mm),
                  "physics_integrator": getattr(pl, "integrator", None)},
        )

    try:
        for k in range(steps):
            z = states[k]
            zm = z + noise_rng.normal(0.0, mm.noise, nx) if mm.noise > 0 else z.copy()
            measured[k] = zm
            u = _check_command(ctrl(zm.copy(), k), nu, k)
            controls[k] = u
            info = getattr(ctrl, "info", None)
            if info:
                for key, val in info.items():
                    if isinstance(val, (int, float, np.floating, np.integer, bool)):
                        if key not in solver:
                            solver[key] = np.full(steps, np.nan)
                        solver[key][k] = float(val)
            if mm.delay:
                queue.append(u)
                u = queue.pop(0) if len(queue) > mm.delay else queue[0]
            uc = np.clip(u, pl.lo, pl.hi)
            clipped[k] = uc != u
            applied[k] = uc
            znext = pl.step(uc)
            if dist is not None:
                kick = dist.kick(k)
                if kick is not None:
                    if recorder is not None:
                        recorder.log_kick(k, znext, kick, kidx)
                    pl.add_to_state(kidx, kick)
                    znext = pl.state()
                    kick_steps.append(k)
                    kick_values.append(kick)
            states[k + 1] = znext
            if recorder is not None:
                recorder.log_step(k, states[k], controls[k], uc, bool(kick_steps) and kick_steps[-1] == k,
                                  controller=ctrl)
            if bar is not None:
                bar.update(1)
            if not np.all(np.isfinite(znext)):
                raise SimulationError(f"plant state became non-finite at step {k}: {znext.tolist()}")
    except SimulationError as exc:
        status, error, failed = "failed", str(exc), k
        traj = build(k)
        exc.trajectory = traj
        raise
    except Exception as exc:
        status, error, failed = "failed", f"{type(exc).__name__} at step {k}: {exc}", k
        traj = build(k)
        raise SimulationError(error, traj) from exc
    else:
        traj = build(steps)
    finally:
        if bar is not None:
            bar.close()
        if recorder is not None and traj is not None:
            recorder.finish(traj)
        elif recorder is not None:
            recorder.finish()
    return traj
