r"""Nonlinear MPC of the Flying Chardonnay on the project's SQP (controllers/sqp.py).

At control step ``i`` (horizon ``N = steps - i``: the whole manoeuvre,
shrinking by one step per call) the controller solves, from the measured
state ``x``::

    min   s  +  w_s/2 s^2  +  sum_k w_u/2 |u_k - u_hover|^2
    s.t.  x_0 = x,  x_{k+1} = f(x_k, u_k)                (RK4 model at dt = 0.02 s)
          |theta_k + gamma_k| <= s                       (k = 1..N: the epigraph)
          0 <= T1_k, T2_k <= 80
          x_N = [0, 0, 0, 0, 0, 0, 4, 0]                 (rest at rn = 4 m at t = 2 s)
          F(x_k, u_k) <= -F_min,  F(f(x_k, u_k), u_k) <= -F_min     (chardonnay_seated)

Why this objective is the course's spill rule exactly: the kept fraction is
``1 - max_k |tan(alpha_k)| / 3.9`` and ``tan`` is increasing on
``(-pi/2, pi/2)``, so minimising ``max |tan alpha|`` and minimising
``max |alpha|`` have the same minimisers; the epigraph ``s`` turns the max
into linear constraints, and ``s + w_s s^2/2`` is increasing in ``s >= 0``,
so it changes nothing but the QP's curvature.  ``w_u`` is tiny (an effort
term that only picks one minimiser among many).

**Epigraph as a state.**  The SQP's OCP has only states and controls, so
``s`` is a ninth state, a running maximum: ``s_{k+1} = s_k + sigma_k`` with
a third control ``sigma_k >= 0``.  Then ``s_N >= s_k >= |alpha_k|`` and the
cost is on ``s_N``.  Its initial value is the largest tilt already flown at
the control steps, so later re-solves do not pay for lowering the future
tilt below what has already spilled.

**Pre-stabilised controls.**  The cup is an inverted pendulum
(``alpha'' ~ (g/l) alpha``, an unstable pole at about 4.5 rad/s): condensed
over 100 steps its sensitivities grow by ``e^{9}`` and ProxSuite's dense QPs
become ill-conditioned (seen as spurious "primal infeasible" answers).  The
OCP's control is therefore a correction ``v`` to a time-varying LQR law
around the warm start ``(x_ref, u_ref)``::

    u_k = u_ref_k + K_k (x_k - x_ref_k) + v_k

(``K_k`` from the project's one Riccati pass, ``controllers/riccati.py``),
which keeps the condensed sensitivities bounded; the thrust box becomes two
linear stage rows ``0 <= u_ref_k + K_k (x_k - x_ref_k) + v_k <= 80``.  The
optimisation problem is unchanged.

**Shrinking horizon.**  Each later step re-solves from the previous plan
shifted by one step, with one SQP iteration (a real-time iteration with the
filter line search).  Near the end (``N < 20`` steps) the eight terminal
equalities compete with the thrust rows and few controls, and the linearized
QP can become infeasible: the terminal condition is then an exact L1 penalty
(the SQP's soft rows).  When a QP fails anyway, the shifted plan is flown
through its TVLQR law.  After ``t = 2 s`` the controller holds the target with
an LQR (the task is over).

**First solve.**  From hover: the hover linearization cannot reach 4 m inside
the thrust box (its QP is infeasible), so the first solve uses the soft
terminal condition.  By default it is a Levenberg-Marquardt schedule on a
proximal weight (``first_lm``, :meth:`ChardonnayNLMPC._plan_lm`): 30 SQP
iterations in chunks of 3, each chunk's plan flown on the model to judge it;
``first_lm=None`` gives the older 30 undamped Gauss-Newton iterations (2.5x
slower, docs/chardonnay.md).

**Cup-mass estimate.**  From step 1 on, the cup mass of the model is fitted to
every measured transition so far (``min_m sum_k |x_{k+1} - f(x_k, u_k; m)|^2 +
w (m - m_0)^2``, a few Gauss-Newton steps per control step); the re-solve right
after it moves gets ``model_change_iterations`` undamped SQP iterations.

**First-plan cache.**  The first solve is deterministic in (model, options,
start): it is cached per process (``clear_plan_cache``), so runs on different
plants (a mismatch envelope) share it.

Controllers never import MuJoCo: everything here is the analytic model.
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from quadsim import chardonnay as ch
from quadsim.params import ChardonnayParams

from .qp import DenseQP
from .riccati import backward_pass
from .sqp import OCP, SQP, QuadraticCost, SQPOptions, SQPStatus, StageConstraint

__all__ = ["NLMPCOptions", "ChardonnayNLMPC", "hover_initial_guess", "STATUS_CODES", "clear_plan_cache"]

# first full-horizon plans, per (model parameters, steps, target, options, x0): the plant
# may differ between runs (a mismatch envelope), the model's optimum does not
_PLAN_CACHE: dict = {}


def clear_plan_cache() -> None:
    """Forget every cached first plan (benchmarks time the first solve itself)."""
    _PLAN_CACHE.clear()

NXA = ch.NX + 1   # augmented state: the course state and the epigraph s
NUA = ch.NU + 1   # augmented control: thrusts and the epigraph increment sigma
S = ch.NX         # index of s
STATUS_CODES = {"converged": 0, "max_iter": 1, "qp_failed": 2, "infeasible": 3,
                "line_search_failed": 4, "fallback": 5, "hold": 6}


@dataclass(frozen=True)
class NLMPCOptions:
    """Options of :class:`ChardonnayNLMPC`.

    Attributes:
        method: integrator of the model (``"rk4"``; ``"euler"`` is the seeds' choice).
        effort_weight: ``w_u`` [1/N^2] on ``|u - u_hover|^2``: a tie-breaker.  Measured
            (docs/chardonnay.md, 15 Dec): at 1e-6 it cost the plan about 0.004 rad of
            tilt (about 0.2 points kept) and kept the LM first solve in a worse basin.
        epigraph_quadratic: ``w_s`` [1/rad^2].
        min_compression: ``F_min`` [N]: rod force kept ``<= -F_min`` (None: no constraint).
        first_iterations: SQP iterations of the first (full-horizon) solve.
        first_relinearize: the first solve is split into this many SQP calls, the
            pre-stabilising gains re-computed along the iterate between calls.
        iterations: SQP iterations at every later step.
        first_chunk: the first solve keeps the best of its iterates, looked at every
            ``first_chunk`` SQP iterations (None: the last iterate).
        first_soft_phases: calls of the first solve with the soft terminal condition
            (the hover linearization cannot reach rn = 4 m inside the thrust box).
        soft_terminal_below: horizons shorter than this use the soft terminal condition
            (the exact L1 penalty: the same answer whenever the hard one is feasible).
            20, not 10, since 15 Dec: on a MuJoCo plant integrated with implicitfast at
            2 ms the hard terminal QPs of horizons 10-16 were infeasible and the flight
            ended 8 cm and 0.37 m/s off; with 20 it ends within 0.1 cm.
        terminal_penalty: L1 weight of the soft terminal condition.
        lqr_state_weight, lqr_control_weight: weights of the pre-stabilising TVLQR.
        qp_eps_abs: ProxSuite's tolerance in the first solve.
        step_qp_eps_abs: ProxSuite's tolerance at the later steps.
        step_prestabilize: pre-stabilise the later steps' OCPs too.
        step_proximal: the proximal weight at the later steps: damps the Gauss-Newton
            zigzag so that a re-solve moves the plan only as far as the new state needs.
        sqp_extra: further :class:`controllers.sqp.SQPOptions` fields.
        proximal_until: no damping in the last steps, where the terminal condition
            has to absorb whatever the model got wrong (a cup-mass error, wind).
        backend: the SQP's QP form, ``"sparse"`` (stacked) or ``"condensed"``.
        proximal: weight [1/N^2] of a proximal term ``rho/2 |du|^2`` on the thrust step
            (Levenberg-Marquardt damping, the SQP's ``OCP.step_proximal``): the
            Gauss-Newton QP of a min-max problem is almost an LP whose steps jump from
            vertex to vertex; the damping makes the iteration settle.  It vanishes at a
            solution (the step is zero), so it does not change the answer.
        first_gauss_newton_phases: calls of the first solve without the damping
            (undamped steps travel fast from the hover guess to the right basin).
        prestabilize: write the controls as corrections to a TVLQR law (needed by the
            condensed form; the thrust box then becomes stage rows).
        cache_first_plan: reuse the first plan computed in this process for the same model,
            options and start (the first solve is deterministic): a mismatch envelope changes
            the plant, not the model, so its corners share one first solve.
        estimate_cup_mass: fit the cup mass to the measured transitions (least squares over
            every step flown so far, three Gauss-Newton steps per control step) and use it in
            the model of the later re-solves.
        mass_prior_weight: weight of the prior ``mc = params.mc`` in that fit.
        model_change_iterations: SQP iterations of a re-solve right after the model's cup
            mass moved by more than 0.2 %.
        model_change_proximal: the proximal weight of that re-solve (> 0: damped, and
            screened like the later steps).  Measured at the cup-mass corners (seed 11):
            0 (undamped, unscreened; before 15 Dec): that step took 0.9 s (`chardonnay`)
            and 5.2 s (seated), kept 83.63 / 84.59 % and 81.14 / 82.78 % at x0.9 / x1.1;
            1e-4: 0.23-0.26 s and 0.37 s, kept 83.50 / 84.28 % and 81.09 / 82.74 %.
        model_change_max: at most this many such re-solves per run (a mass that keeps
            moving is not a cup-mass error: each one costs 0.3 s to seconds).
        mass_fit_tol: the fit is rejected, and the estimate stays at the prior for the
            rest of the run, when the largest one-step residual after it exceeds this
            (state units per control step).  Measured on MuJoCo (`chardonnay`): nominal
            and cup-mass corners 1.1e-5, 1 m/s headwind 2.1e-4, drone mass x1.1 with
            inertia x0.9 0.16, 20 ms motor lag 0.94 (it kept 0 % before this test, 74 %
            with it; the drone-mass plant 78.3 -> 80.8 %).
        first_coarse, first_coarse_iterations: coarse-to-fine first solve (see ``_coarse_guess``).
        first_lm: ``(rho0, floor, down, up)``: the first solve as a Levenberg-Marquardt
            schedule on the proximal weight (``_plan_lm``), the default; None: undamped
            Gauss-Newton phases (``first_iterations`` in chunks of ``first_chunk``, the
            best flown chunk kept).  Heavily damped QPs need about 40 instead of 160
            ProxSuite iterations; measured on this machine: 1.5 s and 84.04 % kept against
            3.7-4.2 s and 84.08 % (docs/chardonnay.md, "Speed pass 3").
        first_guess: the first solve's warm start: ``"hover_lqr"`` (hover flown from the start
            under the hover LQR) or ``"hover_open_loop"`` (hover thrust flown open loop, the
            guess before 15 Dec: from a start off rest the cup falls over in it; a diverse
            guess for a multistart, where it led to inverted manoeuvres, README).
        first_screen: screening (``step_screen``) in the LM first solve too: its damped
            steps are short, so rows far from their bounds stay inactive (the seated
            OCP's first solve 2.8 -> 1.8 s).
        qp_max_iter, step_qp_max_iter: ProxSuite's (outer, inner) iteration caps in the first
            solve and at the later steps.  Measured: first-solve QPs take at most ~500
            inner iterations over ~11 outer ones, later-step QPs 12-14 median, at most
            82; uncapped (10000 x 1500), a QP on a plant far from the model (the slosh
            body) once ran for 20 minutes.  A capped QP fails and the step flies the
            shifted plan (``status`` 5).
        step_screen: screening margins ``(tilt [rad], thrust [N], rod force [N])`` of the
            later steps' re-solves: rows farther than that from their bounds at the
            shifted plan are left out of that step's QP (``SQPOptions.screen``; the line
            search still checks every row); None: every row in every QP.
    """

    method: str = "rk4"
    effort_weight: float = 1e-7
    epigraph_quadratic: float = 1.0
    min_compression: float | None = None
    first_iterations: int = 30
    first_relinearize: int = 1
    iterations: int = 1
    first_soft_phases: int = 1
    first_chunk: int | None = 3
    soft_terminal_below: int = 20
    terminal_penalty: float = 100.0
    lqr_state_weight: float = 1.0
    lqr_control_weight: float = 1.0
    qp_eps_abs: float = 1e-6
    step_qp_eps_abs: float = 1e-4
    step_prestabilize: bool = True
    step_proximal: float = 0.1
    proximal_until: int = 20
    sqp_extra: dict = field(default_factory=dict)
    backend: str = "condensed"
    prestabilize: bool = True
    proximal: float = 0.0
    first_gauss_newton_phases: int = 1
    trust_region: tuple = ()
    cache_first_plan: bool = True
    estimate_cup_mass: bool = True
    mass_prior_weight: float = 1e-6
    model_change_iterations: int = 6
    model_change_proximal: float = 1e-4
    model_change_max: int = 2
    mass_fit_tol: float = 1e-2
    first_coarse: int = 1
    first_coarse_iterations: int = 30
    first_lm: tuple | None = (1e-3, 1e-7, 0.1, 3.0)
    step_screen: tuple | None = (0.1, 5.0, 3.0)
    qp_max_iter: tuple = (200, 1500)
    step_qp_max_iter: tuple = (30, 300)
    first_screen: bool = False
    first_guess: str = "hover_lqr"


class _RobustDenseQP(DenseQP):
    """The project's DenseQP with ProxSuite's infeasibility test made strict.

    ProxSuite's default ``eps_primal_inf = 1e-4`` declared some of these
    (feasible, badly scaled) QPs infeasible; 1e-9 only stops on real infeasibility.
    """

    def _make(self, *dims):
        qp = super()._make(*dims)
        qp.settings.eps_primal_inf = 1e-9
        qp.settings.eps_dual_inf = 1e-9
        return qp


_KERNELS_READY = False


def warm_up_kernels() -> None:
    """Load the optional numba kernels (Riccati pass, condensing) once per process.

    Their first call loads them from numba's cache (0.4-0.8 s measured): that is
    set-up, done when the controller is built, not inside its first solve.
    """
    global _KERNELS_READY
    if _KERNELS_READY:
        return
    from .qp import condense, condensed_cost

    A = np.broadcast_to(np.eye(NXA), (2, NXA, NXA)).copy()
    B = np.ones((2, NXA, NUA))
    backward_pass(A, B, np.broadcast_to(np.eye(NXA), (2, NXA, NXA)), np.zeros((2, NXA)),
                  np.broadcast_to(np.eye(NUA), (2, NUA, NUA)), np.zeros((2, NUA)), np.eye(NXA), np.zeros(NXA))
    Gam, w = condense(A, B, np.zeros((2, NXA)), np.zeros(NXA))
    condensed_cost(Gam, w, np.ones((3, NXA)), np.zeros((3, NXA)), np.ones((2, NUA)), np.zeros((2, NUA)),
                   A=A, B=B)
    _KERNELS_READY = True


def hover_initial_guess(p: ChardonnayParams, steps: int, target) -> tuple[np.ndarray, np.ndarray]:
    """Hover thrusts and the resting state: the cold start of the first solve."""
    xs = np.zeros((steps + 1, ch.NX))
    us = np.tile(ch.hover_control(p), (steps, 1))
    return xs, us


class ChardonnayNLMPC:
    """Shrinking-horizon NLMPC for the rest-to-rest shift (module docstring).

    Args:
        params: the model's parameters (the plant may differ).
        steps: control steps of the manoeuvre (100 = 2 s at 50 Hz).
        target: ``[8]`` state to reach at ``t = steps dt``.
        options: :class:`NLMPCOptions`.

    Attributes:
        info: ``{"solve_time", "iterations", "status", "tilt_bound", "horizon"}`` of the last call.
        plan: ``[N + 1, 8]`` predicted states of the last solve.
        plan_controls: ``[N, 2]`` its thrusts.
        first_solve: the first solve's :class:`controllers.sqp.SQPResult` list.
        first_plan_tilt: the first plan's largest cup tilt [rad].
    """

    def __init__(self, params: ChardonnayParams, *, steps: int = 100, target=None,
                 options: NLMPCOptions | None = None):
        self.p = params
        self.steps = int(steps)
        self.target = np.zeros(ch.NX) if target is None else np.asarray(target, float)
        if target is None:
            self.target[ch.RN] = 4.0
        self.options = options or NLMPCOptions()
        o = self.options
        self.sqp = SQP(SQPOptions(max_iter=o.iterations, qp_eps_abs=o.qp_eps_abs, final_kkt=False))
        self.sqp.qp = _RobustDenseQP(eps_abs=o.qp_eps_abs, max_iter=o.qp_max_iter[0], max_iter_in=o.qp_max_iter[1])
        self.u_hover = ch.hover_control(params)
        self._x_ref = None   # [N + 1, 8] warm start states
        self._u_ref = None   # [N, 2] warm start thrusts
        self._sigma = None   # [N] epigraph increments
        self._past_tilt = 0.0
        self.plan = None
        self.plan_controls = None
        self.info = {}
        self.first_solve = []
        self.first_iterations_done = 0
        self.first_cached = False
        self.first_plan_tilt = None   # largest |alpha| of the first plan
        self._hold_gain = None
        self.p_nominal = params
        self._history = []   # measured transitions (x_k, u_k, x_{k+1}) for the cup-mass fit
        self._last = None    # (i, x, u) of the last call
        self.mass_estimates = []
        self.mass_fit_residuals = []   # largest one-step residual after each fit
        self.mass_fit_rejected = False
        self._boosts = 0               # re-optimising re-solves after a mass change so far
        self._best_score = np.inf   # largest flown tilt of the best iterate of the last chunked solve
        self._memo_cache = {}
        warm_up_kernels()

    # ---- the optimal control problem ---------------------------------------------------
    def _model(self, kind: str, x, u):
        """``ch.discrete_step`` (``kind="step"``) or ``ch.jacobians`` of the model, memoized on
        the last few arguments: one SQP iteration evaluates them at the same points for the
        stabilising gains, the dynamics and the rod-force rows (callers do not modify the
        returned arrays)."""
        x = np.ascontiguousarray(x, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        key = (kind, x.shape, x.tobytes(), u.tobytes(), self.p)
        hit = self._memo_cache.get(key)
        if hit is None:
            f = ch.discrete_step if kind == "step" else ch.jacobians
            hit = f(x, u, self.p, self.options.method)
            if len(self._memo_cache) >= 8:
                self._memo_cache.clear()
            self._memo_cache[key] = hit
        return hit

    def _gains(self, xr, ur, prestabilize=None):
        """TVLQR gains ``K [N, 2, 8]`` along the warm start (the shared Riccati pass)."""
        o = self.options
        if not (o.prestabilize if prestabilize is None else prestabilize):
            return np.zeros((len(ur), ch.NU, ch.NX))
        A, B = self._model("jac", xr[:-1], ur)
        N = len(ur)
        Q = np.broadcast_to(np.eye(ch.NX) * o.lqr_state_weight, (N, ch.NX, ch.NX))
        R = np.broadcast_to(np.eye(ch.NU) * o.lqr_control_weight, (N, ch.NU, ch.NU))
        res = backward_pass(A, B, Q, np.zeros((N, ch.NX)), R, np.zeros((N, ch.NU)),
                            np.eye(ch.NX) * o.lqr_state_weight, np.zeros(ch.NX))
        return np.asarray(res.K)

    def _ocp(self, x0, s0, xr, ur, K, soft_terminal=False, proximal=0.0, radius=np.inf,
             prestabilize=None):
        o, p = self.options, self.p
        N = len(ur)
        # u = off_k + K_k x + v,  off_k = u_ref_k - K_k x_ref_k
        off = ur - np.einsum("kij,kj->ki", K, xr[:-1])

        def thrust(z, v, k):
            return off[k] + np.einsum("kij,kj->ki", K[k], z[:, :ch.NX]) + v[:, :ch.NU]

        def dynamics(z, v, k):
            out = np.empty_like(z)
            out[:, :ch.NX] = self._model("step", z[:, :ch.NX], thrust(z, v, k))
            out[:, S] = z[:, S] + v[:, ch.NU]
            return out

        def jacobians(z, v, k):
            A8, B8 = self._model("jac", z[:, :ch.NX], thrust(z, v, k))
            M = len(z)
            A = np.zeros((M, NXA, NXA))
            B = np.zeros((M, NXA, NUA))
            A[:, :ch.NX, :ch.NX] = A8 + B8 @ K[k]
            A[:, S, S] = 1.0
            B[:, :ch.NX, :ch.NU] = B8
            B[:, S, ch.NU] = 1.0
            return A, B

        Q = np.zeros((N + 1, NXA))
        Q[N, S] = o.epigraph_quadratic
        q = np.zeros((N + 1, NXA))
        q[N, S] = 1.0
        R = np.full((N, NUA), o.effort_weight)
        R[:, ch.NU] = 1e-6
        # effort |u - u_hover|^2 written on v around the warm start (exact at v = 0 offsets)
        uref = np.zeros((N, NUA))
        uref[:, :ch.NU] = self.u_hover - ur
        cost = QuadraticCost(Q=Q, zref=np.zeros((N + 1, NXA)), R=R, uref=uref, q=q)

        cons = []
        tilt = np.zeros((2, NXA))
        tilt[0, ch.TH] = tilt[0, ch.GA] = 1.0
        tilt[1, ch.TH] = tilt[1, ch.GA] = -1.0
        tilt[:, S] = -1.0
        scr = o.step_screen or (None, None, None)
        cons.append(StageConstraint.linear(tilt, np.zeros((2, NUA)), -np.inf, 0.0,
                                           np.arange(1, N + 1), name="tilt epigraph", screen=scr[0]))
        u_lo = np.tile([-np.inf, -np.inf, 0.0], (N, 1))
        u_hi = np.tile([np.inf, np.inf, np.pi / 2], (N, 1))
        if o.prestabilize if prestabilize is None else prestabilize:
            Kz = np.zeros((N, 2, NXA))
            Kz[:, :, :ch.NX] = K
            Cu = np.zeros((N, 2, NUA))
            Cu[:, 0, 0] = Cu[:, 1, 1] = 1.0
            cons.append(StageConstraint.linear(Kz, Cu, p.u_min - off, p.u_max - off, np.arange(N),
                                               name="thrust", screen=scr[1]))
        else:  # u = off + v: a plain box on v
            u_lo[:, :ch.NU] = p.u_min - off
            u_hi[:, :ch.NU] = p.u_max - off
        # an l-infinity trust region on the correction v (v = 0 is the warm start)
        u_lo[:, :ch.NU] = np.maximum(u_lo[:, :ch.NU], -radius)
        u_hi[:, :ch.NU] = np.minimum(u_hi[:, :ch.NU], radius)
        if o.min_compression is not None:
            cons.append(self._seated_constraint(thrust, K, N))
        z_lo = np.full((N + 1, NXA), -np.inf)
        z_hi = np.full((N + 1, NXA), np.inf)
        if N >= o.soft_terminal_below and not soft_terminal:
            z_lo[N, :ch.NX] = self.target
            z_hi[N, :ch.NX] = self.target
        else:
            cons.append(StageConstraint.linear(np.eye(NXA)[:ch.NX], np.zeros((ch.NX, NUA)),
                                               self.target, self.target, [N],
                                               soft=o.terminal_penalty, name="terminal"))
        x0a = np.concatenate([x0, [s0]])
        return OCP(dynamics, jacobians, cost, x0a, u_lo=u_lo, u_hi=u_hi, z_lo=z_lo, z_hi=z_hi,
                   constraints=tuple(cons), step_proximal=[proximal, proximal, 0.0]), thrust

    def _seated_constraint(self, thrust, K, N):
        """``F(x_k, u_k) + F_min <= 0`` and the same at the end of the step, ``F(x_{k+1}, u_k)``."""
        p, o = self.p, self.options
        fmin = o.min_compression

        def fun(z, v, k):
            x, u = z[:, :ch.NX], thrust(z, v, k)
            x1 = self._model("step", x, u)
            return np.stack([ch.rod_force(x, u, p), ch.rod_force(x1, u, p)], -1) + fmin

        def jac(z, v, k):
            x, u = z[:, :ch.NX], thrust(z, v, k)
            Kk = K[k]
            x1 = self._model("step", x, u)
            A8, B8 = self._model("jac", x, u)
            Fx0, Fu0 = ch.rod_force_jacobians(x, u, p)
            Fx1, Fu1 = ch.rod_force_jacobians(x1, u, p)
            # total derivatives through u = off + K x + v
            g0x = Fx0 + np.einsum("mi,mij->mj", Fu0, Kk)
            g1u = np.einsum("mi,mij->mj", Fx1, B8) + Fu1
            g1x = np.einsum("mi,mij->mj", Fx1, A8) + np.einsum("mi,mij->mj", g1u, Kk)
            M = len(z)
            Gz = np.zeros((M, 2, NXA))
            Gu = np.zeros((M, 2, NUA))
            Gz[:, 0, :ch.NX] = g0x
            Gz[:, 1, :ch.NX] = g1x
            Gu[:, 0, :ch.NU] = Fu0
            Gu[:, 1, :ch.NU] = g1u
            return Gz, Gu

        scr = o.step_screen or (None, None, None)
        return StageConstraint.nonlinear(fun, jac, np.arange(N), name="rod compression", screen=scr[2])

    def _solve(self, x0, xr, ur, sigma, max_iter, soft_terminal=False, proximal=None, radius=np.inf,
               eps=None, prestabilize=None, chunk=None, screen=False, later=False):
        """Build the OCP around the warm start and run the SQP.

        With ``chunk``, the SQP runs ``chunk`` iterations at a time (warm-started
        with its own iterate and multipliers) and the best iterate is kept: the one
        whose controls, flown on the model from ``x0`` through the stabilising law,
        reach the target (within 2 cm, 2 cm/s, 0.02 rad) with the smallest largest
        tilt.  Gauss-Newton on this min-max problem zigzags between iterates of
        slightly different quality; keeping the best costs nothing.
        """
        K = self._gains(xr, ur, prestabilize)
        s0 = self._past_tilt
        prox = self.options.proximal if proximal is None else proximal
        ocp, thrust = self._ocp(x0, s0, xr, ur, K, soft_terminal, prox, radius, prestabilize)
        N = len(ur)
        z = np.zeros((N + 1, NXA))
        z[:, :ch.NX] = xr
        z[0, :ch.NX] = x0
        z[:, S] = s0 + np.concatenate([[0.0], np.cumsum(sigma)])
        v = np.zeros((N, NUA))
        v[:, ch.NU] = sigma
        eps = self.options.qp_eps_abs if eps is None else eps
        self.sqp.options = SQPOptions(max_iter=max_iter if chunk is None else chunk, qp_eps_abs=eps,
                                      final_kkt=False, backend=self.options.backend,
                                      screen=screen and self.options.step_screen is not None,
                                      **self.options.sqp_extra)
        self.sqp.qp.eps_abs = eps
        caps = self.options.step_qp_max_iter if later else self.options.qp_max_iter
        self.sqp.qp.max_iter, self.sqp.qp.max_iter_in = caps
        if chunk is None:
            res = self.sqp.solve(ocp, z, v)
            u = thrust(res.z[:-1], res.u, np.arange(N))
            return res, res.z[:, :ch.NX].copy(), np.clip(u, self.p.u_min, self.p.u_max), res.u[:, ch.NU].copy()
        best, best_score, duals, done, res = None, np.inf, None, 0, None
        while done < max_iter:
            res = self.sqp.solve(ocp, z, v, duals=duals)
            done += max(1, res.iterations)
            if res.status in (SQPStatus.QP_FAILED, SQPStatus.INFEASIBLE):
                break
            xs, us = self._fly_law(x0, xr, ur + res.u[:, :ch.NU], K)
            err = np.abs(xs[-1] - self.target)
            score = float(np.max(np.abs(ch.cup_tilt(xs))))
            if np.all(err[[ch.RN, ch.RD, ch.VN, ch.VD]] <= 0.02) and np.all(err[[ch.TH, ch.GA]] <= 0.02) \
                    and score < best_score:
                best, best_score = (res, xs, us, res.u[:, ch.NU].copy()), score
            z, v, duals = res.z, res.u, res.duals
        self.first_iterations_done += done
        self._best_score = best_score
        if best is None:
            u = thrust(res.z[:-1], res.u, np.arange(N))
            return res, res.z[:, :ch.NX].copy(), np.clip(u, self.p.u_min, self.p.u_max), res.u[:, ch.NU].copy()
        return best

    # ---- the first, full-horizon solve ----------------------------------------------------
    def _cache_key(self, x0):
        o = self.options
        return (tuple(sorted(asdict(self.p).items())), self.steps, tuple(np.round(self.target, 12)),
                repr(o), tuple(np.round(np.asarray(x0, float), 12)))

    def plan_from(self, x0):
        """First solve from ``x0`` over the whole horizon; returns the planned states.

        With ``options.cache_first_plan`` a plan computed earlier in this process
        for the same model, options and start is reused (``self.first_cached``).
        """
        o = self.options
        key = self._cache_key(x0) if o.cache_first_plan else None
        self.first_cached = key in _PLAN_CACHE
        if self.first_cached:
            (self._x_ref, self._u_ref, self._sigma, self._past_tilt, self.first_solve,
             self.first_iterations_done) = copy.deepcopy(_PLAN_CACHE[key])
            self.plan, self.plan_controls = self._x_ref.copy(), self._u_ref.copy()
        else:
            self._plan_from(x0)
            if key is not None:
                _PLAN_CACHE[key] = copy.deepcopy((self._x_ref, self._u_ref, self._sigma, self._past_tilt,
                                                  self.first_solve, self.first_iterations_done))
        self.first_plan_tilt = float(np.max(np.abs(ch.cup_tilt(self.plan))))
        return self.plan

    def flown_plan(self, x0):
        """The current plan's thrusts flown on the model from ``x0`` through its TVLQR law
        (clipped to the thrust box): ``(states [N + 1, 8], thrusts [N, 2])``."""
        if self._x_ref is None:
            raise RuntimeError("no plan yet: call plan_from (or the controller) first")
        return self._fly_law(x0, self._x_ref, self._u_ref)

    def _fly_law(self, x0, xr, ur, K=None):
        """The model flown from ``x0`` under ``u_k = clip(ur_k + K_k (x_k - xr_k))`` (``K``: the
        TVLQR gains along ``(xr, ur)`` unless given; a plan's corrections ``v`` enter as
        ``ur + v``)."""
        K = self._gains(xr, ur) if K is None else K
        xs = np.empty_like(xr)
        us = np.empty_like(ur)
        xs[0] = x0
        for k in range(len(ur)):
            us[k] = np.clip(ur[k] + K[k] @ (xs[k] - xr[k]), self.p.u_min, self.p.u_max)
            xs[k + 1] = ch.discrete_step(xs[k], us[k], self.p, self.options.method)
        return xs, us

    def plan_from_guess(self, x0, states, thrusts, *, iterations: int = 9, proximal: float = 1e-5):
        """The first solve from ``x0`` warm-started at a given plan instead of hover.

        For a multistart (``scripts/chardonnay.py --multistart``): the best plan found
        from other starts, re-solved from the true one (``iterations`` SQP iterations
        in chunks of 3, proximal weight ``proximal``, the best flown chunk kept).  The
        controller then continues with its usual later steps.
        """
        x0 = np.asarray(x0, dtype=float)
        xr = np.array(states, dtype=float)
        ur = np.clip(np.asarray(thrusts, dtype=float), self.p.u_min, self.p.u_max)
        if xr.shape != (self.steps + 1, ch.NX) or ur.shape != (self.steps, ch.NU):
            raise ValueError(f"a guess for {self.steps} steps needs states [{self.steps + 1}, {ch.NX}] and "
                             f"thrusts [{self.steps}, {ch.NU}], got {xr.shape} and {ur.shape}")
        xr[0] = x0
        self._past_tilt = abs(float(ch.cup_tilt(x0)))
        run = np.maximum.accumulate(np.concatenate([[self._past_tilt], np.abs(ch.cup_tilt(xr[1:]))]))
        self.first_iterations_done = 0
        res, xs, us, sig = self._solve(x0, xr, ur, np.diff(run), iterations, soft_terminal=True,
                                       proximal=proximal, chunk=3)
        self.first_solve = [res]
        self._x_ref, self._u_ref, self._sigma = xs, us, sig
        self.plan, self.plan_controls = xs.copy(), us.copy()
        self.first_plan_tilt = float(np.max(np.abs(ch.cup_tilt(self.plan))))
        return self.plan

    def _coarse_guess(self, x0):
        """Coarse-to-fine warm start: the same OCP solved from ``x0`` with ``first_coarse``
        times fewer steps of ``first_coarse`` times the period, its thrusts held over
        the fine steps and its states interpolated linearly."""
        o = self.options
        f = o.first_coarse
        coarse = ChardonnayNLMPC(self.p.replace(dt=self.p.dt * f), steps=self.steps // f,
                                 target=self.target,
                                 options=replace(o, first_coarse=1, cache_first_plan=False,
                                                 first_iterations=o.first_coarse_iterations,
                                                 estimate_cup_mass=False))
        coarse._plan_from(x0)
        xc, uc, sc = coarse._x_ref, coarse._u_ref, coarse._sigma
        # the coarse QPs meet their bounds to their tolerance only: a warm start must lie inside
        ur = np.clip(np.repeat(uc, f, axis=0), self.p.u_min, self.p.u_max)
        tc = np.arange(len(xc)) * f
        tf = np.arange(self.steps + 1)
        xr = np.stack([np.interp(tf, tc, xc[:, j]) for j in range(ch.NX)], axis=1)
        xr[0] = x0
        sigma = np.maximum(np.repeat(sc / f, f), 0.0)
        return xr, ur, sigma

    def _plan_from(self, x0):
        o = self.options
        if o.first_coarse > 1 and self.steps % o.first_coarse == 0:
            xr, ur, sigma = self._coarse_guess(x0)
        else:
            # hover from x0 under the hover LQR: an open-loop hover rollout from a start
            # that is not exactly at rest lets the cup fall over (it is an inverted
            # pendulum), and a first solve from that guess was measured to fail
            xr, ur = hover_initial_guess(self.p, self.steps, self.target)
            if o.first_guess == "hover_lqr":
                xr, ur = self._fly_law(x0, xr, ur)
            elif o.first_guess == "hover_open_loop":
                xr = ch.rollout(x0, ur, self.p, o.method)
            else:
                raise ValueError(f"first_guess must be 'hover_lqr' or 'hover_open_loop', got {o.first_guess!r}")
            sigma = np.zeros(self.steps)
        self._past_tilt = abs(float(ch.cup_tilt(x0)))
        if o.first_lm is not None:
            return self._plan_lm(x0, xr, ur, sigma)
        per = max(1, o.first_iterations // o.first_relinearize)
        self.first_solve = []
        self.first_iterations_done = 0
        done = 0
        while done < o.first_iterations:
            n = min(per, o.first_iterations - done)
            res, xs, us, sig = self._solve(x0, xr, ur, sigma, n,
                                           soft_terminal=len(self.first_solve) < o.first_soft_phases,
                                           proximal=0.0 if len(self.first_solve) < o.first_gauss_newton_phases
                                           else o.proximal,
                                           radius=o.trust_region[len(self.first_solve)]
                                           if len(self.first_solve) < len(o.trust_region) else np.inf,
                                           chunk=o.first_chunk)
            self.first_solve.append(res)
            done += n
            if res.status in (SQPStatus.QP_FAILED, SQPStatus.INFEASIBLE):
                break
            # the next call linearizes the stabilising law along the new iterate
            xr, ur, sigma = xs, us, sig
        self._x_ref, self._u_ref, self._sigma = xr, ur, sigma
        self.plan, self.plan_controls = xr.copy(), ur.copy()
        return self.plan

    def _plan_lm(self, x0, xr, ur, sigma):
        """First solve with a Levenberg-Marquardt schedule on the proximal weight.

        Chunks of ``first_chunk`` SQP iterations, each from the current plan with
        the stabilising gains re-linearized along it.  A chunk's plan is accepted
        when its controls, flown on the model through the stabilising law, reach
        the target (as in :meth:`_solve`) with a smaller largest tilt than the
        best so far; then the weight shrinks (``down``, not below ``floor``),
        otherwise the weight grows (``up``, once some plan has reached the
        target) and the next chunk continues from this chunk's iterate
        (reverting to the best plan was measured to repeat the same jump).  The
        best plan is the result.
        Undamped Gauss-Newton steps on this min-max problem jump between QP
        vertices (the iterates lose the target); a heavy weight makes every QP
        cheap (40 instead of 160 ProxSuite iterations) but the progress slow.
        """
        o = self.options
        rho, floor, down, up = o.first_lm
        chunk = o.first_chunk or 3
        cur = best = (xr, ur, sigma)
        best_score = np.inf
        self.first_solve = []
        self.first_iterations_done = 0
        self.first_lm_log = []
        done = 0
        while done < o.first_iterations:
            n = min(chunk, o.first_iterations - done)
            res, xs, us, sig = self._solve(x0, *cur, n, soft_terminal=True, proximal=rho, chunk=n,
                                           screen=o.first_screen)
            self.first_solve.append(res)
            done += n
            if res.status in (SQPStatus.QP_FAILED, SQPStatus.INFEASIBLE):
                rho *= up
                continue
            score = self._best_score
            self.first_lm_log.append((rho, score))
            if score < best_score:
                best, best_score = (xs, us, sig), score
                cur = best
                rho = max(rho * down, floor)
            else:
                # keep going from the chunk's own iterate, more damped: reverting to the
                # best plan repeats the same jump
                cur = (xs, us, sig)
                if np.isfinite(best_score):
                    rho *= up
        self._x_ref, self._u_ref, self._sigma = best if np.isfinite(best_score) else cur
        self.plan, self.plan_controls = self._x_ref.copy(), self._u_ref.copy()
        return self.plan

    # ---- the controller --------------------------------------------------------------------
    def _update_mass(self) -> bool:
        """Up to three Gauss-Newton steps of the least-squares cup-mass fit to the flown transitions.

        ``min_m  sum_k |x_{k+1} - f(x_k, u_k; m)|^2 + w (m - m_0)^2`` (``w`` the
        prior weight): the derivative ``df/dm`` by central differences.  Returns
        whether the model's mass moved by more than 0.2 %.
        """
        o = self.options
        x0 = np.array([h[0] for h in self._history])
        u = np.array([h[1] for h in self._history])
        x1 = np.array([h[2] for h in self._history])
        m, m0 = self.p.mc, self.p_nominal.mc

        def pred(mm):
            return ch.discrete_step(x0, u, replace(self.p, mc=mm), o.method)

        h = 1e-4 * m0
        w = o.mass_prior_weight
        m_new = m
        for _ in range(3):  # f is nonlinear in m (M = md + mc divides): a few GN steps
            r = x1 - pred(m_new)
            J = (pred(m_new + h) - pred(m_new - h)) / (2 * h)
            step = (float(np.sum(J * r)) + w * (m0 - m_new)) / (float(np.sum(J * J)) + w)
            m_new = float(np.clip(m_new + step, 0.5 * m0, 2.0 * m0))
            if abs(step) < 1e-10 * m0:   # converged (every step after the first, typically)
                break
        residual = float(np.max(np.abs(x1 - pred(m_new))))
        self.mass_fit_residuals.append(residual)
        if residual > o.mass_fit_tol:
            # the cup's mass does not explain the flight (motor lag, a slosh mode, a drone
            # that differs...): fitting it anyway chases the other error; back to the prior
            self.mass_fit_rejected = True
            m_new = m0
        self.mass_estimates.append(m_new)
        moved = abs(m_new - m) > 2e-3 * m0 and self._boosts < o.model_change_max
        self._boosts += int(moved)
        if m_new != m:
            self.p = replace(self.p, mc=m_new)
            self.u_hover = ch.hover_control(self.p)
            self._hold_gain = None
        return moved

    def __call__(self, z, i):
        t0 = time.perf_counter()
        z = np.asarray(z, float)
        i = int(i)
        boost = False
        if self.options.estimate_cup_mass and self._last is not None and self._last[0] == i - 1 \
                and self.steps - i > 0 and not self.mass_fit_rejected:
            self._history.append((self._last[1], self._last[2], z.copy()))
            boost = self._update_mass()
        first = self._x_ref is None
        u = self._control(z, i, t0, boost)
        self._last = (i, z.copy(), np.array(u, float))
        self.info["cup_mass"] = float(self.p.mc)
        self.info["first_plan_cached"] = float(first and getattr(self, "first_cached", False))
        return u

    def _control(self, z, i, t0, boost=False):
        N = self.steps - int(i)
        if N <= 0:
            return self._hold(z, t0)
        if self._x_ref is None:
            self.plan_from(z)
            res = self.first_solve[-1]
            iters = self.first_iterations_done or sum(r.iterations for r in self.first_solve)
        else:
            # shift the previous plan by one step (the first control has been applied)
            if len(self._u_ref) == N + 1:
                self._past_tilt = max(self._past_tilt, abs(float(ch.cup_tilt(z))))
                xr, ur, sig = self._x_ref[1:], self._u_ref[1:], self._sigma[1:]
            else:
                xr, ur, sig = self._x_ref, self._u_ref, self._sigma
            iters = max(self.options.iterations, self.options.model_change_iterations if boost else 0)
            res, xs, us, sg = self._solve(z, xr, ur, sig, iters,
                                          eps=self.options.step_qp_eps_abs,
                                          # screening suits damped re-solves; an undamped
                                          # re-optimisation after a model change moves the plan
                                          # too far (cup x1.1: 73.8 % kept with it)
                                          screen=not boost or self.options.model_change_proximal > 0,
                                          later=True,
                                          prestabilize=self.options.step_prestabilize,
                                          proximal=(self.options.model_change_proximal if boost
                                                    else self.options.step_proximal)
                                          if N >= self.options.proximal_until else 0.0)
            iters = res.iterations
            if res.status in (SQPStatus.QP_FAILED, SQPStatus.INFEASIBLE,
                              SQPStatus.LINE_SEARCH_FAILED) or not np.all(np.isfinite(us)):
                # keep the previous plan, closed through its stabilising law
                K = self._gains(xr, ur)
                u0 = np.clip(ur[0] + K[0] @ (z - xr[0]), self.p.u_min, self.p.u_max)
                self._x_ref, self._u_ref, self._sigma = xr, ur, sig
                self.info = {"solve_time": time.perf_counter() - t0, "iterations": iters,
                             "status": STATUS_CODES["fallback"], "horizon": N,
                             "sqp_status": STATUS_CODES[res.status.value],
                             "tilt_bound": float(self._past_tilt)}
                return u0
            self._x_ref, self._u_ref, self._sigma = xs, us, sg
            self.plan, self.plan_controls = xs, us
        self.info = {"solve_time": time.perf_counter() - t0, "iterations": iters,
                     "status": STATUS_CODES[res.status.value], "horizon": N,
                     "sqp_status": STATUS_CODES[res.status.value],
                     "tilt_bound": float(self._past_tilt + np.sum(self._sigma))}
        return self._u_ref[0].copy()

    def _hold(self, z, t0):
        """After the manoeuvre: an LQR about the target (hover at rn = 4 m)."""
        if self._hold_gain is None:
            u = self.u_hover
            A, B = ch.jacobians(self.target, u, self.p, self.options.method)
            Kb = backward_pass(np.broadcast_to(A, (400,) + A.shape), np.broadcast_to(B, (400,) + B.shape),
                               np.broadcast_to(np.eye(ch.NX), (400, ch.NX, ch.NX)), np.zeros((400, ch.NX)),
                               np.broadcast_to(np.eye(ch.NU), (400, ch.NU, ch.NU)), np.zeros((400, ch.NU)),
                               np.eye(ch.NX), np.zeros(ch.NX))
            self._hold_gain = np.asarray(Kb.K[0])
        u = np.clip(self.u_hover + self._hold_gain @ (z - self.target), self.p.u_min, self.p.u_max)
        self.info = {"solve_time": time.perf_counter() - t0, "iterations": 0,
                     "status": STATUS_CODES["hold"], "horizon": 0, "tilt_bound": float(self._past_tilt)}
        return u
