"""Optimal control problems: horizon, dynamics, named weighted cost terms, bounds.

    minimise   sum_t [ sum_running w_j l_j(x_t, u_t, p) ] + sum_{t>=1} [ sum_transitions w_j l_j(u_{t-1}, u_t, p) ]
               + sum_terminal w_j l_j(x_T, p)
    subject to x_0 = x0,  x_{t+1} = F(x_t, u_t)  (or collocation of xdot = f(x, u)),
               u_lower <= u_t <= u_upper,  x_lower <= x_t <= x_upper,  [h(x_T, p) = 0]

`p` is a parameter vector (for reaching: the target position), so one transcription serves
every target. `reaching_ocp` builds the arm problem; `linear_quadratic_ocp` the linear one the
Riccati test compares against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from trajopt.dynamics import ArmModel


@dataclass(frozen=True)
class Term:
    name: str
    weight: float
    fn: ca.Function
    """running: (x, u, p) -> 1; terminal: (x, p) -> 1; transition: (u_prev, u, p) -> 1."""
    residual: ca.Function | None = None
    """Where fn is a sum of squares ||r||^2: r, on the same inputs (iLQR's Gauss-Newton Hessian
    2 J_r' J_r uses it, `trajopt.ilqr.ILQRConfig.hessian`)."""


@dataclass(frozen=True)
class OCP:
    nx: int
    nu: int
    T: int
    """Number of control intervals."""
    dt: float
    """Control interval (s)."""
    discrete: ca.Function
    """x_{t+1} = F(x_t, u_t), for multiple shooting (and for iLQR)."""
    continuous: ca.Function | None
    """xdot = f(x, u), for collocation (u held over each interval)."""
    n_params: int = 0
    running: tuple[Term, ...] = ()
    terminal: tuple[Term, ...] = ()
    transitions: tuple[Term, ...] = ()
    u_lower: np.ndarray = field(default_factory=lambda: np.array([]))
    u_upper: np.ndarray = field(default_factory=lambda: np.array([]))
    x_lower: np.ndarray = field(default_factory=lambda: np.array([]))
    x_upper: np.ndarray = field(default_factory=lambda: np.array([]))
    terminal_constraint: ca.Function | None = None
    """h(x_T, p) = 0 when set."""
    name: str = "ocp"
    goal: ca.Function | None = None
    """(x_T, p) -> the task's error at the end (reaching: the end-effector's distance to the target
    on the task axes), so a result can say whether the task was achieved, not only whether the
    solver converged."""
    goal_tolerance: float | None = None
    """The task is achieved when `goal` is at most this."""
    param_check: Callable[[np.ndarray], object] | None = None
    """Raises ValueError for parameters the problem cannot be solved for (reaching: a target
    beyond the arm's reach), before any solve."""

    def __post_init__(self) -> None:
        inf = np.inf
        for attr, size, fill in (("u_lower", self.nu, -inf), ("u_upper", self.nu, inf),
                                 ("x_lower", self.nx, -inf), ("x_upper", self.nx, inf)):
            arr = np.asarray(getattr(self, attr), dtype=np.float64)
            if arr.size == 0:
                arr = np.full(size, fill)
            if arr.shape != (size,):
                raise ValueError(f"{attr} has shape {arr.shape}, expected ({size},)")
            object.__setattr__(self, attr, arr)
        if np.any(self.u_lower > self.u_upper) or np.any(self.x_lower > self.x_upper):
            raise ValueError("lower bounds must not exceed upper bounds")
        if self.T < 1 or self.dt <= 0:
            raise ValueError(f"T must be >= 1 and dt > 0, got T={self.T}, dt={self.dt}")
        if self.discrete.size1_in(0) != self.nx or self.discrete.size1_in(1) != self.nu:
            raise ValueError("the discrete dynamics' inputs do not match nx, nu")

    def check_params(self, p: np.ndarray | None) -> np.ndarray:
        p = np.zeros(self.n_params) if p is None else np.asarray(p, dtype=np.float64).ravel()
        if p.shape != (self.n_params,):
            raise ValueError(f"parameters have shape {p.shape}, expected ({self.n_params},)")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"parameters must be finite, got {p}")
        if self.param_check is not None:
            self.param_check(p)
        return p

    def goal_error(self, xs: np.ndarray, p: np.ndarray) -> tuple[float | None, bool | None]:
        """(the task's error at xs[-1], whether it is within `goal_tolerance`), or (None, None)
        for a problem without a goal."""
        if self.goal is None:
            return None, None
        err = float(self.goal(xs[-1], p)) if np.all(np.isfinite(xs[-1])) else float("inf")
        return err, (err <= self.goal_tolerance if self.goal_tolerance is not None else None)

    def check_x0(self, x0: np.ndarray) -> np.ndarray:
        x0 = np.asarray(x0, dtype=np.float64).ravel()
        if x0.shape != (self.nx,):
            raise ValueError(f"x0 has shape {x0.shape}, expected ({self.nx},)")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 must be finite")
        return x0

    def cost_terms(self, xs: np.ndarray, us: np.ndarray, p: np.ndarray | None = None) -> dict[str, float]:
        """Each named term's weighted total along a trajectory. Shapes: xs (T + 1, nx), us (T, nu)."""
        p = self.check_params(p)
        out: dict[str, float] = {}
        T = self.T
        P = np.tile(p[:, None], (1, T))
        total = lambda v: float(np.sum(np.asarray(v)))  # noqa: E731
        for term in self.running:  # one mapped call per term, not a call per step
            out[term.name] = term.weight * total(term.fn.map(T)(xs[:T].T, us.T, P))
        for term in self.transitions:
            out[term.name] = term.weight * (total(term.fn.map(T - 1)(us[:-1].T, us[1:].T, P[:, 1:])) if T > 1 else 0.0)
        for term in self.terminal:
            out[term.name] = term.weight * float(term.fn(xs[self.T], p))
        return out

    def cost(self, xs: np.ndarray, us: np.ndarray, p: np.ndarray | None = None) -> float:
        return float(sum(self.cost_terms(xs, us, p).values()))

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """Simulate the discrete model: xs (T + 1, nx) from x0 under us (T, nu)."""
        xs = np.empty((len(us) + 1, self.nx))
        xs[0] = self.check_x0(x0)
        for t, u in enumerate(us):
            xs[t + 1] = np.asarray(self.discrete(xs[t], u)).ravel()
        return xs


@dataclass(frozen=True)
class ReachWeights:
    """Weights of the reaching problem's terms (torques are normalised by their limits)."""

    reach: float = 10.0
    """Running sum_t dt ||ee(q_t) - target||^2."""
    reach_final: float = 1000.0
    """Terminal ||ee(q_T) - target||^2."""
    final_velocity: float = 10.0
    """Terminal ||v_T||^2."""
    effort: float = 0.1
    """Running sum_t dt ||tau_t / tau_max||^2."""
    smoothness: float = 0.1
    """sum_t ||(tau_t - tau_{t-1}) / tau_max||^2."""
    posture: float = 0.0
    """Running sum_t dt ||q_t - q_home||^2 (rad^2), q_home the robot's rest posture (the centre of
    its start distribution). Off by default; on a redundant arm it picks one of the continuum of
    final postures that reach a target, the same way for every start and target."""

    def __post_init__(self) -> None:
        bad = {k: v for k, v in vars(self).items() if not (np.isfinite(v) and v >= 0)}
        if bad:
            raise ValueError(f"ReachWeights must be finite and non-negative, got {bad}")


def reaching_ocp(
    model: ArmModel,
    *,
    T: int | None = None,
    weights: ReachWeights | None = None,
    terminal_constraint: bool = False,
    limit_margin: float = 0.1,
) -> OCP:
    """Reach a target (the parameter p, a Cartesian position (3,)) with the arm's end-effector.

    Bounds: torques within the motor limits; joint positions within the joint limits shrunk by
    `limit_margin` (rad): MuJoCo applies a constraint force at a limit, which the planning model
    does not have, so a plan that touches a limit does not replay; the bound holds at the control
    steps only, and a fast swing can overshoot between them by a few milliradians within one
    control step, hence the 0.1 rad default. With `terminal_constraint` the
    end-effector must be exactly at the target at T (on the task axes). Its goal is the final
    end-effector distance within the arm's success distance; a target beyond the arm's reach is
    refused before any solve (`Robot.check_target`).
    """
    w = weights or ReachWeights()
    s = model.robot.spec
    nq, nx = model.nq, model.nx
    dt = s.dt
    T = int(T or s.horizon)
    x, u, up, p = ca.SX.sym("x", nx), ca.SX.sym("u", nq), ca.SX.sym("u_prev", nq), ca.SX.sym("p", 3)
    axes = list(s.task_axes)
    ee = model.functions.ee_position(x[:nq])
    err = (ee - p)[axes]
    tmax = ca.DM(s.tau_max)

    def res(name: str, inputs: list, r: ca.SX) -> ca.Function:
        return ca.Function(f"{name}_residual", inputs, [r])

    h = np.sqrt(dt)
    running = (
        Term("reach", w.reach, ca.Function("reach", [x, u, p], [dt * ca.sumsqr(err)]),
             res("reach", [x, u, p], h * err)),
        Term("effort", w.effort, ca.Function("effort", [x, u, p], [dt * ca.sumsqr(u / tmax)]),
             res("effort", [x, u, p], h * u / tmax)),
        Term("posture", w.posture, ca.Function("posture", [x, u, p], [dt * ca.sumsqr(x[:nq] - ca.DM(s.q_home))]),
             res("posture", [x, u, p], h * (x[:nq] - ca.DM(s.q_home)))),
    )
    smooth = ca.Function("smoothness", [up, u, p], [ca.sumsqr((u - up) / tmax)])
    transitions = (Term("smoothness", w.smoothness, smooth, res("smoothness", [up, u, p], (u - up) / tmax)),)
    terminal = (
        Term("reach_final", w.reach_final, ca.Function("reach_final", [x, p], [ca.sumsqr(err)]),
             res("reach_final", [x, p], err)),
        Term("final_velocity", w.final_velocity, ca.Function("final_velocity", [x, p], [ca.sumsqr(x[nq:])]),
             res("final_velocity", [x, p], x[nq:])),
    )
    h = ca.Function("at_target", [x, p], [err]) if terminal_constraint else None
    big = np.full(nq, np.inf)
    goal = ca.Function("final_distance", [x, p], [ca.norm_2(err)])
    return OCP(
        nx=nx, nu=nq, T=T, dt=dt, discrete=model.discrete, continuous=model.functions.continuous, n_params=3,
        running=tuple(t for t in running if t.weight), terminal=tuple(t for t in terminal if t.weight),
        transitions=tuple(t for t in transitions if t.weight),
        u_lower=-s.tau_max, u_upper=s.tau_max,
        x_lower=np.concatenate([s.q_low + limit_margin, -big]), x_upper=np.concatenate([s.q_high - limit_margin, big]),
        terminal_constraint=h, name=f"reach-{s.name}", goal=goal, goal_tolerance=s.success_distance,
        param_check=model.robot.check_target,
    )


def linear_quadratic_ocp(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Q_T: np.ndarray,
                         T: int, dt: float = 1.0) -> OCP:
    """x_{t+1} = A x + B u, cost sum_t (x'Qx + u'Ru) + x_T' Q_T x_T (no bounds)."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    nx, nu = B.shape
    x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", 0)
    F = ca.Function("F", [x, u], [ca.DM(A) @ x + ca.DM(B) @ u])
    fc = ca.Function("f", [x, u], [(ca.DM(A) - ca.DM.eye(nx)) @ x / dt + ca.DM(B) @ u / dt])
    running = (Term("state", 1.0, ca.Function("state", [x, u, p], [ca.bilin(ca.DM(Q), x, x)])),
               Term("control", 1.0, ca.Function("control", [x, u, p], [ca.bilin(ca.DM(R), u, u)])))
    terminal = (Term("terminal", 1.0, ca.Function("terminal", [x, p], [ca.bilin(ca.DM(Q_T), x, x)])),)
    return OCP(nx=nx, nu=nu, T=T, dt=dt, discrete=F, continuous=fc, running=running, terminal=terminal, name="lq")
