"""Plants: the MuJoCo physics engine, or the analytic discrete model itself.

Both plants hold each control for one controller period ``dt`` (zero-order
hold) and expose the same small interface: ``reset(x0)``, ``step(u) -> x``,
``state()``, ``add_to_state(indices, values)``.

MuJoCo integration: RK4 at a 1 ms physics step.  The rigid-body dynamics are
smooth between control updates (the control is piecewise constant and the
control period is a whole number of physics steps), so RK4 converges at fourth
order: at 1 ms it agrees with an exact integration to about 1e-13 over 2 s,
and halving the step changes a 10 s flight by far less than 1e-4 m
(``tests/test_plant.py`` checks that bound).  Explicit Euler at 1 ms would
drift 3e-3 m in 2 s, a discretization error as large as the effects we study.

A :class:`~quadsim.mismatch.Mismatch` is applied here and only here: the
compiled MuJoCo model (through ``mujoco.MjSpec``, never by writing
``model.body_mass`` after compiling, which MuJoCo half-applies) or the
analytic plant's parameter copy.  Motor lag is MuJoCo's first-order
``filter`` actuator dynamics, integrated by RK4 with the rest of the state
(``filterexact`` under RK4 behaves as a lag of tau + h/2, so it is not used).
"""

from __future__ import annotations

import importlib
import os

import numpy as np

from .assets import model_path
from .mismatch import Mismatch

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

__all__ = ["MujocoPlant", "ModelPlant", "make_plant", "PHYSICS_DT", "ModelFileError",
           "register_mujoco_system"]

PHYSICS_DT = 0.001


class ModelFileError(RuntimeError):
    """A model file is missing or malformed; the message names the file and MuJoCo's error."""


def load_spec(filename: str) -> "mujoco.MjSpec":
    path = model_path(filename)
    try:
        return mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with the parser's message
        raise ModelFileError(f"cannot load model {path}: {exc}") from exc


def configure_thrusters(spec, names, p, mm: Mismatch) -> None:
    """Thrust range from the parameters; thrust gain and motor lag from the mismatch.

    The lag is MuJoCo's first-order ``filter`` dynamics (``act' = (ctrl - act) / tau``),
    integrated by RK4 with the rest of the state; ``filterexact`` is not used
    because under RK4 it behaves as a lag of ``tau + h/2``.
    """
    for name in names:
        act = spec.actuator(name)
        act.ctrlrange = [p.u_min, p.u_max]
        act.gear = [0, 0, mm.thrust_gain, 0, 0, 0]
        if mm.motor_lag > 0:
            act.dyntype = mujoco.mjtDyn.mjDYN_FILTER
            act.dynprm[0] = mm.motor_lag


MUJOCO_INTEGRATORS = ("rk4", "euler", "implicit", "implicitfast")


def set_physics_options(spec, physics_dt: float, integrator: str = "rk4") -> None:
    """The MuJoCo timestep and integrator of a plant's spec (``integrator`` in :data:`MUJOCO_INTEGRATORS`)."""
    if integrator not in MUJOCO_INTEGRATORS:
        raise ValueError(f"unknown MuJoCo integrator {integrator!r}; valid: {', '.join(MUJOCO_INTEGRATORS)}")
    spec.option.timestep = physics_dt
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")


class PlanarMujoco:
    """Maps the planar quadrotor's state onto ``models/planar_quadrotor.xml``."""

    filename = "planar_quadrotor.xml"
    nx, nu = 6, 2

    def build(self, p, mm: Mismatch, physics_dt: float, spec=None, integrator: str = "rk4") -> "mujoco.MjSpec":
        spec = load_spec(self.filename) if spec is None else spec
        set_physics_options(spec, physics_dt, integrator)
        spec.option.gravity = [0.0, 0.0, -p.gravity]
        body = spec.body("quad")
        body.mass = p.mass * mm.mass
        inertia = p.inertia * mm.inertia
        body.inertia = [inertia, inertia, inertia]
        arm = p.arm * mm.arm
        spec.site("thrust1").pos = [arm, 0.0, 0.0]
        spec.site("thrust2").pos = [-arm, 0.0, 0.0]
        for name in ("rotor1", "rotor2"):
            g = spec.geom(name)
            g.pos = [np.sign(g.pos[0]) * arm, 0.0, g.pos[2]]
        configure_thrusters(spec, ("u1", "u2"), p, mm)
        hover = spec.key("hover")
        hover.ctrl = [p.mass * p.gravity / 2.0] * 2
        return spec

    kick_dofs = (0, 1, 2)  # vx, vy, omega as qvel indices

    @staticmethod
    def state(data) -> np.ndarray:
        q, v = data.qpos, data.qvel
        return np.array([q[0], v[0], q[1], v[1], q[2], v[2]])

    @staticmethod
    def set_state(data, z) -> None:
        data.qpos[:] = (z[0], z[2], z[4])
        data.qvel[:] = (z[1], z[3], z[5])

    # state index -> (qpos or qvel, index), used to add disturbances to the state
    state_map = {0: ("qpos", 0), 1: ("qvel", 0), 2: ("qpos", 1), 3: ("qvel", 1),
                 4: ("qpos", 2), 5: ("qvel", 2)}

    def before_substep(self, model, data) -> None:
        """Hook for forces that act at every physics step (none for the planar drone)."""


_MUJOCO_SYSTEMS = {"planar": PlanarMujoco}
_ANALYTIC_MODULES = {"planar": "quadsim.planar", "chardonnay": "quadsim.chardonnay"}


def register_mujoco_system(kind: str, cls) -> None:
    """Register the MuJoCo adapter of a drone kind (``params.kind``)."""
    _MUJOCO_SYSTEMS[kind] = cls


def _mujoco_system(kind: str):
    if kind not in _MUJOCO_SYSTEMS and kind == "chardonnay":
        importlib.import_module("quadsim.chardonnay_plant")  # registers itself
    try:
        return _MUJOCO_SYSTEMS[kind]()
    except KeyError:
        raise ValueError(f"no MuJoCo plant for drone kind {kind!r}") from None


class MujocoPlant:
    """The physics engine as a plant, with zero-order hold over each control period.

    Args:
        params: the model's parameter dataclass (its ``kind`` picks the MJCF).
        mismatch: plant-side deviations (applied to the compiled model).
        physics_dt: MuJoCo timestep in [s]; ``params.dt`` must be a whole multiple.
        substeps_log: also keep the state after every physics step (for measures
            such as the Chardonnay's spill rule that must see every physics step).
        integrator: MuJoCo's integrator, ``"rk4"`` (the default: matches the analytic
            RK4 model to 1e-9) or ``"euler"``, ``"implicit"``, ``"implicitfast"`` (to
            check a controller against a plant integrated the way a default MJCF is).
    """

    name = "mujoco"
    INTEGRATORS = MUJOCO_INTEGRATORS

    def __init__(self, params, mismatch=None, *, physics_dt: float = PHYSICS_DT,
                 substeps_log: bool = False, integrator: str = "rk4"):
        self.params = params
        self.mismatch = Mismatch.coerce(mismatch)
        self.system = _mujoco_system(params.kind)
        ratio = params.dt / physics_dt
        self.nsub = int(round(ratio))
        if self.nsub < 1 or abs(ratio - self.nsub) > 1e-9:
            raise ValueError(f"control period {params.dt} s is not a whole multiple of the "
                             f"physics step {physics_dt} s")
        self.physics_dt = physics_dt
        self.spec = self.system.build(params, self.mismatch, physics_dt, integrator=integrator)
        self.integrator = integrator
        try:
            self.model = self.spec.compile()
        except Exception as exc:
            raise ModelFileError(f"cannot compile model {self.system.filename}: {exc}") from exc
        self.data = mujoco.MjData(self.model)
        self.substeps_log = substeps_log
        self.fine_log: list[np.ndarray] = []
        self.lo = np.full(self.model.nu, params.u_min)
        self.hi = np.full(self.model.nu, params.u_max)
        self._hook = self.system.before_substep
        self._needs_hook = type(self.system).before_substep is not PlanarMujoco.before_substep

    def reset(self, x0) -> np.ndarray:
        mujoco.mj_resetData(self.model, self.data)
        self.system.set_state(self.data, np.asarray(x0, float))
        mujoco.mj_forward(self.model, self.data)
        self._started = False
        self.fine_log = []
        if self.substeps_log:
            self.fine_log.append(self.fine_sample())
        return self.state()

    def state(self) -> np.ndarray:
        return self.system.state(self.data)

    def fine_sample(self) -> np.ndarray:
        """``[t, state..., sensordata...]`` at the current physics step."""
        return np.concatenate(([self.data.time], self.state(), self.data.sensordata))

    def add_to_state(self, indices, values) -> None:
        for i, v in zip(indices, values):
            field, j = self.system.state_map[i]
            getattr(self.data, field)[j] += v
        mujoco.mj_forward(self.model, self.data)

    def step(self, u) -> np.ndarray:
        """Hold the (already clipped) thrusts ``u`` for one control period."""
        d = self.data
        if not self._started and self.model.na:
            d.act[:] = u  # motors spin at the first command when the run starts
        self._started = True
        d.ctrl[:] = u
        if self._needs_hook or self.substeps_log:
            for _ in range(self.nsub):
                self._hook(self.model, d)
                mujoco.mj_step(self.model, d)
                if self.substeps_log:
                    mujoco.mj_forward(self.model, d)  # refresh sensors for the new state
                    self.fine_log.append(self.fine_sample())
        else:
            mujoco.mj_step(self.model, d, nstep=self.nsub)
        return self.state()

    def applied_thrust(self) -> np.ndarray:
        """Rotor forces acting now (after thrust gain and motor lag) in [N].

        Read from the actuator state (``act``, the filtered command) rather than
        ``actuator_force``, which MuJoCo leaves at its value of the last
        integrator stage.
        """
        gain = self.model.actuator_gear[:, 2]
        src = self.data.act if self.model.na else self.data.ctrl
        return gain * np.array(src)


class ModelPlant:
    """The analytic discrete model as a plant (explicit Euler, as the controllers assume).

    Mismatch is applied to a copy of the parameters; motor lag is a first-order
    filter on the thrust, discretized exactly at the control rate.
    """

    name = "model"

    def __init__(self, params, mismatch=None, *, method: str = "euler"):
        self.params = params
        self.mismatch = Mismatch.coerce(mismatch)
        self.module = importlib.import_module(_ANALYTIC_MODULES[params.kind])
        self.method = method
        self.lo = np.full(params.nu, params.u_min)
        self.hi = np.full(params.nu, params.u_max)
        self.fine_log: list[np.ndarray] = []

    def reset(self, x0) -> np.ndarray:
        self.z = np.array(x0, dtype=float)
        self.act = None
        return self.state()

    def state(self) -> np.ndarray:
        return self.z.copy()

    def add_to_state(self, indices, values) -> None:
        for i, v in zip(indices, values):
            self.z[i] += v

    def step(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        mm = self.mismatch
        if mm.motor_lag > 0:
            if self.act is None:
                self.act = u.copy()
            a = 1.0 - np.exp(-self.params.dt / mm.motor_lag)
            u_eff = self.act  # thrust during this step is the filter state at its start
            self.act = self.act + a * (u - self.act)
        else:
            u_eff = u
        self.z = self.module.model_plant_step(self.z, u_eff * mm.thrust_gain, self.params, mm,
                                              method=self.method)
        return self.state()

    def applied_thrust(self) -> np.ndarray:
        return np.zeros(self.params.nu) if self.act is None else self.act * self.mismatch.thrust_gain


def make_plant(kind: str, params, mismatch=None, **kwargs):
    """``kind``: ``"mujoco"`` or ``"model"``."""
    if kind == "mujoco":
        return MujocoPlant(params, mismatch, **kwargs)
    if kind == "model":
        kwargs.pop("substeps_log", None)
        kwargs.pop("physics_dt", None)
        if kwargs.pop("integrator", "rk4") != "rk4":
            raise ValueError("integrator applies to the MuJoCo plant only")
        return ModelPlant(params, mismatch, **kwargs)
    raise ValueError(f"unknown plant {kind!r}; valid: 'mujoco', 'model'")
