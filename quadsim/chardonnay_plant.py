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

**Slosh body** (stretch, off by default; ``Mismatch(slosh_zeta=zeta)`` turns
it on, a plant-only difference the controller does not know about).  The
liquid's first slosh mode (:func:`quadsim.spill.slosh_frequency` ``omega``,
:func:`quadsim.spill.slosh_mass_fraction` ``f`` of a ``2l/3`` wide, ``1.3 l``
deep cup) becomes a pendulum, two-way coupled to the flight by MuJoCo:

* a child body ``slosh`` of the rod, hinged about ``-y`` (like ``gamma``) at
  the cup axis ``z_p = l + 0.65 l`` (mid-depth, the pivot of
  :func:`quadsim.spill.slosh_estimate`), carrying ``f mc`` at
  ``L = g / omega^2`` below the pivot, with hinge damping
  ``2 zeta f mc L^2 omega`` (damping ratio ``zeta`` at the hover's apparent
  gravity ``g``);
* the rest of the cup, ``(1 - f) mc``, at ``z_0 = (l - f (z_p - L)) / (1 - f)``
  on the rod, so that with the pendulum at rest the cup's total mass and
  centre of mass are the course's (``mc`` at ``l``): the hover thrusts and the
  hover equilibrium are unchanged; only the rod's moment of inertia about its
  hinge grows, by about 3 % for this cup (two masses instead of one point);
* a ``jointpos`` sensor ``slosh_angle`` appended after the existing sensors
  (``sensordata[SLOSH_SENSOR]``, i.e. ``traj.fine[:, 1 + 8 + SLOSH_SENSOR]``),
  and the hover keyframe extended with the hinge at 0.

``state``/``set_state`` keep the course's 8 states (``set_state`` puts the
slosh hinge at rest); the hinge angle is read from the sensor column.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .mismatch import Mismatch
# SLOSH_SENSOR: sensordata index of the slosh hinge angle (when the body is on)
from .spill import CUP_HALF_WIDTH, CUP_HEIGHT, SLOSH_SENSOR, slosh_frequency, slosh_mass_fraction
from .plant import PlanarMujoco, configure_thrusters, load_spec, register_mujoco_system, set_physics_options

__all__ = ["ChardonnayMujoco", "CUP_ACCELEROMETER", "SLOSH_SENSOR", "SloshBody", "slosh_body"]

# columns of sensordata (and of ``traj.fine`` after ``1 + nx``) holding the cup accelerometer
CUP_ACCELEROMETER = slice(0, 3)


@dataclass(frozen=True)
class SloshBody:
    """The equivalent pendulum of the first slosh mode, in the rod frame (module docstring).

    Attributes:
        omega: natural frequency [rad/s]; fraction: ``f``; zeta: damping ratio.
        mass: ``f mc`` [kg]; length: ``L = g / omega^2`` [m]; pivot: ``z_p`` [m];
        fixed_mass: ``(1 - f) mc`` [kg] at ``fixed_z`` [m]; damping: hinge damping [N m s].
    """

    omega: float
    fraction: float
    zeta: float
    mass: float
    length: float
    pivot: float
    fixed_mass: float
    fixed_z: float
    damping: float


def slosh_body(l: float, mc: float, g: float, zeta: float) -> SloshBody:
    """The pendulum for a cup of half-width ``l/3`` and fill depth ``1.3 l`` on a rod of length ``l``."""
    width, depth = 2 * CUP_HALF_WIDTH * l, CUP_HEIGHT * l
    om, f = slosh_frequency(width, depth, g), slosh_mass_fraction(width, depth)
    L, zp = g / om**2, l + 0.5 * depth
    m = f * mc
    return SloshBody(omega=om, fraction=f, zeta=float(zeta), mass=m, length=L, pivot=zp,
                     fixed_mass=(1 - f) * mc, fixed_z=(l - f * (zp - L)) / (1 - f),
                     damping=2 * zeta * m * L**2 * om)


class ChardonnayMujoco:
    """Maps the Chardonnay's state onto ``models/chardonnay.xml``."""

    filename = "chardonnay.xml"
    nx, nu = 8, 2

    def __init__(self):
        self.wind_force = np.zeros(2)  # generalized force CD w on (rn, rd) [N]
        self.slosh: SloshBody | None = None  # the slosh pendulum, when the plant has one

    def build(self, p, mm: Mismatch, physics_dt: float, spec=None, integrator: str = "rk4") -> "mujoco.MjSpec":
        spec = load_spec(self.filename) if spec is None else spec
        set_physics_options(spec, physics_dt, integrator)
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
        self.slosh = None
        if mm.slosh_zeta is not None:
            self.slosh = sb = slosh_body(l, mc, p.g, mm.slosh_zeta)
            rod.mass = sb.fixed_mass
            rod.ipos = [0.0, 0.0, sb.fixed_z]
            body = rod.add_body(name="slosh", pos=[0.0, 0.0, sb.pivot])
            body.explicitinertial = True
            body.mass = sb.mass
            body.ipos = [0.0, 0.0, -sb.length]
            body.inertia = [1e-8, 1e-8, 1e-8]  # a point mass, kept well posed like the cup
            body.add_joint(name="slosh", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0.0, -1.0, 0.0],
                           damping=[sb.damping, 0.0, 0.0])
            body.add_geom(name="slosh_bob", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.03, 0, 0],
                          pos=[0.0, 0.0, -sb.length], contype=0, conaffinity=0, density=0.0,
                          group=2, rgba=[0.9, 0.8, 0.3, 0.8])
            spec.add_sensor(name="slosh_angle", type=mujoco.mjtSensor.mjSENS_JOINTPOS,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT, objname="slosh")
            key = spec.key("hover")
            key.qpos = list(key.qpos) + [0.0]
            key.qvel = list(key.qvel) + [0.0]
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
        data.qpos[:4] = (z[6], z[7], z[2], z[4])
        data.qvel[:4] = (z[0], z[1], z[3], z[5])
        data.qpos[4:] = 0.0  # the slosh hinge (if any) at rest
        data.qvel[4:] = 0.0

    state_map = {0: ("qvel", 0), 1: ("qvel", 1), 2: ("qpos", 2), 3: ("qvel", 2),
                 4: ("qpos", 3), 5: ("qvel", 3), 6: ("qpos", 0), 7: ("qpos", 1)}

    def before_substep(self, model, data) -> None:
        """The wind's part of the drag, ``+CD w`` on the two slides, at every physics step."""
        data.qfrc_applied[0] = self.wind_force[0]
        data.qfrc_applied[1] = self.wind_force[1]


# PlanarMujoco.before_substep is the plant's "no hook" marker; ours always runs.
assert ChardonnayMujoco.before_substep is not PlanarMujoco.before_substep
register_mujoco_system("chardonnay", ChardonnayMujoco)
