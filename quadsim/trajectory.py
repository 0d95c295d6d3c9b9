"""The result of a closed-loop run, saved to and loaded from ``.npz`` losslessly."""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = ["Trajectory"]

_ARRAYS = ("times", "states", "measured", "controls", "applied", "clipped", "reference",
           "kick_steps", "kick_values", "fine")


@dataclass
class Trajectory:
    """A closed-loop run.

    Attributes:
        scenario: scenario name.
        plant: ``"mujoco"`` or ``"model"``.
        dt: control period [s].
        times: ``[K + 1]`` times of the states [s].
        states: ``[K + 1, nx]`` true plant states (``states[0]`` is ``x0``).
        measured: ``[K, nx]`` states the controller was given (noise included).
        controls: ``[K, nu]`` commanded thrusts [N].
        applied: ``[K, nu]`` thrusts sent to the rotors after delay and clipping [N]
            (the plant's thrust gain and motor lag then act on these).
        clipped: ``[K, nu]`` bool, where the command was outside [u_min, u_max].
        reference: ``[steps + 1, nx]`` desired states or None.
        kick_steps: ``[E]`` the step after which each disturbance kick was added.
        kick_values: ``[E, len(kick_indices)]`` the kicks.
        kick_indices: state indices the kicks act on.
        fine: ``[M, 1 + nx + nsensor]`` optional per-physics-step log ``[t, state, sensors]``.
        solver: per-step controller statistics, name -> ``[K]`` (NaN where absent).
        waypoints: ``[(time, desired state), ...]`` or None.
        mismatch: the plant's mismatch (``Mismatch.as_dict()``).
        params: the model's parameters.
        kind: drone kind (``"planar"`` or ``"chardonnay"``).
        seed: the run's seed.
        disturbance: whether the course disturbance was on.
        status: ``"ok"`` or ``"failed"``; ``error`` says why and ``failed_step`` where.
        meta: free-form JSON-serializable extras.
    """

    scenario: str
    plant: str
    dt: float
    times: np.ndarray
    states: np.ndarray
    measured: np.ndarray
    controls: np.ndarray
    applied: np.ndarray
    clipped: np.ndarray
    reference: np.ndarray | None = None
    kick_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    kick_values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    kick_indices: tuple = ()
    fine: np.ndarray | None = None
    solver: dict = field(default_factory=dict)
    waypoints: list | None = None
    mismatch: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    kind: str = "planar"
    seed: int = 0
    disturbance: bool = False
    status: str = "ok"
    error: str = ""
    failed_step: int = -1
    meta: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.controls)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def kick_times(self) -> np.ndarray:
        return (np.asarray(self.kick_steps) + 1) * self.dt

    def save(self, path) -> Path:
        """Write every field to ``path`` (``.npz``); :meth:`load` restores it exactly."""
        path = Path(path)
        arrays = {}
        for name in _ARRAYS:
            value = getattr(self, name)
            if value is not None:
                arrays[name] = np.asarray(value)
        for key, value in self.solver.items():
            arrays[f"solver/{key}"] = np.asarray(value)
        meta = {f.name: getattr(self, f.name) for f in fields(self)
                if f.name not in _ARRAYS and f.name != "solver"}
        meta["kick_indices"] = list(self.kick_indices)
        if self.waypoints is not None:
            meta["waypoints"] = [[float(t), np.asarray(s, float).tolist()] for t, s in self.waypoints]
        arrays["_meta"] = np.array(json.dumps(meta))
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path) -> "Trajectory":
        with np.load(Path(path), allow_pickle=False) as z:
            meta = json.loads(str(z["_meta"]))
            kw = {name: z[name] for name in _ARRAYS if name in z.files}
            kw["solver"] = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith("solver/")}
        meta["kick_indices"] = tuple(meta.get("kick_indices", ()))
        if meta.get("waypoints") is not None:
            meta["waypoints"] = [(t, np.asarray(s)) for t, s in meta["waypoints"]]
        kw.update(meta)
        kw.setdefault("reference", None)
        kw.setdefault("fine", None)
        return cls(**kw)

    def summary(self) -> dict:
        """Key metrics as a flat JSON-friendly dict (see :mod:`quadsim.metrics`)."""
        from .metrics import summarize

        return summarize(self)
