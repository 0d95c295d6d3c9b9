"""How much of the Flying Chardonnay's drink stays in the cup (DESIGN.md, "Spill").

Three measures, all computed from a :class:`~quadsim.trajectory.Trajectory`:

1. **Course rule** (seed 003): the cup (half-width ``l/3``, height ``1.3 l``)
   starts brim-full and its liquid surface stays horizontal in the world, so
   at tilt ``alpha = theta + gamma`` the liquid reaching the lower rim is at
   most ``h(alpha) = 1.3 l - (l/3) |tan(alpha)|``; what spills never comes back::

       level_0 = 1.3 l,   level_k = min(level_{k-1} - leak dt_k, h(alpha_k)),
       h = 0 once |alpha| >= pi/2,   kept = level_end / (1.3 l).

   Evaluated at every physics step when the run logged them
   (``Scenario(substeps_log=True)`` -> ``traj.fine``), else at the control
   steps.  ``leak=True`` is the course's final-challenge variant: the cup also
   loses 1.5 % of a full cup per second.  Since ``h`` only depends on
   ``|tan alpha|``, ``kept = 1 - max |tan alpha| / 3.9`` without leaking.
2. **Rod force** ``F`` along the run (``F < 0``: the cup is pressed into its seat).
   On MuJoCo it is read from the cup accelerometer, exact for a point-mass cup
   on a rigid massless rod: the cup's specific force is ``F/mc`` along the rod
   towards the drone, i.e. the accelerometer's z reading is ``-F / mc``.
3. **Physical measure**: the apparent gravity the liquid feels is minus the
   cup accelerometer's specific force.  It points *into* the cup while the
   accelerometer's component along the cup axis (site z, out of the mouth) is
   positive; otherwise the liquid is in free fall or pulled out of the mouth.
   Reported as the fraction of physics steps "out of the cup", the worst
   moment, and the largest angle between the apparent gravity and the cup axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CUP_HEIGHT", "CUP_HALF_WIDTH", "LEAK_PER_SECOND", "SpillResult", "PhysicalSpill",
    "rim_level", "course_rule_level", "spill_course_rule", "kept_percent", "tilt_series",
    "rod_force_series", "physical_spill", "max_rod_force",
    "slosh_frequency", "slosh_mass_fraction", "slosh_estimate", "SloshResult",
    "SLOSH_SENSOR", "SLOSH_SENSOR_COLUMN", "has_slosh_body", "slosh_kept",
]

CUP_HEIGHT = 1.3        # in units of the rod length l
CUP_HALF_WIDTH = 1 / 3  # in units of l
LEAK_PER_SECOND = 0.015  # fraction of a full cup per second (course final challenge)

_NX = 8
_TH, _GA = 2, 4


@dataclass(frozen=True)
class SpillResult:
    """The course rule along a run.

    Attributes:
        times: ``[M]`` sample times [s] (physics steps, or control steps).
        level: ``[M]`` liquid level [m] after each sample.
        kept: final level / full level, in [0, 1].
        max_abs_tan: largest ``|tan(alpha)|`` along the run (``inf`` past pi/2).
        worst_time: time of the largest tilt [s].
        leak: whether the 1.5 %/s leak was on.
        fine: whether every physics step was evaluated.
    """

    times: np.ndarray
    level: np.ndarray
    kept: float
    max_abs_tan: float
    worst_time: float
    leak: bool
    fine: bool

    @property
    def kept_percent(self) -> float:
        return 100.0 * self.kept


@dataclass(frozen=True)
class PhysicalSpill:
    """The cup accelerometer's verdict.

    Attributes:
        times: ``[M]`` physics-step times [s].
        axial: ``[M]`` specific force along the cup axis [m/s^2] (> 0: apparent
            gravity into the cup).
        angle: ``[M]`` angle between the apparent gravity and the cup's inward axis [rad].
        fraction_out: fraction of samples with ``axial <= 0`` (liquid would leave).
        worst_axial: smallest ``axial`` [m/s^2].
        worst_time: when it happened [s].
        max_angle: largest ``angle`` [rad].
    """

    times: np.ndarray
    axial: np.ndarray
    angle: np.ndarray
    fraction_out: float
    worst_axial: float
    worst_time: float
    max_angle: float

    @property
    def always_into_cup(self) -> bool:
        return self.fraction_out == 0.0


def rim_level(alpha, l: float = 1.0) -> np.ndarray:
    """Highest level [m] a horizontal surface keeps at tilt ``alpha``: ``1.3 l - (l/3)|tan a|``, >= 0."""
    alpha = np.asarray(alpha, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):
        h = CUP_HEIGHT * l - CUP_HALF_WIDTH * l * np.abs(np.tan(alpha))
    h = np.where(np.abs(alpha) >= np.pi / 2, 0.0, h)
    return np.clip(h, 0.0, CUP_HEIGHT * l)


def course_rule_level(times, alpha, l: float = 1.0, *, leak: bool = False) -> np.ndarray:
    """``[M]`` level after each sample of the course rule, starting brim-full before ``times[0]``."""
    times = np.asarray(times, dtype=float)
    cap = rim_level(alpha, l)
    if not leak:
        return np.minimum.accumulate(cap)
    full = CUP_HEIGHT * l
    dts = np.diff(times, prepend=times[0])
    level = np.empty_like(cap)
    cur = full
    for k in range(len(cap)):  # the leak makes the recursion non-separable: a plain loop
        cur = max(0.0, min(cur - LEAK_PER_SECOND * full * dts[k], cap[k]))
        level[k] = cur
    return level


def tilt_series(traj) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(times [M], alpha [M], fine)`` at every physics step if logged, else per control step."""
    if traj.fine is not None and len(traj.fine):
        f = np.asarray(traj.fine)
        return f[:, 0], f[:, 1 + _TH] + f[:, 1 + _GA], True
    s = np.asarray(traj.states)
    return np.asarray(traj.times), s[:, _TH] + s[:, _GA], False


def spill_course_rule(traj, *, leak: bool = False) -> SpillResult:
    """The course rule (module docstring) evaluated on ``traj``."""
    l = float(traj.params.get("l", 1.0))
    t, alpha, fine = tilt_series(traj)
    level = course_rule_level(t, alpha, l, leak=leak)
    with np.errstate(over="ignore"):
        tan = np.where(np.abs(alpha) >= np.pi / 2, np.inf, np.abs(np.tan(alpha)))
    k = int(np.argmax(tan))
    return SpillResult(times=t, level=level, kept=float(level[-1] / (CUP_HEIGHT * l)),
                       max_abs_tan=float(tan[k]), worst_time=float(t[k]), leak=leak, fine=fine)


def kept_percent(traj, *, leak: bool = False) -> float:
    """Percentage of the drink kept under the course rule."""
    return spill_course_rule(traj, leak=leak).kept_percent


def _plant_cup_mass(traj) -> float:
    return float(traj.params.get("mc", 1.0)) * float(traj.mismatch.get("cup_mass", 1.0))


def rod_force_series(traj) -> tuple[np.ndarray, np.ndarray]:
    """``(times, F)`` of the rod force [N] along the run.

    MuJoCo runs with a physics-step log: ``F = -mc * a_z`` from the cup
    accelerometer after every physics step (the sample at t = 0, taken before
    the first command, is skipped).  Otherwise the analytic model at the
    control steps, with the applied thrusts.
    """
    if traj.fine is not None and len(traj.fine) > 1 and traj.fine.shape[1] >= 1 + _NX + 3:
        f = np.asarray(traj.fine)[1:]
        return f[:, 0], -_plant_cup_mass(traj) * f[:, 1 + _NX + 2]
    from .chardonnay import plant_params, rod_force
    from .mismatch import Mismatch
    from .params import ChardonnayParams

    p = ChardonnayParams(**traj.params)
    mm = Mismatch.coerce(traj.mismatch)
    pp = plant_params(p, mm)
    n = len(traj.applied)
    F = rod_force(traj.states[:n], traj.applied * mm.thrust_gain, pp, (mm.wind_n, mm.wind_d))
    return traj.times[:n], F


def max_rod_force(traj) -> float:
    """Largest rod force along the run [N] (``<= -1`` keeps the cup seated by 1 N)."""
    return float(np.max(rod_force_series(traj)[1]))


def physical_spill(traj) -> PhysicalSpill:
    """The accelerometer measure (module docstring) from a MuJoCo run's physics-step log."""
    if traj.fine is None or len(traj.fine) < 2 or traj.fine.shape[1] < 1 + _NX + 3:
        raise ValueError("physical_spill needs a MuJoCo run with substeps_log=True "
                         "(traj.fine with the cup accelerometer)")
    f = np.asarray(traj.fine)[1:]  # row 0 is before the first command
    acc = f[:, 1 + _NX: 1 + _NX + 3]
    axial = acc[:, 2]
    angle = np.arctan2(np.hypot(acc[:, 0], acc[:, 1]), axial)
    k = int(np.argmin(axial))
    return PhysicalSpill(times=f[:, 0], axial=axial, angle=angle,
                         fraction_out=float(np.mean(axial <= 0.0)), worst_axial=float(axial[k]),
                         worst_time=float(f[k, 0]), max_angle=float(np.max(angle)))


# ---- stretch: the first slosh mode -----------------------------------------------------

SLOSH_OMEGA = 6.9          # [rad/s] first mode of a 2l/3-wide, 1.3l-deep rectangular cup at g = 10
SLOSH_MASS_FRACTION = 0.13  # share of the liquid taking part in it


def slosh_frequency(width: float, depth: float, g: float) -> float:
    """First sloshing mode of a rectangular (2D) tank: ``w^2 = (pi g / W) tanh(pi h / W)`` [rad/s]."""
    k = np.pi / width
    return float(np.sqrt(g * k * np.tanh(k * depth)))


def slosh_mass_fraction(width: float, depth: float) -> float:
    """Share of the liquid in the first mode: ``8 W tanh(pi h / W) / (pi^3 h)``."""
    return float(8 * width * np.tanh(np.pi * depth / width) / (np.pi**3 * depth))


@dataclass(frozen=True)
class SloshResult:
    """The first slosh mode driven by the cup's measured motion (one-way coupled).

    Attributes:
        times: ``[M]`` [s]; phi: ``[M]`` surface tilt relative to the cup [rad].
        kept: kept fraction with the course's rim rule applied to ``phi`` instead of alpha.
        max_abs_tan: largest ``|tan phi|``.
        empty_time: first time the rim rule empties the cup (``|tan phi| >= 3.9``), or nan.
        omega, zeta, length: the equivalent pendulum (rad/s, damping ratio, m).
    """

    times: np.ndarray
    phi: np.ndarray
    kept: float
    max_abs_tan: float
    omega: float
    zeta: float
    length: float
    empty_time: float

    @property
    def kept_percent(self) -> float:
        return 100.0 * self.kept


def slosh_estimate(traj, *, omega: float | None = None, zeta: float = 0.02,
                   pivot_height: float | None = None) -> SloshResult:
    r"""Kept drink when the liquid's surface follows its first slosh mode instead of staying level.

    The course rule assumes the surface stays horizontal in the world.  A real
    liquid's surface follows the apparent gravity, which for this cup is always
    along the rod (its specific force is ``F/mc`` along the rod), with the
    dynamics of its sloshing modes.  The first mode is an equivalent pendulum
    of length ``L = g / omega^2`` hinged on the cup axis at ``pivot_height``
    ``h_p`` above the base; in the cup frame (origin at the base, rotating at
    ``alpha'``) the bob sits at ``(L sin phi, h_p - L cos phi)`` and its
    deflection ``phi`` obeys::

        L phi'' = -a_z sin(phi) - a_x cos(phi) - (L - h_p cos(phi)) alpha''
                  + h_p alpha'^2 sin(phi) - 2 zeta omega L phi'

    with ``(a_x, a_z)`` the cup accelerometer's specific force (``a_z = -F/mc``
    is the restoring "gravity", which vanishes in free fall; ``a_x = 0`` for
    the course's point-mass cup), the Euler force of the cup's angular
    acceleration ``alpha''`` (lever arm: the bob's height above the base,
    ``h_p - L``) and the centrifugal force.  Checked against the MJCF slosh
    body driven by the same motion (``tests/test_slosh.py``).  The surface is taken
    perpendicular to the pendulum, so the rim rule becomes
    ``level <= 1.3 l - (l/3) |tan phi|``.  One-way coupled: the 13 % of the
    liquid in the mode is not fed back to the flight (a first estimate, not an
    MJCF body).  Needs a MuJoCo run with ``substeps_log=True``.
    """
    if traj.fine is None or len(traj.fine) < 3:
        raise ValueError("slosh_estimate needs traj.fine (a MuJoCo run with substeps_log=True)")
    l = float(traj.params.get("l", 1.0))
    g = float(traj.params.get("g", 10.0))
    om = SLOSH_OMEGA if omega is None else omega
    L = g / om**2
    hp = 0.5 * CUP_HEIGHT * l if pivot_height is None else pivot_height
    f = np.asarray(traj.fine)
    t = f[:, 0]
    wa = f[:, 1 + 3] + f[:, 1 + 5]
    add = np.gradient(wa, t)
    ax, az = f[:, 1 + _NX].copy(), f[:, 1 + _NX + 2].copy()
    ax[0], az[0] = ax[1], az[1]  # the t = 0 sample precedes the first command
    phi = np.zeros(len(t))
    dphi = 0.0
    for k in range(len(t) - 1):  # semi-implicit Euler at the physics step (1 ms << 1/omega)
        h = t[k + 1] - t[k]
        s, c = np.sin(phi[k]), np.cos(phi[k])
        acc = (-az[k] * s - ax[k] * c - (L - hp * c) * add[k] + hp * wa[k] ** 2 * s) / L \
            - 2 * zeta * om * dphi
        dphi += h * acc
        phi[k + 1] = phi[k] + h * dphi
    return _rim_result(t, phi, l, om, zeta, L)


def _rim_result(t, phi, l, omega, zeta, length) -> SloshResult:
    """The rim rule ``level <= 1.3 l - (l/3) |tan phi|`` (never recovering) along a slosh angle."""
    level = np.minimum.accumulate(rim_level(phi, l))
    with np.errstate(over="ignore"):
        tan = np.where(np.abs(phi) >= np.pi / 2, np.inf, np.abs(np.tan(phi)))
    empty = np.nonzero(level <= 0.0)[0]
    return SloshResult(times=t, phi=phi, kept=float(level[-1] / (CUP_HEIGHT * l)),
                       max_abs_tan=float(np.max(tan)), omega=omega, zeta=zeta, length=length,
                       empty_time=float(t[empty[0]]) if len(empty) else float("nan"))


# ---- stretch: the slosh body in the MJCF (two-way coupled) ------------------------------

SLOSH_SENSOR = 9  # sensordata index of the slosh hinge angle (after the cup accelerometer and the imu)
SLOSH_SENSOR_COLUMN = 1 + _NX + SLOSH_SENSOR  # its traj.fine column


def has_slosh_body(traj) -> bool:
    """Whether ``traj`` was flown on the MuJoCo plant with the slosh body (``Mismatch.slosh_zeta``)."""
    return (traj.fine is not None and len(traj.fine) > 0
            and np.asarray(traj.fine).shape[1] > SLOSH_SENSOR_COLUMN
            and traj.mismatch.get("slosh_zeta") is not None)


def slosh_kept(traj) -> SloshResult:
    """The course's rim rule applied to the MJCF slosh pendulum's angle (two-way coupled).

    Same rule as :func:`slosh_estimate` (``level <= 1.3 l - (l/3) |tan phi|``,
    what spills never comes back), but ``phi`` is the angle of the slosh hinge
    of :mod:`quadsim.chardonnay_plant` logged at every physics step, i.e. the
    mode's motion computed by MuJoCo together with the flight (the 13 % of the
    drink in the mode acts back on the rod and the drone).  Needs a MuJoCo run
    with ``substeps_log=True`` and ``mismatch={"slosh_zeta": zeta}``.
    """
    if not has_slosh_body(traj):
        raise ValueError("slosh_kept needs a MuJoCo run with the slosh body "
                         "(mismatch slosh_zeta=..., substeps_log=True)")
    l = float(traj.params.get("l", 1.0))
    g = float(traj.params.get("g", 10.0))
    om = slosh_frequency(2 * CUP_HALF_WIDTH * l, CUP_HEIGHT * l, g)
    f = np.asarray(traj.fine)
    return _rim_result(f[:, 0], f[:, SLOSH_SENSOR_COLUMN], l, om, float(traj.mismatch["slosh_zeta"]), g / om**2)
