"""``lqr_hover``, ``tvlqr_circle``, ``tvlqr_circle_pi4`` (issue 3; seeds 001 and 002, Parts 2 and 3).

* ``lqr_hover``: stay at the origin (ilqr2022, 10 s), with or without the
  course's kicks.  Controller: :func:`controllers.lqr.hover_lqr`, an LQI
  regulator (integral of the height error) with error saturation, nested
  attitude saturations, the tilt gain schedule and the weighted allocation;
  the design and the tuning are explained in ``docs/lqr.md``.
* ``tvlqr_circle``: once round the unit circle anticlockwise in 10 s from
  (1, 0), tracked by the time-varying LQ tracker linearized along the
  differentially flat reference (the tilt the circle needs, |theta| <= 0.040
  rad, replaces the course's "desired theta = 0"), with integral action on x
  and y against a mass mismatch.
* ``tvlqr_circle_pi4``: the same circle with the course's desired theta =
  pi/4 held constant.  The tracker still linearizes along the flat reference
  (the only one the drone can follow) but its cost asks for theta = pi/4:
  holding pi/4 would accelerate the drone sideways at g, so x, y are tracked
  and theta stays near the circle's own tilt (see ``docs/lqr.md``).
"""

from __future__ import annotations

import numpy as np

from ..metrics import distance_after_kicks, position_error, thrust_violation, tracking_rms
from ..params import get_params
from ..references import circle, flat_reference, naive_reference
from .base import Criterion, Scenario

__all__ = ["build", "HOVER_DESIGN", "HOVER_RECOVERY", "CIRCLE_DESIGN", "CIRCLE_REPLAN", "HOVER_ACTUATOR", "hover_controller", "circle_plan",
           "recovery_times", "worst_distance_after_kicks"]

STEPS = 1000

# lqr_hover design (docs/lqr.md, "Tuning"): Q, R of the hover LQR and the
# saturation handling around it.
HOVER_DESIGN = dict(
    Q=(23.3, 0.56, 159.0, 0.71, 3.29, 0.087),  # [x, vx, y, vy, theta, omega]
    R=0.0465,                                   # per rotor
    Qi=300.0,                                   # integral of the height error
    tilt_limit=0.65,                            # [rad] nested saturation of the tilt request
    rate_limit=2.1,                             # [rad/s] nested saturation of the rate request
    torque_weight=3.95,                         # allocation: torque vs collective thrust
    position_limit=2.0,                         # [m] error saturation on x and y
)

# lqr_hover, actuator-aware variant (docs/lqr.md, "Actuator-aware hover"): the
# LQR(I) designed on the model with a rotor lag ``tau`` (two lag states), a
# one-step predictor for a command delay, an online mass estimate; overrides
# of HOVER_DESIGN in ``design``.
HOVER_PREDICTOR = dict(delay=1, tau=0.03, design=dict(tilt_limit=0.4))
HOVER_ACTUATOR = dict(hypotheses=[dict(delay=0, tau=0.0), dict(delay=1, tau=0.0),
                                  dict(delay=0, tau=0.03, design=dict(tilt_limit=0.4)),
                                  dict(delay=1, tau=0.03, design=dict(tilt_limit=0.4, R=0.07, torque_weight=2.5))],
                      # steps whose vertical velocity misses the model's by > 0.25 m/s are kicks
                      # (the rate test misses a vertical kick with a small rate kick): not in the mass fit
                      vertical_kick_threshold=0.25)

# lqr_hover, supervised kick re-plan (docs/lqr.md, "Supervised kick re-plan"):
# controllers.lqr.KickRecoveryHover around the actuator-identifying hover; engaged
# only on an identified instant actuator, a light plant (mhat < 0.9 m) and when the
# constrained plan beats the LQR's own rollout; a generic time-weighted regulation cost.
HOVER_RECOVERY = dict(
    Q=(100.0, 10.0, 100.0, 10.0, 2.0, 0.2),     # planning weights [x, vx, y, vy, theta, omega]
    R=0.02,                                      # per rotor
    time_weight=(1.0, 0.1),                      # Q x (1 + t / 0.1 s), t since the kick (ITSE-like)
    horizon=100, every=2, max_iter=30, warm_iter=3, method="rk4",
    light_ratio=0.9, confidence=0.5, gain=0.8, release_ratio=1.1,
)

# tvlqr_circle design: tracker weights and the integral weight.
CIRCLE_DESIGN = dict(
    Q=HOVER_DESIGN["Q"], R=HOVER_DESIGN["R"], Qi=HOVER_DESIGN["Qi"], integral_idx=(2,),
    tilt_limit=HOVER_DESIGN["tilt_limit"], rate_limit=HOVER_DESIGN["rate_limit"],
    torque_weight=HOVER_DESIGN["torque_weight"], method="euler",
)

# tvlqr_circle recovery: the receding-horizon, control-limited re-planner
# (controllers.tvlqr.RecoveryReplanner) around the TVLQR plan; docs/lqr.md.
CIRCLE_REPLAN = dict(
    Q=(50.0, 0.5, 50.0, 0.5, 0.2, 0.02),          # planning weights [x, vx, y, vy, theta, omega] ...
    Q_late=(1e4, 100.0, 1e4, 100.0, 50.0, 10.0),  # ... and from 0.97 s after a kick on
    R=0.02,                                        # per rotor
    horizon=100, every=2, max_iter=100, warm_iter=3, deadline_steps=97, method="rk4",
    # the converged solve after a kick starts from this better-conditioned problem's optimum
    warmup=dict(Q=(500.0, 5.0, 500.0, 5.0, 2.0, 0.2), Q_late=(5e3, 50.0, 5e3, 50.0, 20.0, 2.0),
                deadline_steps=80, max_iter=60),
    kick_threshold=0.1,                            # one-step prediction error [m/s] that is a kick
    model_tol=0.005, model_patience=20,            # RMS rate prediction error [rad/s]: lagging thrust
)


def hover_controller(p, design=None, actuator=None):
    """The ``lqr_hover`` controller for parameters ``p`` (``design`` overrides :data:`HOVER_DESIGN`).

    ``actuator``: None (the plain LQR(I)) or a :data:`HOVER_ACTUATOR`-like dict:
    the gain designed with a rotor lag ``tau`` and wrapped in
    :class:`controllers.lqr.ActuatorPredictor` (delay predictor, mass estimate).
    """
    from controllers.lqr import ActuatorPredictor, hover_lqr

    if actuator and "hypotheses" in actuator:
        from controllers.lqr import ActuatorIdentifyingHover, KickRecoveryHover
        hyps = [(h.get("delay", 0), h.get("tau", 0.0), _actuator_design(p, design, h))
                for h in actuator["hypotheses"]]
        kw = {k: v for k, v in actuator.items() if k not in ("hypotheses", "recovery")}
        ident = ActuatorIdentifyingHover(p, hyps, **kw)
        rec = actuator.get("recovery")
        if not rec:
            return ident
        rec = dict(rec)
        instant = [i for i, h in enumerate(actuator["hypotheses"])
                   if h.get("delay", 0) == 0 and h.get("tau", 0.0) == 0.0][0]
        d = dict(HOVER_DESIGN, **(design or {}))
        Q, R = np.diag(rec.pop("Q", d["Q"])), rec.pop("R", d["R"]) * np.eye(2)
        return KickRecoveryHover(ident, p, Q, R, instant=instant, torque_weight=d["torque_weight"],
                                 track_Q=np.diag(d["Q"]), track_R=d["R"] * np.eye(2), **rec)
    if actuator:
        a = dict(actuator)
        base = _actuator_design(p, design, a)
        return ActuatorPredictor(base, p, delay=a.get("delay", 1), tau=a.get("tau", 0.0),
                                 estimate_mass=a.get("estimate_mass", True))
    d = dict(HOVER_DESIGN, **(design or {}))
    lim = d["position_limit"]
    return hover_lqr(p, np.diag(d["Q"]), d["R"] * np.eye(2), Qi=d["Qi"], integral_idx=(2,),
                     allocation="weighted", torque_weight=d["torque_weight"],
                     tilt_limit=d["tilt_limit"], rate_limit=d["rate_limit"],
                     error_limit=[lim, np.inf, lim, np.inf, np.inf, np.inf])


def _actuator_design(p, design, hypothesis):
    """The plain hover controller for one actuator hypothesis (its design overrides,
    and the gain redesigned with the rotor lag ``tau`` when it has one)."""
    from controllers.lqr import lag_augmented_gain

    d = dict(HOVER_DESIGN, **(design or {}), **hypothesis.get("design", {}))
    c = hover_controller(p, d)
    if hypothesis.get("tau", 0.0) > 0:
        c.K, c.Ki, c.inner_gain = lag_augmented_gain(
            p, np.diag(d["Q"]), d["R"] * np.eye(2), Qi=d["Qi"], tau=hypothesis["tau"])
    return c


def circle_plan(p, *, theta=None, linearize="flat", design=None, steps=STEPS):
    """Reference and TVLQR plan of the circle.

    Args:
        theta: desired theta held constant in the cost (None: the flat reference's own tilt).
        linearize: ``"flat"`` (linearize and feed forward along the flat reference) or
            ``"naive"`` (the seeds' reference: theta held, hover thrust).
    Returns ``(z_des [steps+1, 6], plan)``.
    """
    from controllers.tvlqr import plan_tvlqr

    d = dict(CIRCLE_DESIGN, **(design or {}))
    cur = circle(1.0, 10.0)
    flat = flat_reference(cur, p, steps)
    naive = naive_reference(cur, p, steps, theta=0.0 if theta is None else theta)
    lin = {"flat": flat, "naive": naive}[linearize]
    # The cost's desired states: the flat reference itself, or the course's held theta.
    z_des = flat.states if theta is None and linearize == "flat" else naive.states
    plan = plan_tvlqr(p, lin.states, lin.controls, np.diag(d["Q"]), d["R"] * np.eye(2), z_des=z_des,
                      Qi=d["Qi"], integral_idx=d.get("integral_idx", (2,)), method=d["method"])
    return z_des, plan


def _tvlqr_controller(sc, replan=None):
    """The scenario's controller: the TVLQR tracker, wrapped in the re-planner when the
    scenario says so (``extras["replan"]``, a :data:`CIRCLE_REPLAN`-like dict, or None)."""
    from controllers.tvlqr import RecoveryReplanner, TVLQRController

    d = sc.extras["design"]
    base = TVLQRController(sc.params, sc.extras["plan"](), allocation="weighted",
                           torque_weight=d["torque_weight"], tilt_limit=d["tilt_limit"],
                           rate_limit=d["rate_limit"], tilt_schedule=True)
    r = sc.extras.get("replan") if replan is None else replan
    if not r:
        return base
    plan = base.gains
    r = dict(r)
    Q, R = np.diag(r.pop("Q")), r.pop("R") * np.eye(2)
    # The re-planner looks one horizon past the run's end: the circle continued (its flat
    # reference is periodic), not the last state held (a held state with a nonzero speed
    # is inconsistent and skews the plans of the last kick).
    ext = flat_reference(circle(1.0, 10.0), sc.params, len(plan.z_des) + r.get("horizon", 100))
    z_des = np.vstack([plan.z_des, ext.states[len(plan.z_des):]])
    u_ref = np.vstack([plan.u_bar, ext.controls[len(plan.u_bar):]])
    return RecoveryReplanner(base, sc.params, z_des, u_ref, Q, R, Q_track=np.diag(d["Q"]),
                             R_track=d["R"] * np.eye(2), torque_weight=d["torque_weight"], **r)


def worst_distance_after_kicks(traj, delay: float = 0.9) -> float:
    """Largest distance [m] from the origin ``delay`` s after a kick (inf when it failed)."""
    d = distance_after_kicks(traj, delay, target=(0.0, 0.0))
    if not traj.ok or len(d) == 0 or not np.all(np.isfinite(d)):
        return float("inf")
    return float(np.max(d))


def recovery_times(traj, tol: float = 0.05) -> np.ndarray:
    """``[E]`` time [s] from each kick until the position error is below ``tol`` for good.

    "For good" means until the next kick (or the end): the error must be below
    ``tol`` at every state from then up to the state the next kick is added
    to.  A kick not recovered from before the next one gets ``inf``.
    """
    e = position_error(traj)
    ks = list(traj.kick_steps) + [len(e) - 1]
    out = []
    for a, b in zip(ks[:-1], ks[1:]):
        window = e[a + 1: b + 1]       # states after kick a up to the one before kick b
        above = np.nonzero(window >= tol)[0]
        if len(above) == 0:
            out.append(0.0)
        elif above[-1] == len(window) - 1:
            out.append(float("inf"))
        else:
            out.append(float((above[-1] + 1) * traj.dt))
    return np.array(out)


def _max_recovery(traj) -> float:
    r = recovery_times(traj)
    return float(np.max(r)) if len(r) else float("inf")


def _max_distance(traj) -> float:
    return float(np.max(np.linalg.norm(traj.states[:, [0, 2]], axis=1)))


def build(name: str) -> Scenario:
    p = get_params("ilqr2022")
    thrust = Criterion("commanded thrust outside [u_min, u_max] [N]", thrust_violation, 0.0)
    if name == "lqr_hover":
        return Scenario(
            name=name, params=p, x0=np.zeros(6), steps=STEPS,
            controller_factory=lambda sc: hover_controller(sc.params, actuator=sc.extras.get("actuator")),
            reference=np.zeros((STEPS + 1, 6)),
            description=("LQR(I) hover at the origin with error saturation, nested attitude "
                         "saturations, tilt gain schedule and weighted thrust allocation; "
                         "run with the course kicks (up to 1 m/s, 1 rad/s every second)."),
            criteria=[Criterion("max distance from the origin [m]", _max_distance, 1e-3), thrust],
            disturbance_criteria=[
                Criterion("worst distance from the origin 0.9 s after a kick [m]",
                          worst_distance_after_kicks, 0.40),
                Criterion("max distance from the origin [m] (no divergence)", _max_distance, 1.0),
                thrust,
            ],
            envelope=[{"mass": 0.7}, {"mass": 1.3}, {"motor_lag": 0.03}, {"delay": 1},
                      {"mass": 0.7, "motor_lag": 0.03, "delay": 1},
                      {"mass": 1.3, "motor_lag": 0.03, "delay": 1}],
            envelope_disturbance=True,
            extras={"design": dict(HOVER_DESIGN), "actuator": dict(HOVER_ACTUATOR)},
        )
    if name in ("tvlqr_circle", "tvlqr_circle_pi4"):
        theta = None if name == "tvlqr_circle" else np.pi / 4
        cache = {}

        def plan():
            if "plan" not in cache:
                cache["z_des"], cache["plan"] = circle_plan(p, theta=theta)
            return cache["plan"]

        def reference():
            plan()
            return cache["z_des"]

        x0 = flat_reference(circle(1.0, 10.0), p, 0).states[0]
        common = dict(name=name, params=p, x0=x0, steps=STEPS, controller_factory=_tvlqr_controller,
                      reference=reference, envelope=[{"mass": 0.8}, {"mass": 1.2}],
                      extras={"plan": plan, "design": dict(CIRCLE_DESIGN), "theta_des": theta,
                              "replan": dict(CIRCLE_REPLAN) if theta is None else None})
        if name == "tvlqr_circle":
            return Scenario(
                description=("Time-varying LQ tracking of the unit circle (once round in 10 s), "
                             "linearized along the differentially flat reference, with integral action."),
                criteria=[Criterion("position RMS after 1 s [m]", lambda t: tracking_rms(t, t_from=1.0),
                                    0.01), thrust],
                disturbance_criteria=[
                    Criterion("longest time back within 5 cm after a kick [s]", _max_recovery, 1.0),
                    thrust],
                **common)
        return Scenario(
            description=("The circle with the course's desired theta = pi/4 held: x, y are tracked, "
                         "theta cannot be (holding it would accelerate the drone sideways at g)."),
            criteria=[Criterion("position RMS after 1 s [m]", lambda t: tracking_rms(t, t_from=1.0), 0.05),
                      Criterion("theta RMS error from pi/4 after 1 s [rad]",
                                lambda t: tracking_rms(t, t_from=1.0, component="angle"), 0.5, ">="),
                      thrust],
            disturbance_criteria=[
                Criterion("position RMS after 1 s [m]", lambda t: tracking_rms(t, t_from=1.0), 0.2),
                thrust],
            **common)
    raise KeyError(name)
