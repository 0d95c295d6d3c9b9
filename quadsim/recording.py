"""Headless Rerun recordings (``.rrd``) of closed-loop runs.

What a recording holds (entity paths):

- ``world/drone``: the body pose over time (``Transform3D``), with the body and
  rotors as boxes and ``world/drone/thrust`` the rotor thrust arrows;
- ``world/reference`` and ``world/waypoints`` (static), ``world/path`` (the
  travelled path, growing as the run goes), ``world/plan`` (a predictive
  controller's planned horizon, when the controller exposes ``ctrl.plan``);
- ``world/kicks`` arrows and ``events`` text entries at each disturbance kick;
- ``states/<name>`` and ``controls/<name>`` (and ``applied/<name>``) scalars.

The 2D drones fly in the x-z plane of the 3D view (course y, or -d for the
Chardonnay, is drawn up).  Time lines: ``step`` (sequence) and ``sim_time``.

Per-step data is buffered and sent in columns every ``flush_every`` steps
(``send_columns`` costs about 5 us a step against 1-2 ms for per-step
``log`` calls), so the file grows as the run goes.  ``finish`` flushes and
disconnects in every case, so a failed run still leaves a readable file with
everything simulated so far.
"""

from __future__ import annotations

import importlib
import uuid
from pathlib import Path

import numpy as np

__all__ = ["Recorder", "record", "register_drawer", "PlanarDrawer"]


def _rotation_y(theta) -> np.ndarray:
    """Quaternions (x, y, z, w) of a rotation by ``theta`` about -y (the hinge axis)."""
    theta = np.asarray(theta, float)
    h = 0.5 * theta
    q = np.zeros(theta.shape + (4,))
    q[..., 1] = -np.sin(h)
    q[..., 3] = np.cos(h)
    return q


class PlanarDrawer:
    """Geometry of the planar quadrotor for Rerun."""

    state_names = ("x", "vx", "y", "vy", "theta", "omega")
    control_names = ("u1", "u2")
    angle_index = 4

    def __init__(self, params):
        self.p = params
        self.thrust_scale = 0.05  # [m per N] for the arrows

    def points(self, states) -> np.ndarray:
        s = np.asarray(states)
        return np.stack([s[..., 0], np.zeros(s.shape[:-1]), s[..., 2]], axis=-1)

    def angles(self, states) -> np.ndarray:
        return np.asarray(states)[..., self.angle_index]

    def static(self, rr, rec) -> None:
        r = self.p.arm
        rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[r, 0.03, 0.02]], colors=[[60, 60, 70]]),
                static=True)
        rec.log("world/drone/rotors", rr.Boxes3D(centers=[[r, 0, 0.03], [-r, 0, 0.03]],
                                                 half_sizes=[[0.06, 0.06, 0.005]] * 2,
                                                 colors=[[210, 80, 50], [50, 120, 210]],
                                                 labels=["u1", "u2"]), static=True)

    def thrust_arrows(self, u) -> tuple[np.ndarray, np.ndarray]:
        """Origins ``[2, 3]`` and vectors ``[2, 3]`` of the thrust arrows in the body frame."""
        r = self.p.arm
        origins = np.array([[r, 0, 0.04], [-r, 0, 0.04]])
        vectors = np.zeros((2, 3))
        vectors[:, 2] = np.asarray(u) * self.thrust_scale
        return origins, vectors

    def kick_vector(self, dz) -> np.ndarray:
        """A state increment's velocity part as a 3D vector [m/s]."""
        return np.array([dz[1], 0.0, dz[3]])

    def extra_columns(self, rr, rec, steps, times, states, controls) -> None:
        """Kind-specific extra time series (none for the planar drone)."""


_DRAWERS = {"planar": PlanarDrawer}
_DRAWER_MODULES = {"chardonnay": "quadsim.recording_chardonnay"}


def register_drawer(kind: str, cls) -> None:
    """Register the Rerun geometry of a drone kind (see :class:`PlanarDrawer`)."""
    _DRAWERS[kind] = cls


def _drawer(params):
    if params.kind not in _DRAWERS and params.kind in _DRAWER_MODULES:
        try:
            importlib.import_module(_DRAWER_MODULES[params.kind])
        except ModuleNotFoundError:
            pass
    cls = _DRAWERS.get(params.kind, PlanarDrawer)
    return cls(params)


def blueprint(drawer):
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="flight"),
                rrb.TextLogView(origin="events", name="events"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="states", name="states"),
                rrb.TimeSeriesView(origin="/", contents=["+ /controls/**", "+ /applied/**"],
                                   name="thrusts [N]: commanded and applied"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class Recorder:
    """Streams a run to ``path`` (``.rrd``) as it goes.

    Args:
        path: output file; its folder must exist and be writable.
        scenario: the :class:`~quadsim.scenario.Scenario` being run.
        plant: plant name, for the recording's name.
        flush_every: steps buffered between column sends.
    """

    def __init__(self, path, scenario, *, plant: str = "mujoco", flush_every: int = 50,
                 view: bool = False):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        check_writable(self.path)
        self.sc = scenario
        self.p = scenario.params
        self.drawer = _drawer(self.p)
        self.flush_every = flush_every
        self.rec = rr.RecordingStream(f"quadsim_{scenario.name}", recording_id=str(uuid.uuid4()))
        bp = blueprint(self.drawer)
        if view and _has_display():
            # live viewer and the file at once
            self.rec.spawn(connect=False)
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(self.path)))
            self.rec.send_blueprint(bp)
        else:
            if view:
                import sys

                print("quadsim: no display found; recording to file only", file=sys.stderr)
            self.rec.save(str(self.path), default_blueprint=bp)
        self._rows: list[tuple] = []
        self._path_points: list[np.ndarray] = []
        self._finished = False
        self._log_static()

    def _log_static(self) -> None:
        rr, rec, d = self.rr, self.rec, self.drawer
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        d.static(rr, rec)
        ref = self.sc.reference
        if ref is not None:
            rec.log("world/reference", rr.LineStrips3D([d.points(ref)], colors=[[120, 120, 120]],
                                                      radii=0.008), static=True)
        if self.sc.waypoints:
            pts = d.points(np.array([w for _, w in self.sc.waypoints]))
            rec.log("world/waypoints", rr.Points3D(pts, radii=0.05, colors=[[240, 180, 0]],
                                                   labels=[f"t={t:g} s" for t, _ in self.sc.waypoints]),
                    static=True)
        for i, name in enumerate(d.state_names):
            rec.log(f"states/{name}", rr.SeriesLines(names=name), static=True)
        for name in d.control_names:
            rec.log(f"controls/{name}", rr.SeriesLines(names=f"{name} commanded"), static=True)
            rec.log(f"applied/{name}", rr.SeriesLines(names=f"{name} applied"), static=True)

    def log_step(self, i: int, z, u_cmd, u_applied, kicked: bool, *, controller=None,
                 z_next=None) -> None:
        """Buffer step ``i`` (state ``z`` at its start, commands) and stream every ``flush_every`` steps."""
        self._rows.append((i, np.array(z, float), np.array(u_cmd, float), np.array(u_applied, float)))
        self._path_points.append(self.drawer.points(z))
        rr, rec = self.rr, self.rec
        plan = _planned_states(controller, self.p.nx)
        if plan is not None or kicked:
            rec.set_time("step", sequence=i + 1)
            rec.set_time("sim_time", duration=(i + 1) * self.p.dt)
        if plan is not None:
            rec.log("world/plan", rr.LineStrips3D([self.drawer.points(plan)], colors=[[40, 200, 90]],
                                                  radii=0.01))
        if len(self._rows) >= self.flush_every:
            self.flush()

    def log_kick(self, i: int, z_before, kick, indices) -> None:
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=i + 1)
        rec.set_time("sim_time", duration=(i + 1) * self.p.dt)
        names = [self.drawer.state_names[j] for j in indices]
        rec.log("events", rr.TextLog("kick " + ", ".join(f"d{n}={v:+.3f}" for n, v in zip(names, kick)),
                                     level="WARN"))
        dv = np.zeros(self.p.nx)
        dv[list(indices)] = kick
        # the velocity kick drawn as an arrow at the drone, in the plane of flight
        rec.log("world/kicks", rr.Arrows3D(origins=[self.drawer.points(z_before)],
                                           vectors=[0.5 * self.drawer.kick_vector(dv)],
                                           colors=[[230, 40, 40]], labels=["kick"]))

    def flush(self) -> None:
        if not self._rows:
            return
        rr, rec, d = self.rr, self.rec, self.drawer
        steps = np.array([r[0] for r in self._rows])
        zs = np.array([r[1] for r in self._rows])
        us = np.array([r[2] for r in self._rows])
        ua = np.array([r[3] for r in self._rows])
        idx = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=steps * self.p.dt)]
        for j, name in enumerate(d.state_names):
            rec.send_columns(f"states/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=zs[:, j]))
        for j, name in enumerate(d.control_names):
            rec.send_columns(f"controls/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=us[:, j]))
            rec.send_columns(f"applied/{name}", indexes=idx, columns=rr.Scalars.columns(scalars=ua[:, j]))
        pts = d.points(zs)
        rec.send_columns("world/drone", indexes=idx,
                         columns=rr.Transform3D.columns(translation=pts, quaternion=_rotation_y(d.angles(zs))))
        origins, vectors = zip(*(d.thrust_arrows(u) for u in ua))
        n_arrows = len(origins[0])
        rec.send_columns("world/drone/thrust", indexes=idx,
                         columns=rr.Arrows3D.columns(origins=np.concatenate(origins),
                                                     vectors=np.concatenate(vectors)).partition(
                             [n_arrows] * len(steps)))
        d.extra_columns(rr, rec, steps, steps * self.p.dt, zs, ua)
        # travelled path so far, one polyline per flush
        rec.set_time("step", sequence=int(steps[-1]))
        rec.set_time("sim_time", duration=float(steps[-1]) * self.p.dt)
        rec.log("world/path", rr.LineStrips3D([np.array(self._path_points)], colors=[[30, 110, 240]],
                                              radii=0.01))
        self._rows = []

    def finish(self, traj=None) -> Path:
        """Flush, log the final state and the events, write the footer. Safe to call twice."""
        if self._finished:
            return self.path
        try:
            if traj is not None and len(traj.states):
                n = len(traj.states) - 1
                # the final state has no control of its own: log it with the last command
                if traj.steps:
                    self._rows.append((n, traj.states[n], traj.controls[-1], traj.applied[-1]))
                    self._path_points.append(self.drawer.points(traj.states[n]))
                self.flush()
                if not traj.ok:
                    self.rec.set_time("step", sequence=n)
                    self.rec.log("events", self.rr.TextLog(f"run failed: {traj.error}", level="ERROR"))
            else:
                self.flush()
        finally:
            self._finished = True
            self.rec.flush()
            self.rec.disconnect()
        return self.path


def _planned_states(controller, nx: int):
    """The controller's planned horizon ``ctrl.plan`` as ``[M, nx]`` states, or None.

    Anything else a controller calls ``plan`` (a result object, gains) is ignored:
    the recording must never stop a run.
    """
    plan = getattr(controller, "plan", None) if controller is not None else None
    if plan is None:
        return None
    plan = getattr(plan, "states", plan)
    try:
        arr = np.asarray(plan, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.ndim != 2 or arr.shape[1] != nx or len(arr) < 2 or not np.all(np.isfinite(arr)):
        return None
    return arr


def _has_display() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def check_writable(path) -> None:
    """Raise ``OSError`` now (before a run) if ``path`` cannot be written."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OSError(f"cannot write {path}: folder {parent} does not exist")
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise OSError(f"cannot write {path}: {exc.strerror or exc}") from None


def record(traj, path, scenario=None) -> Path:
    """Write a finished :class:`~quadsim.trajectory.Trajectory` to a ``.rrd`` file."""
    from .scenarios import scenario as get_scenario

    sc = scenario if scenario is not None else get_scenario(traj.scenario)
    return replay(Recorder(path, sc, plant=traj.plant), traj)


def replay(rec: Recorder, traj) -> Path:
    """Log every step and kick of a finished ``traj`` into ``rec`` and close it."""
    kicks = dict(zip((int(s) for s in traj.kick_steps), traj.kick_values))
    for i in range(traj.steps):
        rec.log_step(i, traj.states[i], traj.controls[i], traj.applied[i], i in kicks)
        if i in kicks:
            rec.log_kick(i, traj.states[i + 1] - _kick_delta(traj, kicks[i]), kicks[i], traj.kick_indices)
    return rec.finish(traj)


def _kick_delta(traj, kick) -> np.ndarray:
    dz = np.zeros(traj.states.shape[1])
    dz[list(traj.kick_indices)] = kick
    return dz
