"""MuJoCo adapter of the Flying Chardonnay: ``models/chardonnay.xml`` <-> the course state.

State ``x = [vn, vd, theta, theta_dot, gamma, gamma_dot, rn, rd]``; MuJoCo's
``qpos = [rn, rd, theta, gamma]`` (the ``rd`` slide points along -z, so its
coordinate is the course's "down" directly) and ``qvel`` likewise.

Plant-side mismatch, applied through ``mujoco.MjSpec`` before compiling:
``mass -> md``, ``inertia -> J``, ``arm -> ld``, ``cup_mass -> mc``,
``thrust_gain`` (actuator gear) and ``motor_lag`` (filterexact actuator
dynamics), as :class:`quadsim.plant.PlanarMujoco` does for the planar drone.

Drag ``-CD (v - w)``: joint damping ``CD`` on the slides is the ``-CD v`` part,
evaluated by MuJoCo at every physics step (and every RK4 stage); the wind part
``+CD w`` is a constant generalized force written into ``qfrc_applied``
before every physics step (:meth:`ChardonnayMujoco.before_substep`), so the
drag is exact at every physics step whatever the wind.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .mismatch import Mismatch
from .plant import PlanarMujoco, configure_thrusters, load_spec, register_mujoco_system

__all__ = ["ChardonnayMujoco", "CUP_ACCELEROMETER"]

# columns of sensordata (and of ``traj.fine`` after ``1 + nx``) holding the cup accelerometer
CUP_ACCELEROMETER = slice(0, 3)


class ChardonnayMujoco:
    """Maps the Chardonnay's state onto ``models/chardonnay.xml``."""

    filename = "chardonnay.xml"
    nx, nu = 8, 2

    def __init__(self):
        self.wind_force = np.zeros(2)  # generalized force CD w on (rn, rd) [N]

    def build(self, p, mm: Mismatch, physics_dt: float, spec=None) -> "mujoco.MjSpec":
        spec = load_spec(self.filename) if spec is None else spec
        spec.option.timestep = physics_dt
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
        spec.option.gravity = [0.0, 0.0, -p.g]
        md, mc = p.md * mm.mass, p.mc * mm.cup_mass
        J, ld, l = p.J * mm.inertia, p.ld * mm.arm, p.l
        drone = spec.body("drone")
        drone.mass = md
        drone.inertia = [J, J, J]
        rod = spec.body("rod")
        rod.mass = mc
        rod.ipos = [0.0, 0.0, l]
        for name in ("rn", "rd"):
            # MuJoCo 4 stores damping as [linear, 2 higher-order terms]: linear only
            spec.joint(name).damping = [p.CD, 0.0, 0.0]
        spec.site("thrust1").pos = [-ld, 0.0, 0.0]
        spec.site("thrust2").pos = [ld, 0.0, 0.0]
        for name in ("rotor1", "rotor2"):
            g = spec.geom(name)
            g.pos = [np.sign(g.pos[0]) * ld, 0.0, g.pos[2]]
        spec.site("cup").pos = [0.0, 0.0, l]
        spec.geom("rod").fromto = [0.0, 0.0, 0.0, 0.0, 0.0, l]
        half, height = l / 3.0, 1.3 * l
        spec.geom("cup_base").pos = [0.0, 0.0, l + 0.01]
        spec.geom("cup_base").size = [half, 0.12, 0.01]
        for name, side in (("cup_wall_n", 1.0), ("cup_wall_s", -1.0)):
            g = spec.geom(name)
            g.pos = [side * half, 0.0, l + height / 2.0]
            g.size = [0.01, 0.12, height / 2.0]
        configure_thrusters(spec, ("T1", "T2"), p, mm)
        spec.key("hover").ctrl = [(md + mc) * p.g / 2.0] * 2
        self.wind_force = p.CD * np.array([mm.wind_n, mm.wind_d])
        return spec

    kick_dofs = (0, 1, 2)  # vn, vd, theta_dot as qvel indices

    @staticmethod
    def state(data) -> np.ndarray:
        q, v = data.qpos, data.qvel
        return np.array([v[0], v[1], q[2], v[2], q[3], v[3], q[0], q[1]])

    @staticmethod
    def set_state(data, z) -> None:
        z = np.asarray(z, float)
        data.qpos[:] = (z[6], z[7], z[2], z[4])
        data.qvel[:] = (z[0], z[1], z[3], z[5])

    state_map = {0: ("qvel", 0), 1: ("qvel", 1), 2: ("qpos", 2), 3: ("qvel", 2),
                 4: ("qpos", 3), 5: ("qvel", 3), 6: ("qpos", 0), 7: ("qpos", 1)}

    def before_substep(self, model, data) -> None:
        """The wind's part of the drag, ``+CD w`` on the two slides, at every physics step."""
        data.qfrc_applied[0] = self.wind_force[0]
        data.qfrc_applied[1] = self.wind_force[1]


# PlanarMujoco.before_substep is the plant's "no hook" marker; ours always runs.
assert ChardonnayMujoco.before_substep is not PlanarMujoco.before_substep
register_mujoco_system("chardonnay", ChardonnayMujoco)
