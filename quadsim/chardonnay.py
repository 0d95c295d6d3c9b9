"""Analytic model of the Flying Chardonnay (DESIGN.md, "Flying Chardonnay"; seed 003).

North-Down frame.  State ``x = [vn, vd, theta, theta_dot, gamma, gamma_dot, rn, rd]``,
control ``u = [T1, T2]`` (rotor thrusts [N]), wind ``w = [wn, wd]`` [m/s].
The cup's absolute tilt is ``alpha = theta + gamma``, its position
``p_cup = p_drone - l (sin alpha, cos alpha)``.

The course writes the dynamics as a linear system in the unknowns
``[vn', vd', theta', theta_dot', gamma', gamma_dot', F]`` (``T = T1 + T2``)::

    md vn' + sin(alpha) F = -T sin(theta) - CD (vn - wn)
    md vd' + cos(alpha) F =  md g - T cos(theta) - CD (vd - wd)
    mc vn' - mc l cos(alpha) alpha'' - sin(alpha) F = -mc l alpha'^2 sin(alpha)
    mc vd' + mc l sin(alpha) alpha'' - cos(alpha) F =  mc g - mc l alpha'^2 cos(alpha)
    J theta'' = (T2 - T1) ld,   theta' = theta_dot,   gamma' = gamma_dot

(``alpha'' = theta'' + gamma''``).  Projecting the drone and cup rows onto
the rod direction ``e = (sin a, cos a)`` and its normal ``e_perp = (cos a, -sin a)``
solves it in closed form, with ``f = (-T sin theta - CD (vn - wn),
md g - T cos theta - CD (vd - wd))``, ``M = md + mc``, ``w_a = alpha'``::

    A_par  = (f.e + mc g cos a - mc l w_a^2) / M        (drone accel. along e)
    A_perp = (f.e_perp) / md                            (drone accel. along e_perp)
    F      = mc (f.e - md g cos a + md l w_a^2) / M
    alpha'' = (A_perp + g sin a) / l
    (vn', vd') = A_par e + A_perp e_perp

F is the force the rod exerts on the cup along ``e`` (towards the drone):
``F < 0`` is compression (the cup pressed into its seat; ``F = -mc g`` at hover).
The cup's Newton rows say ``mc (a_cup - g_vec) = F e``: its specific force lies
along the rod, so ``tan(alpha) = a_cup_n / (a_cup_d - g)`` -- the identity
that bounds how much drink any manoeuvre keeps (docs/chardonnay.md).

Jacobians of the state derivative come from the implicit function theorem on
the 4 x 4 core of that linear system, ``K(alpha) y = b(x, u)`` with
``y = [vn', vd', alpha'', F]``: ``dy = K^{-1} (db - dK y)``.  All functions are
pure and batched over leading axes (``x: [..., 8]``, ``u: [..., 2]``).
"""

from __future__ import annotations

import numpy as np

from . import integrators
from .integrators import make_step, step_jacobians
from .params import ChardonnayParams

__all__ = [
    "NX", "NU", "STATE_NAMES", "CONTROL_NAMES", "KICK_INDICES", "dynamics", "rod_force",
    "solve_course_system", "discrete_step", "rollout", "continuous_jacobians", "jacobians",
    "hover_thrust", "hover_control", "cup_tilt", "cup_position", "model_plant_step",
    "rod_force_jacobians", "plant_params",
]

NX, NU = 8, 2
STATE_NAMES = ("vn", "vd", "theta", "theta_dot", "gamma", "gamma_dot", "rn", "rd")
CONTROL_NAMES = ("T1", "T2")
VN, VD, TH, THD, GA, GAD, RN, RD = range(8)
# The course disturbance kicks the drone's velocities and pitch rate.
KICK_INDICES = (VN, VD, THD)


def _drone_forces(x, u, p: ChardonnayParams, wind):
    """Arrays, ``sin``/``cos`` of the cup tilt alpha, its rate, and the thrust + gravity +
    drag force ``(fn, fd)`` on the drone: what the closed form and its Jacobians share."""
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    wind = np.asarray(wind, dtype=float)
    T = u[..., 0] + u[..., 1]
    th = x[..., TH]
    a = th + x[..., GA]
    wa = x[..., THD] + x[..., GAD]
    fn = -T * np.sin(th) - p.CD * (x[..., VN] - wind[..., 0])
    fd = p.md * p.g - T * np.cos(th) - p.CD * (x[..., VD] - wind[..., 1])
    return x, u, wind, np.sin(a), np.cos(a), wa, fn, fd


def _core(x, u, p: ChardonnayParams, wind):
    """Closed-form solution ``(an, ad, alpha_dd, theta_dd, F)`` of the course system."""
    x, u, wind, s, c, wa, fn, fd = _drone_forces(x, u, p, wind)
    f_par = s * fn + c * fd
    f_perp = c * fn - s * fd
    M = p.md + p.mc
    a_par = (f_par + p.mc * p.g * c - p.mc * p.l * wa**2) / M
    a_perp = f_perp / p.md
    F = p.mc * (f_par - p.md * p.g * c + p.md * p.l * wa**2) / M
    an = s * a_par + c * a_perp
    ad = c * a_par - s * a_perp
    add = (a_perp + p.g * s) / p.l
    thdd = (u[..., 1] - u[..., 0]) * p.ld / p.J
    return an, ad, add, thdd, F


def dynamics(x, u, p: ChardonnayParams, wind=(0.0, 0.0)) -> np.ndarray:
    """State derivative ``dx/dt``; shapes ``[..., 8], [..., 2] -> [..., 8]``; ``wind: [..., 2]``."""
    x = np.asarray(x, dtype=float)
    an, ad, add, thdd, _ = _core(x, u, p, wind)
    out = np.empty(np.broadcast_shapes(x.shape, np.shape(an) + (NX,)))
    out[..., VN] = an
    out[..., VD] = ad
    out[..., TH] = x[..., THD]
    out[..., THD] = thdd
    out[..., GA] = x[..., GAD]
    out[..., GAD] = add - thdd
    out[..., RN] = x[..., VN]
    out[..., RD] = x[..., VD]
    return out


def rod_force(x, u, p: ChardonnayParams, wind=(0.0, 0.0)) -> np.ndarray:
    """Rod force F [N] on the cup along ``(sin a, cos a)``; ``< 0`` is compression. ``[...]``."""
    return _core(x, u, p, wind)[4]


def solve_course_system(x, u, p: ChardonnayParams, wind=(0.0, 0.0)) -> np.ndarray:
    """The course's seven-equation system solved as written, by ``numpy.linalg.solve``.

    Returns ``[..., 7]``: ``[vn', vd', theta', theta_dot', gamma', gamma_dot', F]``.
    A slow, obviously-correct reference for :func:`dynamics` and :func:`rod_force`.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    wind = np.broadcast_to(np.asarray(wind, float), x.shape[:-1] + (2,))
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
    x = np.broadcast_to(x, batch + (NX,))
    u = np.broadcast_to(u, batch + (NU,))
    T = u[..., 0] + u[..., 1]
    th = x[..., TH]
    a = th + x[..., GA]
    wa = x[..., THD] + x[..., GAD]
    s, c = np.sin(a), np.cos(a)
    md, mc, l = p.md, p.mc, p.l
    A = np.zeros(batch + (7, 7))
    b = np.zeros(batch + (7,))
    # unknowns: 0 vn', 1 vd', 2 theta', 3 theta_dot', 4 gamma', 5 gamma_dot', 6 F
    A[..., 0, 0] = md
    A[..., 0, 6] = s
    b[..., 0] = -T * np.sin(th) - p.CD * (x[..., VN] - wind[..., 0])
    A[..., 1, 1] = md
    A[..., 1, 6] = c
    b[..., 1] = md * p.g - T * np.cos(th) - p.CD * (x[..., VD] - wind[..., 1])
    A[..., 2, 0] = mc
    A[..., 2, 3] = -mc * l * c
    A[..., 2, 5] = -mc * l * c
    A[..., 2, 6] = -s
    b[..., 2] = -mc * l * wa**2 * s
    A[..., 3, 1] = mc
    A[..., 3, 3] = mc * l * s
    A[..., 3, 5] = mc * l * s
    A[..., 3, 6] = -c
    b[..., 3] = mc * p.g - mc * l * wa**2 * c
    A[..., 4, 3] = p.J
    b[..., 4] = (u[..., 1] - u[..., 0]) * p.ld
    A[..., 5, 2] = 1.0
    b[..., 5] = x[..., THD]
    A[..., 6, 4] = 1.0
    b[..., 6] = x[..., GAD]
    return np.linalg.solve(A, b[..., None])[..., 0]


def continuous_jacobians(x, u, p: ChardonnayParams, wind=(0.0, 0.0)):
    """``df/dx: [..., 8, 8]`` and ``df/du: [..., 8, 2]`` by the implicit function theorem.

    With ``y = [vn', vd', alpha'', F]`` solving ``K(alpha) y = b``::

        K = [[md, 0, 0, s], [0, md, 0, c], [mc, 0, -mc l c, -s], [0, mc, mc l s, -c]]
        b = [fn, fd, -mc l w_a^2 s, mc g - mc l w_a^2 c]

    each parameter ``q`` of ``(alpha, w_a, theta, vn, vd, T)`` gives
    ``dy/dq = K^{-1} (db/dq - dK/dq y)``.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], np.shape(wind)[:-1])
    an, ad, add, _, F = _core(x, u, p, wind)
    T = u[..., 0] + u[..., 1]
    th = x[..., TH]
    a = th + x[..., GA]
    wa = x[..., THD] + x[..., GAD]
    s, c = np.sin(a), np.cos(a)
    md, mc, l = p.md, p.mc, p.l
    zero = np.zeros(batch)
    one = np.ones(batch)
    K = np.stack([
        np.stack([md * one, zero, zero, s * one], -1),
        np.stack([zero, md * one, zero, c * one], -1),
        np.stack([mc * one, zero, -mc * l * c * one, -s * one], -1),
        np.stack([zero, mc * one, mc * l * s * one, -c * one], -1),
    ], -2)
    # right-hand sides, one column per parameter: alpha, w_a, theta (through f), vn, vd, T
    y_add = add * one
    F1 = F * one
    d_alpha = np.stack([-c * F1, s * F1, -mc * l * s * y_add + c * F1 - mc * l * wa**2 * c,
                        -mc * l * c * y_add - s * F1 + mc * l * wa**2 * s], -1)
    d_wa = np.stack([zero, zero, -2 * mc * l * wa * s * one, -2 * mc * l * wa * c * one], -1)
    d_th = np.stack([-T * np.cos(th) * one, T * np.sin(th) * one, zero, zero], -1)
    d_vn = np.stack([-p.CD * one, zero, zero, zero], -1)
    d_vd = np.stack([zero, -p.CD * one, zero, zero], -1)
    d_T = np.stack([-np.sin(th) * one, -np.cos(th) * one, zero, zero], -1)
    rhs = np.stack([d_alpha, d_wa, d_th, d_vn, d_vd, d_T], -1)  # [..., 4, 6]
    dy = np.linalg.solve(K, rhs)  # rows: an, ad, alpha'', F
    dya, dyw, dyth, dyvn, dyvd, dyT = (dy[..., j] for j in range(6))

    fx = np.zeros(batch + (NX, NX))
    fu = np.zeros(batch + (NX, NU))
    # rows an, ad, alpha'' of y feed rows VN, VD and (alpha'' - theta'') of GAD
    for row, k in ((VN, 0), (VD, 1), (GAD, 2)):
        fx[..., row, VN] = dyvn[..., k]
        fx[..., row, VD] = dyvd[..., k]
        fx[..., row, TH] = dya[..., k] + dyth[..., k]
        fx[..., row, GA] = dya[..., k]
        fx[..., row, THD] = dyw[..., k]
        fx[..., row, GAD] = dyw[..., k]
        fu[..., row, 0] = dyT[..., k]
        fu[..., row, 1] = dyT[..., k]
    fx[..., TH, THD] = 1.0
    fx[..., GA, GAD] = 1.0
    fx[..., RN, VN] = 1.0
    fx[..., RD, VD] = 1.0
    fu[..., THD, 0] = -p.ld / p.J
    fu[..., THD, 1] = p.ld / p.J
    fu[..., GAD, 0] += p.ld / p.J
    fu[..., GAD, 1] -= p.ld / p.J
    return fx, fu


def rod_force_jacobians(x, u, p: ChardonnayParams, wind=(0.0, 0.0)):
    """``dF/dx: [..., 8]`` and ``dF/du: [..., 2]`` of :func:`rod_force`, from the closed form.

    ``F = mc (f.e - md g cos a + md l w_a^2) / M``; ``d(f.e)/da = f.e_perp``.
    """
    x, u, wind, s, c, wa, fn, fd = _drone_forces(x, u, p, wind)
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1], wind.shape[:-1])
    T = u[..., 0] + u[..., 1]
    th = x[..., TH]
    f_perp = c * fn - s * fd
    k = p.mc / (p.md + p.mc)
    dFa = k * (f_perp + p.md * p.g * s)
    dFw = k * 2 * p.md * p.l * wa
    Fx = np.zeros(batch + (NX,))
    Fx[..., VN] = k * (-p.CD * s)
    Fx[..., VD] = k * (-p.CD * c)
    Fx[..., TH] = dFa + k * (s * (-T * np.cos(th)) + c * (T * np.sin(th)))
    Fx[..., GA] = dFa
    Fx[..., THD] = dFw
    Fx[..., GAD] = dFw
    dT = k * (s * -np.sin(th) + c * -np.cos(th))
    Fu = np.stack([dT, dT], -1) * np.ones(batch + (NU,))
    return Fx, Fu


def _with_wind(wind):
    def f(x, u, p):
        return dynamics(x, u, p, wind)
    return f


def discrete_step(x, u, p: ChardonnayParams, method: str = "euler", wind=(0.0, 0.0)):
    """One control period ``dt`` with thrust and wind held: ``x_{n+1} = F(x_n, u_n)``."""
    return make_step(_with_wind(wind), p.dt, method)(np.asarray(x, float), np.asarray(u, float), p)


def rollout(x0, us, p: ChardonnayParams, method: str = "euler", wind=(0.0, 0.0)) -> np.ndarray:
    """Roll out ``us: [N, 2]`` from ``x0: [8]``; returns ``[N + 1, 8]``."""
    return integrators.rollout(make_step(_with_wind(wind), p.dt, method), np.asarray(x0, float), us, p)


def jacobians(x, u, p: ChardonnayParams, method: str = "euler", wind=(0.0, 0.0)):
    """``A = dF/dx: [..., 8, 8]``, ``B = dF/du: [..., 8, 2]`` of :func:`discrete_step`.

    Euler: ``A = I + dt fx``, ``B = dt fu``.  RK4: the chain rule through the
    four stages (exact derivative of the RK4 map), :func:`quadsim.integrators.step_jacobians`.
    """
    return step_jacobians(lambda x_, u_, p_: dynamics(x_, u_, p_, wind),
                          lambda x_, u_, p_: continuous_jacobians(x_, u_, p_, wind),
                          p.dt, x, u, p, method)


def hover_thrust(p: ChardonnayParams) -> float:
    """Thrust per rotor holding drone and cup at rest: ``(md + mc) g / 2`` in [N]."""
    return (p.md + p.mc) * p.g / 2.0


def hover_control(p: ChardonnayParams) -> np.ndarray:
    return np.full(NU, hover_thrust(p))


def cup_tilt(x) -> np.ndarray:
    """The cup's absolute tilt ``alpha = theta + gamma`` [rad]; ``[..., 8] -> [...]``."""
    x = np.asarray(x, dtype=float)
    return x[..., TH] + x[..., GA]


def cup_position(x, p: ChardonnayParams) -> np.ndarray:
    """``[..., 2]`` cup position (n, d) = ``p_drone - l (sin a, cos a)`` [m]."""
    x = np.asarray(x, dtype=float)
    a = cup_tilt(x)
    return np.stack([x[..., RN] - p.l * np.sin(a), x[..., RD] - p.l * np.cos(a)], -1)


def plant_params(p: ChardonnayParams, mismatch) -> ChardonnayParams:
    """The plant's parameters: mass -> md, inertia -> J, arm -> ld, cup_mass -> mc."""
    return p.replace(md=p.md * mismatch.mass, J=p.J * mismatch.inertia, ld=p.ld * mismatch.arm,
                     mc=p.mc * mismatch.cup_mass)


def model_plant_step(z, u, p: ChardonnayParams, mismatch, *, method: str = "euler"):
    """The analytic plant's step with the plant-side mismatch (and its wind) applied."""
    return discrete_step(z, u, plant_params(p, mismatch), method,
                         wind=(mismatch.wind_n, mismatch.wind_d))
