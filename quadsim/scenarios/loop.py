r"""``sqp_loop``, ``mpc_loop``, ``mpc_loop_seed`` (issue 5; seed 000, parameter set ``sqp2024``).

* ``sqp_loop``: one looping designed by the SQP (``controllers/sqp.py``) over
  the whole manoeuvre, from rest at the origin back to rest at the origin,
  theta from 0 to 2 pi, thrust in [0, 10] (the plan keeps 0.3 N inside both
  limits for the feedback), altitude ``y >= 0`` (hard).  Cost: a guide circle
  of radius 1 m (``x = sin phi, y = 1 - cos phi``, ``theta = phi``, ``phi``
  a quintic from 0 to 2 pi) tracked on position with weight 1 and on the
  angle with weight 0.1, plus ``0.01 |u - u_hover|^2``; the guide is not
  feasible and need not be: it only says "up, over, back down", the
  terminal equality ``z_N = (0, 0, 0, 0, 2 pi, 0)`` and the dynamics decide
  the rest.  Executed by the time-varying LQR about the plan
  (``controllers/tvlqr.py``, gains from the shared Riccati pass), then held
  at the origin for 1 s.
* ``mpc_loop``: receding-horizon MPC (N = 50, RTI by default) following a
  repeating feasible loop for 10 s: the reference is an SQP plan of five 2 s
  loops (the same guide circle at constant rate after a 1 s ramp, its bottom
  lifted to 0.3 m during the ramp so that a downward kick at the bottom of a
  loop can be caught above y = 0) from rest at the origin, with a 50-step
  tail for the last horizons.  ``y >= 0`` is an exact L1 penalty (slack), so
  no push makes the QP infeasible; the MPC estimates the thrust gain (a mass
  error) online (``controllers/mpc.py``).
* ``mpc_loop_seed``: the same MPC on seed 000's time-indexed ellipse
  (``x = cos(-pi/2 + 2 pi k/100)``, ``y = 1.5 (1 + sin(...))``,
  ``theta = 2 pi k/100``), unit weights on position and angle errors; its
  closed-loop cost is compared with the full-horizon SQP optimum of the
  same cost (``extras["full_horizon_cost"]``).

All plans use the RK4 discretization of the analytic model at dt = 0.04 s,
chosen explicitly (DESIGN.md allows it as an option): explicit Euler at this
step is off by centimetres per step during the loop's fast rotation, more than
the 2 cm tracking target.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..metrics import distance_after_kicks, position_error, thrust_violation, tracking_rms
from ..params import get_params
from .base import Criterion, Scenario

__all__ = ["build", "PlanTracker", "LOOP_DESIGN", "MPC_DESIGN", "loop_guide", "design_loop", "repeating_loop",
           "seed_reference", "loop_cost", "closed_loop_cost", "full_horizon_optimum"]

METHOD = "rk4"

LOOP_DESIGN = dict(
    steps=75,                 # 3 s loop
    hold=25,                  # 1 s at rest after it
    radius=1.0,               # [m] guide circle
    Q=(1.0, 0.0, 1.0, 0.0, 0.1, 0.0),
    R=0.01,
    margin=0.3,               # [N] kept inside the thrust range by the plan
    tvlqr_Q=(3000.0, 100.0, 10000.0, 300.0, 100.0, 5.0),
    tvlqr_R=1.0,
    tvlqr_Qi=3e4,             # integral of the x and y errors (removes the mass-mismatch offset)
)

MPC_DESIGN = dict(
    N=50,
    loops=5,
    period=50,                # steps per loop (2 s)
    ramp=25,                  # steps of rate ramp-up
    radius=1.0,
    floor=0.3,                # [m] bottom of the loops once the ramp is over
    Q=(20.0, 1.0, 20.0, 1.0, 5.0, 0.2),   # MPC tracking weights on the state error
    R=0.05,                               # on u - u_plan
    QN_factor=5.0,
    y_penalty=1000.0,                     # exact L1 penalty on y < 0 [per m]
)


def _plan_options():
    from controllers.sqp import SQPOptions

    # QP tolerance 1e-7: the condensed QPs of 300-step plans are badly scaled and
    # ProxSuite stalls at 1e-9; the KKT tolerances follow it
    return SQPOptions(max_iter=100, qp_eps_abs=1e-7, tol_stationarity=1e-5, tol_feasibility=1e-6,
                      tol_complementarity=1e-6)


def loop_guide(N: int, radius: float = 1.0, *, loops: int = 1, ramp: int | None = None,
               floor: float = 0.0) -> np.ndarray:
    """``[N + 1, 6]`` guide circle ``x = R sin phi, y = R (1 - cos phi), theta = phi``.

    One loop: ``phi`` a quintic from 0 to 2 pi (rest to rest).  Several loops:
    ``phi`` at constant rate ``2 pi loops / (N - ramp/2)`` after a quadratic ramp
    over ``ramp`` steps.
    """
    t = np.arange(N + 1, dtype=float)
    if loops == 1 and ramp is None:
        s = t / N
        phi = 2 * np.pi * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    else:
        ramp = 0 if ramp is None else ramp
        rate = 2 * np.pi * loops / (N - 0.5 * ramp)
        phi = np.where(t < ramp, 0.5 * rate * t ** 2 / max(ramp, 1), rate * (t - 0.5 * ramp))
    zr = np.zeros((N + 1, 6))
    zr[:, 0] = radius * np.sin(phi)
    zr[:, 2] = radius * (1 - np.cos(phi))
    if floor:
        # lift the bottom of the loop to ``floor`` during the ramp (a push near the
        # ground must not take the drone below y = 0)
        ramp_steps = max(ramp or 1, 1)
        zr[:, 2] += floor * np.minimum(t / ramp_steps, 1.0)
    zr[:, 4] = phi
    return zr


def seed_reference(steps: int) -> np.ndarray:
    """Seed 000's ellipse with theta rising by 2 pi every 100 steps: ``[steps + 1, 6]``."""
    k = np.arange(steps + 1, dtype=float)
    a = -np.pi / 2 + 2 * np.pi * k / 100
    zr = np.zeros((steps + 1, 6))
    zr[:, 0] = np.cos(a)
    zr[:, 2] = 1.5 * (1 + np.sin(a))
    zr[:, 4] = 2 * np.pi * k / 100
    return zr


def _model(p):
    from quadsim import planar

    def dynamics(z, u, k):
        return planar.discrete_step(z, u, p, METHOD)

    def jacobians(z, u, k):
        return planar.jacobians(z, u, p, METHOD)

    return dynamics, jacobians


def design_loop(p, *, design=None, zref=None, x0=None, terminal=None, options=None):
    """SQP plan of a looping: returns the :class:`controllers.sqp.SQPResult`.

    Args:
        p: planar parameters.
        design: overrides of :data:`LOOP_DESIGN`.
        zref: ``[N + 1, 6]`` guide (default :func:`loop_guide`).
        x0: start (default rest at the origin).
        terminal: ``[6]`` terminal equality (default rest at the origin, theta = 2 pi);
            ``False`` for none.
    """
    from controllers.sqp import OCP, SQP, QuadraticCost

    PLAN_OPTIONS = _plan_options()
    d = dict(LOOP_DESIGN, **(design or {}))
    zr = loop_guide(d["steps"], d["radius"]) if zref is None else np.asarray(zref, float)
    N = len(zr) - 1
    uh = p.hover_thrust
    dyn, jac = _model(p)
    cost = QuadraticCost(Q=np.tile(np.asarray(d["Q"], float), (N + 1, 1)), zref=zr,
                         R=np.full((N, 2), d["R"]), uref=np.full((N, 2), uh))
    zl = np.full((N + 1, 6), -np.inf)
    zh = np.full((N + 1, 6), np.inf)
    zl[:, 2] = 0.0
    if terminal is None:
        terminal = np.array([0.0, 0.0, 0.0, 0.0, 2 * np.pi, 0.0])
    if terminal is not False:
        zl[N] = zh[N] = terminal
    ocp = OCP(dyn, jac, cost, x0=np.zeros(6) if x0 is None else x0,
              u_lo=p.u_min + d["margin"], u_hi=p.u_max - d["margin"], z_lo=zl, z_hi=zh)
    guess_z = zr.copy()
    guess_z[0] = ocp.x0
    res = SQP(options or PLAN_OPTIONS).solve(ocp, guess_z, np.full((N, 2), uh))
    if not res.converged:
        raise RuntimeError(f"loop design did not converge: {res.status.value}, {res.log[-1]}")
    return res


@lru_cache(maxsize=4)
def _sqp_loop_plan(pname: str):
    p = get_params(pname)
    res = design_loop(p)
    hold = LOOP_DESIGN["hold"]
    z = np.vstack([res.z, np.repeat(res.z[-1:], hold, axis=0)])
    u = np.vstack([res.u, np.full((hold, 2), p.hover_thrust)])
    return z, u, res


def repeating_loop(p, *, design=None):
    """The ``mpc_loop`` reference: an SQP plan of :data:`MPC_DESIGN` loops, ``(z, u)``.

    ``z`` is ``[steps + N + 1, 6]``: 10 s plus one horizon of tail.
    """
    d = dict(MPC_DESIGN, **(design or {}))
    steps = d["loops"] * d["period"]
    total = steps + d["N"]
    loops_total = d["loops"] * total / steps
    zr = loop_guide(total, d["radius"], loops=loops_total, ramp=d["ramp"], floor=d["floor"])
    res = design_loop(p, design={"steps": total}, zref=zr, terminal=False)
    return res.z, res.u


@lru_cache(maxsize=4)
def _repeating_loop_cached(pname: str):
    return repeating_loop(get_params(pname))


def loop_cost(states, controls, zref, p, *, Q=(1, 0, 1, 0, 1, 0), R=0.0) -> float:
    """``sum_k |z_k - zref_k|_Q^2 + R |u_k - u_hover|^2`` over the run (seed 000's cost, unit weights)."""
    n = min(len(states), len(zref))
    e = states[:n] - zref[:n]
    c = float(np.sum(np.asarray(Q, float) * e ** 2))
    if R:
        c += float(R * np.sum((controls - p.hover_thrust) ** 2))
    return c


SEED_COST = dict(Q=(1.0, 0.0, 1.0, 0.0, 1.0, 0.0), R=0.01)


@lru_cache(maxsize=2)
def full_horizon_optimum(pname: str = "sqp2024", steps: int = 250):
    """Full-horizon SQP optimum of the seed-reference cost over the 10 s: ``(cost, z, u)``.

    The cost ``sum_k |pos_k - ref_k|^2 + (theta_k - theta_ref_k)^2 + 0.01 |u_k - u_h|^2``
    over ``k = 0..steps`` (the same function :func:`closed_loop_cost` evaluates), with
    thrust in [0, 10]; the SQP (Gauss-Newton) is started from the reference itself.
    """
    from controllers.sqp import OCP, SQP, QuadraticCost

    p = get_params(pname)
    zr = seed_reference(steps)
    dyn, jac = _model(p)
    Q = 2 * np.asarray(SEED_COST["Q"], float)       # 1/2 z'Qz = |z|^2
    cost = QuadraticCost(Q=np.tile(Q, (steps + 1, 1)), zref=zr, R=np.full((steps, 2), 2 * SEED_COST["R"]),
                         uref=np.full((steps, 2), p.hover_thrust))
    ocp = OCP(dyn, jac, cost, x0=np.zeros(6), u_lo=p.u_min, u_hi=p.u_max)
    from dataclasses import replace

    # Gauss-Newton converges linearly on this large-residual problem (the reference is
    # infeasible); stationarity 1e-4 changes the cost in the 7th digit.  Started from
    # the reference; from hover the SQP reaches the same cost (329.2, docs/sqp_mpc.md).
    opts = replace(_plan_options(), tol_stationarity=1e-4, max_iter=200)
    best = SQP(opts).solve(ocp, zr.copy(), np.full((steps, 2), p.hover_thrust))
    if not best.ok:
        raise RuntimeError(f"full-horizon optimum failed: {best.status.value}")
    c = loop_cost(best.z, best.u, zr, p, **SEED_COST)
    return c, best.z, best.u


def closed_loop_cost(traj) -> float:
    """The seed-reference cost of an executed run (same function as the full-horizon optimum)."""
    p = get_params("sqp2024")
    return loop_cost(traj.states, traj.applied, seed_reference(traj.steps), p, **SEED_COST)


def _min_altitude(traj) -> float:
    y = traj.states[:, 2]
    if traj.fine is not None and len(traj.fine):
        y = np.concatenate([y, np.asarray(traj.fine)[:, 2]])
    return float(np.nanmin(y))


def _rotation_at(traj, k: int) -> float:
    return float(traj.states[min(k, len(traj.states) - 1), 4])


class PlanTracker:
    """A tracking controller plus the part of the SQP plan still ahead (``plan``, drawn by the recorder).

    Args:
        tracker: ``ctrl(z, i) -> u`` (the TVLQR about the plan).
        z_plan: ``[T + 1, 6]`` planned states.
        horizon: rows of the plan exposed at each step.
    """

    def __init__(self, tracker, z_plan, horizon: int = 50):
        self.tracker = tracker
        self.z_plan = np.asarray(z_plan, float)
        self.horizon = int(horizon)
        self.plan = self.z_plan[: self.horizon + 1]
        self.info: dict = {}

    def __call__(self, z, i):
        u = self.tracker(z, i)
        k = int(np.clip(i, 0, len(self.z_plan) - 1))
        self.plan = self.z_plan[k:k + self.horizon + 1]
        self.info = dict(getattr(self.tracker, "info", {}) or {})
        return u


def _sqp_loop_controller(sc):
    from controllers.tvlqr import TVLQRController, plan_tvlqr

    z, u, _ = _sqp_loop_plan(sc.params.name)
    d = LOOP_DESIGN
    plan = plan_tvlqr(sc.params, z, u, np.diag(d["tvlqr_Q"]), d["tvlqr_R"] * np.eye(2), method=METHOD,
                      Qi=d["tvlqr_Qi"], integral_idx=(0, 2))
    return PlanTracker(TVLQRController(sc.params, plan, allocation="weighted", integral_limit=0.5), z)


def _mpc_controller(sc, mode: str = "rti"):
    from controllers.mpc import MPC, MPCConfig

    d = MPC_DESIGN
    zr, ur = sc.extras["plan_fn"]()
    if sc.name == "mpc_loop_seed":
        # the MPC minimizes the same cost the full-horizon optimum is judged by
        Q = tuple(2 * np.asarray(SEED_COST["Q"], float))
        cfg = MPCConfig(N=d["N"], Q=Q, R=2 * SEED_COST["R"], QN_factor=1.0, y_penalty=d["y_penalty"],
                        mode=mode, method=METHOD, track_controls=False)
    else:
        cfg = MPCConfig(N=d["N"], Q=d["Q"], R=d["R"], QN_factor=d["QN_factor"], y_penalty=d["y_penalty"],
                        mode=mode, method=METHOD, track_controls=True)
    return MPC(sc.params, zr, ur, cfg)


def build(name: str) -> Scenario:
    p = get_params("sqp2024")
    if name == "sqp_loop":
        d = LOOP_DESIGN
        steps = d["steps"] + d["hold"]
        end = d["steps"]
        return Scenario(
            name=name, params=p, x0=np.zeros(6), steps=steps,
            controller_factory=_sqp_loop_controller,
            reference=lambda: _sqp_loop_plan(p.name)[0],
            description=("A looping designed by the SQP (3 s, rest to rest at the origin, theta 0 -> 2 pi, "
                         "thrust in [0, 10], y >= 0), executed by TVLQR about the plan, then 1 s of hover."),
            criteria=[
                Criterion("executed path RMS vs plan [m]", lambda t: tracking_rms(t), 0.02),
                Criterion("theta at the end of the loop [rad]", lambda t: _rotation_at(t, end), 2 * np.pi - 0.1,
                          ">="),
                Criterion("distance to the origin at the end of the loop [m]",
                          lambda t: float(np.hypot(*t.states[end, [0, 2]])), 0.05),
                Criterion("distance to the origin at the end [m]",
                          lambda t: float(np.hypot(*t.states[-1, [0, 2]])), 0.05),
                Criterion("commanded thrust outside [0, 10] [N]", thrust_violation, 0.0),
                Criterion("lowest altitude [m]", _min_altitude, -0.01, ">="),
            ],
            envelope=[{"mass": 0.9}, {"mass": 1.1}],
            extras={"plan": lambda: _sqp_loop_plan(p.name), "design": LOOP_DESIGN},
        )
    if name in ("mpc_loop", "mpc_loop_seed"):
        d = MPC_DESIGN
        steps = d["loops"] * d["period"]
        if name == "mpc_loop":
            plan_fn = lambda: _repeating_loop_cached(p.name)   # noqa: E731
            ref = lambda: plan_fn()[0][:steps + 1]             # noqa: E731
            crit = [
                Criterion("position RMS vs reference [m]", lambda t: tracking_rms(t), 0.05),
                Criterion("theta RMS vs reference [rad]", lambda t: tracking_rms(t, component="angle"), 0.1),
                Criterion("commanded thrust outside [0, 10] [N]", thrust_violation, 0.0),
                Criterion("lowest altitude [m]", _min_altitude, -0.02, ">="),
            ]
            dcrit = [
                Criterion("loops completed (theta at 10 s / 2 pi)", lambda t: t.states[-1, 4] / (2 * np.pi),
                          d["loops"] - 0.25, ">="),
                # kicks come every 25 steps (1 s): "recovers" = back within 0.75 m of the
                # time-indexed reference just before the next kick, and never beyond 1 m
                # (converged MPC does no better: docs/sqp_mpc.md)
                Criterion("worst distance to the reference 0.9 s after a kick [m]",
                          lambda t: float(np.max(distance_after_kicks(t, 0.9))), 0.75),
                Criterion("largest distance to the reference [m]",
                          lambda t: float(np.max(position_error(t))), 1.0),
                Criterion("commanded thrust outside [0, 10] [N]", thrust_violation, 0.0),
                Criterion("lowest altitude [m]", _min_altitude, -0.02, ">="),
            ]
            desc = ("MPC (N = 50, real-time iteration) following five 2 s SQP-designed loops for 10 s; "
                    "thrust in [0, 10]; y >= 0 as an exact penalty.")
            extras = {"plan_fn": plan_fn, "design": MPC_DESIGN, "track_controls": True}
            envelope = [{"mass": 0.8, "motor_lag": 0.02}, {"mass": 1.2, "motor_lag": 0.02}]
        else:
            zs = seed_reference(steps + d["N"])
            plan_fn = lambda: (zs, np.full((len(zs) - 1, 2), p.hover_thrust))   # noqa: E731
            ref = zs[:steps + 1]
            crit = [
                Criterion("closed-loop cost / full-horizon optimum", lambda t: closed_loop_cost(t)
                          / full_horizon_optimum(p.name, steps)[0], 1.25),
                Criterion("commanded thrust outside [0, 10] [N]", thrust_violation, 0.0),
            ]
            dcrit = []
            desc = ("The MPC on seed 000's (infeasible) ellipse reference with unit weights on position and "
                    "angle errors; compared with the full-horizon SQP optimum of the same cost.")
            extras = {"plan_fn": plan_fn, "design": MPC_DESIGN, "track_controls": False,
                      "full_horizon_optimum": lambda: full_horizon_optimum(p.name, steps)}
            # measured: 1.16 / 1.19 x the optimum at mass x0.9 / x1.1 (x1.2 + 20 ms lag: 1.24)
            envelope = [{"mass": 0.9}, {"mass": 1.1}]
        return Scenario(
            name=name, params=p, x0=np.zeros(6), steps=steps,
            controller_factory=_mpc_controller, reference=ref, description=desc,
            criteria=crit, disturbance_criteria=dcrit, envelope=envelope, extras=extras,
        )
    raise KeyError(name)
