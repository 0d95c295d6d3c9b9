"""Rerun geometry of the Flying Chardonnay, for :mod:`quadsim.recording`.

:mod:`quadsim.recording` imports this module for ``params.kind ==
"chardonnay"`` and uses :class:`ChardonnayDrawer` like its ``PlanarDrawer``:
the drone frame and rotors move with ``world/drone`` (position ``(rn, 0, -rd)``
in MuJoCo's z-up world, pitch ``theta``); this drawer adds, per step and in
columns,

- ``world/cup``: the rod and the cup's two walls and base, drawn in the world
  (tilt ``alpha = theta + gamma``);
- ``world/liquid``: the liquid's outline, its surface horizontal in the world,
  at the course rule's level (the lowest rim level reached so far);
- ``world/wind``: an arrow for the plant's wind (set ``drawer.wind``, e.g. by
  :func:`record_chardonnay`);
- ``spill/level_percent`` and ``spill/tilt`` scalars.
"""

from __future__ import annotations

import numpy as np

from .recording import PlanarDrawer, Recorder, register_drawer, replay
from .spill import CUP_HALF_WIDTH, CUP_HEIGHT, rim_level

__all__ = ["ChardonnayDrawer", "cup_outline", "liquid_outline", "record_chardonnay"]


def _to_world(rn, rd, alpha, local):
    """Cup-frame points ``[..., P, 2]`` (across, along the rod) to 3D world points."""
    s, c = np.sin(alpha)[..., None], np.cos(alpha)[..., None]
    a, b = local[..., 0], local[..., 1]
    # cup frame: +along = from the drone towards the cup, i.e. -(sin a, cos a) in (n, d)
    n = rn[..., None] + a * c - b * s
    d = rd[..., None] - a * s - b * c
    return np.stack([n, np.zeros_like(n), -d], -1)


def cup_outline(states, l: float) -> np.ndarray:
    """``[..., 6, 3]`` polyline: drone centre, cup base, the two walls' tops."""
    s = np.asarray(states, float)
    w, h = CUP_HALF_WIDTH * l, CUP_HEIGHT * l
    local = np.array([[0.0, 0.0], [0.0, l], [w, l], [w, l + h], [-w, l], [-w, l + h]])
    local = np.broadcast_to(local, s.shape[:-1] + local.shape)
    return _to_world(s[..., 6], s[..., 7], s[..., 2] + s[..., 4], local)


def liquid_outline(state, level: float, l: float) -> np.ndarray:
    """``[5, 3]`` closed outline of the liquid at mean height ``level`` [m] above the base.

    The surface is horizontal in the world: in the cup frame its height at the
    across-coordinate ``a`` is ``level - a tan(alpha)``, so the high side reaches
    ``level + (l/3) |tan alpha|`` -- the brim, under the course rule.
    """
    s = np.asarray(state, float)
    alpha = s[2] + s[4]
    w = CUP_HALF_WIDTH * l
    t = np.tan(np.clip(alpha, -1.5, 1.5))
    h_plus = float(np.clip(level - w * t, 0.0, CUP_HEIGHT * l))
    h_minus = float(np.clip(level + w * t, 0.0, CUP_HEIGHT * l))
    local = np.array([[-w, l], [w, l], [w, l + h_plus], [-w, l + h_minus], [-w, l]])
    return _to_world(np.array(s[6]), np.array(s[7]), np.array(alpha), local)


class ChardonnayDrawer(PlanarDrawer):
    """Geometry of the Chardonnay for Rerun (see the module docstring)."""

    state_names = ("vn", "vd", "theta", "theta_dot", "gamma", "gamma_dot", "rn", "rd")
    control_names = ("T1", "T2")
    angle_index = 2

    def __init__(self, params):
        self.p = params
        self.thrust_scale = 0.02  # [m per N]
        self.wind = (0.0, 0.0)
        self._level = CUP_HEIGHT * params.l

    def points(self, states) -> np.ndarray:
        s = np.asarray(states)
        return np.stack([s[..., 6], np.zeros(s.shape[:-1]), -s[..., 7]], axis=-1)

    def static(self, rr, rec) -> None:
        ld = self.p.ld
        rec.log("world/drone/body", rr.Boxes3D(half_sizes=[[ld, 0.1, 0.04]], colors=[[60, 60, 70]]),
                static=True)
        rec.log("world/drone/rotors", rr.Boxes3D(centers=[[-ld, 0, 0.06], [ld, 0, 0.06]],
                                                 half_sizes=[[0.25, 0.25, 0.02]] * 2,
                                                 colors=[[210, 80, 50], [50, 120, 210]],
                                                 labels=["T1", "T2"]), static=True)

    def thrust_arrows(self, u):
        ld = self.p.ld
        origins = np.array([[-ld, 0, 0.08], [ld, 0, 0.08]])
        vectors = np.zeros((2, 3))
        vectors[:, 2] = np.asarray(u) * self.thrust_scale
        return origins, vectors

    def kick_vector(self, dz) -> np.ndarray:
        return np.array([dz[0], 0.0, -dz[1]])

    def extra_columns(self, rr, rec, steps, times, states, controls) -> None:
        l = self.p.l
        alpha = states[:, 2] + states[:, 4]
        levels = np.empty(len(states))
        for k, a in enumerate(alpha):  # the level never recovers: carry it across flushes
            self._level = min(self._level, float(rim_level(a, l)))
            levels[k] = self._level
        idx = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=times)]
        cup = cup_outline(states, l)
        # one entity per part keeps the columns simple: rod, the two walls, the base
        for name, (i, j) in {"rod": (0, 1), "wall_a": (2, 3), "wall_b": (4, 5)}.items():
            rec.send_columns(f"world/cup/{name}", indexes=idx,
                             columns=rr.LineStrips3D.columns(strips=[[c[i], c[j]] for c in cup]))
        base = [[c[4], c[2]] for c in cup]
        rec.send_columns("world/cup/base", indexes=idx, columns=rr.LineStrips3D.columns(strips=base))
        liquid = [liquid_outline(s, lev, l) for s, lev in zip(states, levels)]
        rec.send_columns("world/liquid", indexes=idx, columns=rr.LineStrips3D.columns(strips=liquid))
        rec.send_columns("spill/level_percent", indexes=idx,
                         columns=rr.Scalars.columns(scalars=100 * levels / (CUP_HEIGHT * l)))
        rec.send_columns("spill/tilt", indexes=idx, columns=rr.Scalars.columns(scalars=alpha))
        wn, wd = self.wind
        if wn or wd:
            pts = self.points(states) + np.array([0.0, 0.0, 2.5 * l])
            vec = np.tile([0.5 * wn, 0.0, -0.5 * wd], (len(states), 1))
            rec.send_columns("world/wind", indexes=idx,
                             columns=rr.Arrows3D.columns(origins=pts, vectors=vec))


register_drawer("chardonnay", ChardonnayDrawer)


def record_chardonnay(traj, path, scenario=None):
    """:func:`quadsim.recording.record` with the run's wind drawn (``traj.mismatch``)."""
    from .scenarios import scenario as get_scenario

    sc = scenario if scenario is not None else get_scenario(traj.scenario)
    rec = Recorder(path, sc, plant=traj.plant)
    rec.drawer.wind = (float(traj.mismatch.get("wind_n", 0.0)), float(traj.mismatch.get("wind_d", 0.0)))
    rr = rec.rr
    for name, color in (("rod", [90, 90, 90]), ("wall_a", [120, 170, 220]), ("wall_b", [120, 170, 220]),
                        ("base", [120, 170, 220])):
        rec.rec.log(f"world/cup/{name}", rr.LineStrips3D.from_fields(colors=[color], radii=[0.02]), static=True)
    rec.rec.log("world/liquid", rr.LineStrips3D.from_fields(colors=[[200, 170, 40]], radii=[0.015]),
                static=True)
    return replay(rec, traj)
