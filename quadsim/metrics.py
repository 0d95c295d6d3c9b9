"""Metrics computed from a :class:`~quadsim.trajectory.Trajectory`."""

from __future__ import annotations

import numpy as np

__all__ = ["position_indices", "angle_index", "position_error", "tracking_rms", "tracking_max",
           "waypoint_errors", "saturation_count", "thrust_violation", "distance_after_kicks",
           "summarize"]

_POSITION = {"planar": (0, 2), "chardonnay": (6, 7)}
_ANGLE = {"planar": 4, "chardonnay": 2}


def position_indices(kind: str) -> tuple[int, int]:
    return _POSITION[kind]


def angle_index(kind: str) -> int:
    return _ANGLE[kind]


def position_error(traj, reference=None) -> np.ndarray:
    """``[K + 1]`` distance between the plant's position and the time-indexed reference."""
    ref = traj.reference if reference is None else reference
    if ref is None:
        raise ValueError(f"scenario {traj.scenario!r} has no reference")
    ix = list(position_indices(traj.kind))
    n = min(len(traj.states), len(ref))
    return np.linalg.norm(traj.states[:n, ix] - ref[:n, ix], axis=1)


def _window(traj, t_from: float):
    return traj.times[: len(position_error(traj))] >= t_from - 1e-9


def tracking_rms(traj, *, t_from: float = 0.0, component: str = "position") -> float:
    """RMS position error [m] (or angle error [rad] with ``component="angle"``) from ``t_from``."""
    if component == "position":
        e = position_error(traj)
    else:
        ia = angle_index(traj.kind)
        n = min(len(traj.states), len(traj.reference))
        e = traj.states[:n, ia] - traj.reference[:n, ia]
    w = traj.times[: len(e)] >= t_from - 1e-9
    return float(np.sqrt(np.mean(e[w] ** 2)))


def tracking_max(traj, *, t_from: float = 0.0) -> float:
    e = position_error(traj)
    w = traj.times[: len(e)] >= t_from - 1e-9
    return float(np.max(e[w]))


def waypoint_errors(traj) -> list[dict]:
    """Position [m] and angle [rad] error at each waypoint time (the nearest state)."""
    out = []
    ix = list(position_indices(traj.kind))
    ia = angle_index(traj.kind)
    for t, want in traj.waypoints or []:
        k = int(round(t / traj.dt))
        if k >= len(traj.states):
            out.append({"time": float(t), "position": float("nan"), "angle": float("nan")})
            continue
        z = traj.states[k]
        want = np.asarray(want, float)
        out.append({
            "time": float(t),
            "position": float(np.linalg.norm(z[ix] - want[ix])),
            "angle": float(abs(z[ia] - want[ia])),
            "state_error": (z - want).tolist(),
        })
    return out


def saturation_count(traj) -> int:
    """Number of (step, rotor) commands the plant clipped to [u_min, u_max]."""
    return int(np.count_nonzero(traj.clipped))


def thrust_violation(traj) -> float:
    """Largest excursion [N] of the *commanded* thrust outside [u_min, u_max] (0 if none)."""
    lo, hi = traj.params["u_min"], traj.params["u_max"]
    if traj.steps == 0:
        return 0.0
    return float(max(0.0, np.max(lo - traj.controls), np.max(traj.controls - hi)))


def distance_after_kicks(traj, delay: float = 0.9, target=None) -> np.ndarray:
    """``[E]`` distance [m] to ``target`` (default: the reference, else the start) ``delay`` s after each kick."""
    ix = list(position_indices(traj.kind))
    out = []
    for s in traj.kick_steps:
        k = int(s) + 1 + int(round(delay / traj.dt))
        if k >= len(traj.states):
            continue
        if target is not None:
            goal = np.asarray(target, float)
        elif traj.reference is not None and k < len(traj.reference):
            goal = traj.reference[k, ix]
        else:
            goal = traj.states[0, ix]
        out.append(float(np.linalg.norm(traj.states[k, ix] - goal)))
    return np.array(out)


def summarize(traj) -> dict:
    s = {
        "scenario": traj.scenario,
        "plant": traj.plant,
        "status": traj.status,
        "steps": traj.steps,
        "duration_s": float(traj.steps * traj.dt),
        "seed": traj.seed,
        "disturbance": bool(traj.disturbance),
        "mismatch": {k: v for k, v in traj.mismatch.items()} if traj.mismatch else {},
        "saturated_commands": saturation_count(traj),
        "thrust_violation_N": thrust_violation(traj),
    }
    ix = list(position_indices(traj.kind))
    s["final_position"] = traj.states[-1, ix].tolist()
    if traj.reference is not None and traj.steps:
        s["position_rms_m"] = tracking_rms(traj)
        s["position_max_m"] = tracking_max(traj)
    if traj.waypoints:
        s["waypoints"] = [{k: v for k, v in w.items() if k != "state_error"} for w in waypoint_errors(traj)]
    for key, vals in traj.solver.items():
        v = np.asarray(vals, float)
        v = v[np.isfinite(v)]
        if v.size and key.endswith("time"):
            s[f"{key}_median"] = float(np.median(v))
            s[f"{key}_p95"] = float(np.percentile(v, 95))
    if traj.error:
        s["error"] = traj.error
    return s
