"""Deliberate differences between a plant and the model its controller was designed on.

A :class:`Mismatch` changes the plant only, never the model.  Factors multiply
the model's value (``mass=1.2`` is a plant 20 % heavier than the model);
``motor_lag`` is a first-order time constant in [s]; ``delay`` a whole number
of control steps; ``noise`` the standard deviation of Gaussian noise added to
every measured state component (in the state's own units).  ``cup_mass`` and
``wind_n``/``wind_d`` [m/s] apply to the Flying Chardonnay only.
``slosh_zeta`` (Chardonnay, MuJoCo plant only; default ``None`` = off) adds
the liquid's first slosh mode to the plant as a damped pendulum with that
damping ratio (:mod:`quadsim.chardonnay_plant`); while it is ``None`` it is
left out of :meth:`Mismatch.as_dict`, so saved runs and sweep keys are
unchanged.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

__all__ = ["Mismatch"]


@dataclass(frozen=True)
class Mismatch:
    """Plant-side deviations from the model (all defaults: none)."""

    mass: float = 1.0
    inertia: float = 1.0
    arm: float = 1.0
    thrust_gain: float = 1.0
    motor_lag: float = 0.0
    delay: int = 0
    noise: float = 0.0
    cup_mass: float = 1.0
    wind_n: float = 0.0
    wind_d: float = 0.0
    slosh_zeta: float | None = None

    def __post_init__(self):
        for name in ("mass", "inertia", "arm", "thrust_gain", "cup_mass"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"Mismatch.{name} must be a finite factor > 0, got {v!r}")
        for name in ("motor_lag", "noise"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"Mismatch.{name} must be finite and >= 0, got {v!r}")
        for name in ("wind_n", "wind_d"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Mismatch.{name} must be finite, got {v!r}")
        z = self.slosh_zeta
        if z is not None and (isinstance(z, bool) or not isinstance(z, (int, float))
                              or not math.isfinite(z) or z < 0):
            raise ValueError(f"Mismatch.slosh_zeta must be None (off) or a damping ratio >= 0, got {z!r}")
        if isinstance(self.delay, bool) or not isinstance(self.delay, int) or self.delay < 0:
            raise ValueError(f"Mismatch.delay must be a whole number of steps >= 0, got {self.delay!r}")

    @classmethod
    def coerce(cls, value) -> "Mismatch":
        """Accept None, a Mismatch, a dict, or CLI strings ``["mass=1.2", ...]``."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, (list, tuple)):
            d = {}
            for item in value:
                key, sep, raw = str(item).partition("=")
                if not sep:
                    raise ValueError(f"mismatch must be written key=value, got {item!r}")
                d[key.strip()] = raw.strip()
            value = d
        if isinstance(value, dict):
            names = {f.name: f for f in fields(cls)}
            unknown = sorted(set(value) - set(names))
            if unknown:
                raise ValueError(f"unknown mismatch key(s) {unknown}; valid: {sorted(names)}")
            typed = {}
            for key, raw in value.items():
                if key == "slosh_zeta" and (raw is None or str(raw).strip().lower() in ("none", "off", "")):
                    typed[key] = None
                    continue
                try:
                    value_f = float(raw)
                except (TypeError, ValueError):
                    raise ValueError(f"mismatch {key}={raw!r} is not a number") from None
                if key == "delay":
                    if value_f != int(value_f):
                        raise ValueError(f"Mismatch.delay must be a whole number of steps, got {raw!r}")
                    value_f = int(value_f)
                typed[key] = value_f
            return cls(**typed)
        raise TypeError(f"cannot make a Mismatch from {type(value).__name__}")

    def as_dict(self) -> dict:
        d = asdict(self)
        if d["slosh_zeta"] is None:  # off: the dict (saved runs, sweep keys) is as before the field
            del d["slosh_zeta"]
        return d

    def changed(self) -> dict:
        """Only the entries that differ from 'no mismatch'."""
        base = Mismatch()
        return {k: v for k, v in self.as_dict().items() if getattr(base, k) != v}

    def __str__(self) -> str:
        ch = self.changed()
        return "none" if not ch else ", ".join(f"{k}={v:g}" for k, v in ch.items())
