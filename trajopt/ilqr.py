"""iLQR / control-limited DDP on the same `OCP` the transcriptions solve.

Each iteration linearises the discrete dynamics along the current trajectory (x_{t+1} ~ F_x dx +
F_u du) and quadratises the cost, runs the Riccati-like backward pass

    Q_x = l_x + F_x' V_x        Q_u = l_u + F_u' V_x
    Q_xx = l_xx + F_x' V_xx F_x Q_uu = l_uu + F_u' (V_xx + mu I) F_u    Q_ux = l_ux + F_u' (V_xx + mu I) F_x
    k = argmin_{u_lo <= u + k <= u_hi} 1/2 k' Q_uu k + Q_u' k     (box QP, projected Newton)
    K = -Q_uu,ff^-1 Q_ux,f on the free controls, 0 on the clamped ones   (Tassa, Mansard & Todorov 2014)

and a forward pass u = u_bar + alpha k + K (x - x_bar) with a backtracking line search on
alpha. When Q_uu is not positive definite the regulariser mu is raised and the pass repeated;
every such event is counted and reported (`nonpd_events`), and exceeding mu_max ends the solve
with a FAILED status and a message, never with a silently bad trajectory.

The result carries the feedforward terms and the feedback gains (u = u* + K (x - x*) is the
local controller guided policy search builds on). Transition terms (smoothness on u_t - u_{t-1})
are handled by augmenting the state with the previous control; state bounds (joint limits)
become a quadratic penalty outside the bounds (`state_bound_weight`), since DDP has no state
constraints; a terminal equality constraint is refused (use the NLP transcriptions).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numba
import numpy as np

from trajopt.compiled import NumericFunction, compiled
from trajopt.ocp import OCP
from trajopt.robot import ArmModel, PinocchioRK4
from trajopt.solve import Status


class DiscreteModel(Protocol):
    """x_{t+1} = F(x_t, u_t) with Jacobians and closed-loop rollouts, for iLQR."""

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F_x (T, nx, nx), F_u (T, nx, nu) at (xs[t], us[t]), t < T."""
        ...

    def rollout(self, x0: np.ndarray, law: FeedbackLaw, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """xs (T + 1, nx), us (T, nu): `law` with step size alpha run from x0."""
        ...


@dataclass(frozen=True)
class FeedbackLaw:
    """u_t = clip(u_bar_t + alpha k_t + K_t (x_t - x_bar_t) + K_prev_t (u_{t-1} - u_bar_{t-1}), lo, hi),
    the deviation of the previous control being 0 at t = 0 (K_prev is the feedback on the state
    augmented with the previous control, when transition costs are present)."""

    u_bar: np.ndarray
    """(T, nu)."""
    x_bar: np.ndarray
    """(T + 1, nx) or (T, nx)."""
    k: np.ndarray
    """(T, nu)."""
    K: np.ndarray
    """(T, nu, nx)."""
    K_prev: np.ndarray
    """(T, nu, nu)."""
    lo: np.ndarray
    hi: np.ndarray


def rollout_by_steps(step: Callable[[np.ndarray, np.ndarray], np.ndarray], x0: np.ndarray, law: FeedbackLaw,
                     alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """`DiscreteModel.rollout` one step at a time through `step` (for models without a compiled map)."""
    T, nu = law.u_bar.shape
    xs = np.empty((T + 1, len(x0)))
    us = np.empty((T, nu))
    xs[0] = x0
    du = np.zeros(nu)
    for t in range(T):
        u = law.u_bar[t] + alpha * law.k[t] + law.K[t] @ (xs[t] - law.x_bar[t]) + law.K_prev[t] @ du
        us[t] = np.clip(u, law.lo, law.hi)
        du = us[t] - law.u_bar[t]
        xs[t + 1] = step(xs[t], us[t])
    return xs, us


class CasadiDiscrete:
    """Dynamics from a casadi.Function F(x, u): Jacobians of all steps in one mapped call, and a
    closed-loop rollout in one call (a mapaccum over the horizon around the compiled step): a
    Python call per step cost ~60 us of overhead."""

    def __init__(self, F: ca.Function) -> None:
        self.F = F
        nx, nu = F.size1_in(0), F.size1_in(1)
        self._J: ca.Function | None = None
        self.nx, self.nu = nx, nu
        self._maps: dict[int, NumericFunction] = {}
        # One closed-loop step; its carried state is [x; u_{t-1} - u_bar_{t-1}; alpha].
        s, ub, kk, xb = ca.SX.sym("s", nx + nu + 1), ca.SX.sym("ub", nu), ca.SX.sym("k", nu), ca.SX.sym("xb", nx)
        Kx, Ku, lo, hi = ca.SX.sym("K", nu * nx), ca.SX.sym("Kp", nu * nu), ca.SX.sym("lo", nu), ca.SX.sym("hi", nu)
        alpha = s[nx + nu]
        un = ub + alpha * kk + ca.reshape(Kx, nu, nx) @ (s[:nx] - xb) + ca.reshape(Ku, nu, nu) @ s[nx : nx + nu]
        un = ca.fmin(ca.fmax(un, lo), hi)
        self._cl_step = ca.Function("cl_step", [s, ub, kk, xb, Kx, Ku, lo, hi],
                                    [ca.vertcat(F(s[:nx], un), un - ub, alpha)])
        self._cl_step_compiled: ca.Function | None = None
        self._rollouts: dict[int, NumericFunction] = {}

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(self.F(x, u)).ravel()

    @property
    def J(self) -> ca.Function:
        """(x, u) -> d F / d (x, u), built on first use (the Panda's is large; it may never be)."""
        if self._J is None:
            x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
            self._J = ca.Function("FJ", [x, u], [ca.jacobian(self.F(x, u), ca.vertcat(x, u))])
        return self._J

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = len(us)
        if T not in self._maps:
            self._maps[T] = NumericFunction(self.J.map(T))
        # The map concatenates the T Jacobians horizontally: (nx, T (nx + nu)).
        J = self._maps[T](xs[:T].T, us.T)[0].reshape(self.nx, self.nx + self.nu, T, order="F")
        J = J.transpose(2, 0, 1)
        return J[:, :, : self.nx], J[:, :, self.nx :]

    def rollout(self, x0: np.ndarray, law: FeedbackLaw, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        T, nu = law.u_bar.shape
        nx = self.nx
        if T not in self._rollouts:
            # The step is compiled once per machine (on the Panda that takes ~40 s, so not once per
            # horizon); CasADi loops over the steps around it.
            if self._cl_step_compiled is None:
                self._cl_step_compiled = compiled(self._cl_step)
            self._rollouts[T] = NumericFunction(self._cl_step_compiled.mapaccum("cl_rollout", T), compile=False)
        cols = lambda a: np.asarray(a, dtype=np.float64).reshape(T, -1).T  # noqa: E731  (T, ...) -> (n, T)
        out = self._rollouts[T](
            np.concatenate([x0, np.zeros(nu), [alpha]]), cols(law.u_bar), cols(law.k), cols(law.x_bar[:T]),
            cols(law.K.transpose(0, 2, 1)), cols(law.K_prev.transpose(0, 2, 1)),
            cols(np.broadcast_to(law.lo, (T, nu))), cols(np.broadcast_to(law.hi, (T, nu))))[0].T  # (T, nx + nu + 1)
        return np.vstack([x0[None], out[:, :nx]]), out[:, nx : nx + nu] + law.u_bar


class PinocchioDiscrete:
    """Dynamics from `trajopt.robot.PinocchioRK4` (analytic ABA derivatives, chain rule in numpy).

    With `rollouts_from` (a `CasadiDiscrete` of the same discrete map) the line search's
    closed-loop rollouts run there, compiled, while the Jacobians stay Pinocchio's (on the
    crocoddyl benchmark's Panda this took the solve from 2.9-5.1x crocoddyl's time to 2.0-2.1x):
    the symbolic Jacobian of the Panda's map is too large to compile (2.2 M instructions with 4
    RK4 substeps), its map alone is not (50 steps in 0.41 ms compiled against 3.4 ms through
    Pinocchio, one RK4 step per interval)."""

    def __init__(self, rk4: object, rollouts_from: CasadiDiscrete | None = None) -> None:
        self.rk4 = rk4
        self.rollouts_from = rollouts_from

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.rk4.step(x, u)  # type: ignore[attr-defined]

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, Fx, Fu = self.rk4.steps_with_jacobians(xs[: len(us)], us)  # type: ignore[attr-defined]
        return Fx, Fu

    def rollout(self, x0: np.ndarray, law: FeedbackLaw, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        if self.rollouts_from is not None:
            return self.rollouts_from.rollout(x0, law, alpha)
        return rollout_by_steps(self.step, x0, law, alpha)


def discrete_model(am: ArmModel) -> DiscreteModel:
    """The faster exact route to an arm's discrete map and its Jacobians: the symbolic graph on the
    planar arms, Pinocchio's analytic derivatives on the Panda (benchmarks/bench_trajopt_dynamics.py)."""
    if am.nq > 3:
        return PinocchioDiscrete(PinocchioRK4(am.robot), rollouts_from=CasadiDiscrete(am.discrete))
    return CasadiDiscrete(am.discrete)


@dataclass(frozen=True)
class ILQRConfig:
    max_iter: int = 200
    tol: float = 1e-4
    """Stop when the relative cost decrease of an accepted step is below this. (On the Panda
    reach the last 100 of 127 iterations at tol 1e-6 improved the cost by 4 %.)"""
    mu_init: float = 1e-6
    mu_min: float = 1e-9
    mu_max: float = 1e10
    mu_factor: float = 10.0
    line_search: tuple[float, ...] = tuple(0.5**i for i in range(11))
    armijo: float = 1e-4
    state_bound_weight: float = 1e4
    """Quadratic penalty on violations of the OCP's state bounds (joint limits)."""
    hessian: str = "exact"
    """Cost Hessians: "exact" (projected onto the PSD cone where `convexify`), or "gauss_newton":
    2 J_r' J_r for every term with a `residual` (crocoddyl's approximation, PSD by construction),
    the exact Hessian for the others."""
    convexify: bool = True
    """Project each step's cost Hessian onto the positive semi-definite cone (clip negative
    eigenvalues): the end-effector distance's Hessian carries indefinite curvature of the forward
    kinematics, which otherwise makes most backward passes non-positive-definite."""

    def __post_init__(self) -> None:
        if self.hessian not in ("exact", "gauss_newton"):
            raise ValueError(f"hessian must be 'exact' or 'gauss_newton', got {self.hessian!r}")


@dataclass
class ILQRResult:
    xs: np.ndarray
    """(T + 1, nx)."""
    us: np.ndarray
    """(T, nu)."""
    K: np.ndarray
    """Feedback gains, (T, nu, nx): u = us[t] + K[t] (x - xs[t])."""
    k: np.ndarray
    """Last feedforward steps, (T, nu)."""
    cost: float
    status: Status
    message: str
    iterations: int
    wall_time: float
    costs: list[float] = field(default_factory=list)
    mus: list[float] = field(default_factory=list)
    nonpd_events: int = 0
    """Backward passes that met a non-positive-definite Q_uu and raised the regulariser."""
    max_state_violation: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status.ok


def psd_projection(H: np.ndarray) -> np.ndarray:
    """Clip the eigenvalues of each symmetric matrix in a stack (..., n, n) at zero."""
    w, V = np.linalg.eigh(0.5 * (H + np.swapaxes(H, -1, -2)))
    return np.asarray((V * np.clip(w, 0.0, None)[..., None, :]) @ np.swapaxes(V, -1, -2))


# --- the backward pass, compiled with numba: as a Python loop of small numpy calls over the horizon
# it was the largest part of an iteration once the CasADi calls were batched (1.2 s of 2.6 s in a
# profile of 90 planar2 iterations, T = 50). ---


@numba.njit(cache=True)
def _cholesky(A: np.ndarray, L: np.ndarray) -> bool:
    """L L' = A into L's top-left block (n = len(A)); False if A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for m in range(j):
            d -= L[j, m] * L[j, m]
        if not d > 0.0:  # also catches NaN
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            e = A[i, j]
            for m in range(j):
                e -= L[i, m] * L[j, m]
            L[i, j] = e / L[j, j]
    return True


@numba.njit(cache=True)
def _cho_solve(L: np.ndarray, n: int, b: np.ndarray) -> np.ndarray:
    """Solve (L L') x = b with L's top-left n x n block; b (n, m)."""
    y = b.copy()
    for c in range(b.shape[1]):
        for i in range(n):
            e = y[i, c]
            for m in range(i):
                e -= L[i, m] * y[m, c]
            y[i, c] = e / L[i, i]
        for i in range(n - 1, -1, -1):
            e = y[i, c]
            for m in range(i + 1, n):
                e -= L[m, i] * y[m, c]
            y[i, c] = e / L[i, i]
    return y


@numba.njit(cache=True)
def _free_set(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray):
    """(indices of the controls not clamped at x (at a bound, the gradient pushing outwards), gradient)."""
    grad = g + H @ x
    return np.nonzero(~(((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))))[0], grad


@numba.njit(cache=True)
def _free_cholesky(H: np.ndarray, idx: np.ndarray, L: np.ndarray) -> bool:
    """The Cholesky factor of H[idx][:, idx] into L's top-left block (L zeroed first)."""
    nf = len(idx)
    Hf = np.empty((nf, nf))
    for a in range(nf):
        for b in range(nf):
            Hf[a, b] = H[idx[a], idx[b]]
    L[:] = 0.0
    return _cholesky(Hf, L)


@numba.njit(cache=True)
def _box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray, max_iter: int):
    """Projected Newton for min 1/2 x'Hx + g'x, lo <= x <= hi. Returns (x, free mask, L, ok):
    L holds the Cholesky factor of H on the free set (top-left block); ok is False when that
    block is not positive definite."""
    n = len(g)
    L = np.zeros((n, n))
    if _cholesky(H, L):  # the unconstrained minimiser, when it is feasible, is the answer
        x = -_cho_solve(L, n, g.reshape(n, 1))[:, 0]
        if np.all(x >= lo) and np.all(x <= hi):
            return x, np.ones(n, dtype=np.bool_), L, True
    x = np.minimum(np.maximum(x0, lo), hi)
    for _ in range(max_iter):
        idx, grad = _free_set(H, g, lo, hi, x)
        nf = len(idx)
        if nf == 0:
            break
        if not _free_cholesky(H, idx, L):
            free = np.zeros(n, dtype=np.bool_)
            free[idx] = True
            return x, free, L, False
        gf = np.empty((nf, 1))
        for a in range(nf):
            gf[a, 0] = grad[idx[a]]
        step_f = _cho_solve(L, nf, gf)
        dx = np.zeros(n)
        for a in range(nf):
            dx[idx[a]] = -step_f[a, 0]
        step, v0 = 1.0, 0.5 * x @ (H @ x) + g @ x
        while True:
            xn = np.minimum(np.maximum(x + step * dx, lo), hi)
            if 0.5 * xn @ (H @ xn) + g @ xn <= v0 + 0.1 * grad @ (xn - x) or step < 1e-8:
                break
            step *= 0.5
        done = np.max(np.abs(xn - x)) < 1e-12
        x = xn
        if done:
            break
    idx, _ = _free_set(H, g, lo, hi, x)
    free = np.zeros(n, dtype=np.bool_)
    free[idx] = True
    if len(idx) == 0:
        L[:] = 0.0
        return x, free, L, True
    return x, free, L, _free_cholesky(H, idx, L)


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray,
           max_iter: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """min 1/2 x'Hx + g'x s.t. lo <= x <= hi by projected Newton.

    Returns (x, free mask, Cholesky factor of H on the free set or None if not positive definite).
    """
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    n = len(g)
    x, free, L, ok = _box_qp(f64(H), f64(g), f64(np.broadcast_to(lo, (n,))), f64(np.broadcast_to(hi, (n,))),
                             f64(x0), max_iter)
    nf = int(free.sum())
    return x, free, (L[:nf, :nf].copy() if ok and nf else None)


@numba.njit(cache=True)
def _free_gains(L: np.ndarray, free: np.ndarray, Qux: np.ndarray) -> np.ndarray:
    """Feedback gains of a box-QP step: -(Q_uu on the free set)^-1 Q_ux on the free rows (L its
    Cholesky factor, from `_box_qp`), zero on the clamped ones."""
    idx = np.nonzero(free)[0]
    nf = len(idx)
    Kt = np.zeros((len(free), Qux.shape[1]))
    if nf > 0:
        R = np.empty((nf, Qux.shape[1]))
        for a in range(nf):
            R[a] = Qux[idx[a]]
        sol = _cho_solve(L, nf, R)
        for a in range(nf):
            Kt[idx[a]] = -sol[a]
    return Kt


@numba.njit(cache=True)
def _riccati(Fx, Fu, lx, lu, lxx, luu, lux, gT, HT, BtB, BtA, us, lo, hi, k, K, mu):
    """One control-limited backward pass (see the module docstring) into k (T, nu), K (T, nu, nz)
    in place; returns (ok, dV0, dV1), ok False at the first Q_uu that is not positive definite
    on its free controls."""
    T = Fu.shape[0]
    Vx, Vxx = gT.copy(), HT.copy()
    dV0, dV1 = 0.0, 0.0
    for t in range(T - 1, -1, -1):
        A, B = Fx[t], Fu[t]
        VA = Vxx @ A
        Qx = lx[t] + A.T @ Vx
        Qu = lu[t] + B.T @ Vx
        Qxx = lxx[t] + A.T @ VA
        Quu_raw = luu[t] + B.T @ (Vxx @ B)
        Qux_raw = lux[t] + B.T @ VA
        Quu = Quu_raw + mu * BtB[t]
        Qux = Qux_raw + mu * BtA[t]
        kt, free, L, ok = _box_qp(Quu, Qu, lo - us[t], hi - us[t], k[t].copy(), 100)
        if not ok:
            return False, dV0, dV1
        Kt = _free_gains(L, free, Qux)
        k[t] = kt
        K[t] = Kt
        Qk = Quu_raw @ kt
        dV0 += kt @ Qu
        dV1 += 0.5 * (kt @ Qk)
        Vx = Qx + Kt.T @ (Qk + Qu) + Qux_raw.T @ kt
        Vxx = Qxx + Kt.T @ (Quu_raw @ Kt) + Kt.T @ Qux_raw + Qux_raw.T @ Kt
        Vxx = 0.5 * (Vxx + Vxx.T)
    return True, dV0, dV1


class CostDerivatives:
    """Running/terminal costs and their derivatives as mapped casadi.Functions (state possibly
    augmented with the previous control for transition terms, plus the state-bound penalty)."""

    def __init__(self, ocp: OCP, p: np.ndarray, bound_weight: float, *, gauss_newton: bool = False) -> None:
        nx, nu = ocp.nx, ocp.nu
        self.augmented = bool(ocp.transitions)
        nz = nx + (nu if self.augmented else 0)
        z, u, pp, on = ca.SX.sym("z", nz), ca.SX.sym("u", nu), ca.SX.sym("p", ocp.n_params), ca.SX.sym("on")
        x = z[:nx]
        lo, hi = ocp.x_lower, ocp.x_upper
        fin_lo, fin_hi = np.isfinite(lo), np.isfinite(hi)

        def penalty(xv: ca.SX) -> Any:
            pen: Any = 0
            for i in range(nx):
                if fin_lo[i]:
                    pen += ca.fmin(xv[i] - lo[i], 0) ** 2
                if fin_hi[i]:
                    pen += ca.fmax(xv[i] - hi[i], 0) ** 2
            return bound_weight * pen

        run = sum(t.weight * t.fn(x, u, pp) for t in ocp.running) + penalty(x)
        if self.augmented:
            run += on * sum(t.weight * t.fn(z[nx:], u, pp) for t in ocp.transitions)
        term = sum(t.weight * t.fn(x, pp) for t in ocp.terminal) + penalty(x)
        zu = ca.vertcat(z, u)
        if gauss_newton:
            H = self._gauss_newton(penalty(x), [(t, 1, (x, u, pp)) for t in ocp.running]
                                   + [(t, on, (z[nx:], u, pp)) for t in ocp.transitions if self.augmented], zu)
            grad = ca.gradient(run, zu)
            Ht = self._gauss_newton(penalty(x), [(t, 1, (x, pp)) for t in ocp.terminal], z)
            gt = ca.gradient(term, z)
        else:
            H, grad = ca.hessian(run, zu)
            Ht, gt = ca.hessian(term, z)
        self.psd = gauss_newton and all(t.residual is not None for t in (*ocp.running, *ocp.terminal,
                                                                         *ocp.transitions))
        """Whether every Hessian is PSD by construction (Gauss-Newton terms and the bound penalty)."""
        self.running = NumericFunction(ca.Function("l", [z, u, pp, on], [run, grad, H]).map(ocp.T))
        self.terminal = NumericFunction(ca.Function("lT", [z, pp], [term, gt, Ht]))
        self._value = ca.Function("l_value", [z, u, pp, on], [run])
        self._terminal_value = ca.Function("lT_value", [z, pp], [term])
        self._values: tuple[NumericFunction, NumericFunction] | None = None
        self.nz, self.nu, self.T, self.p = nz, nu, ocp.T, p
        self.on = np.ones(ocp.T)
        self.on[0] = 0.0  # no transition term before the first control

    @staticmethod
    def _gauss_newton(penalty: Any, terms: list, wrt: ca.SX) -> Any:
        """Hessian in `wrt` of the penalty plus the terms (term, factor, inputs): 2 w J_r' J_r for
        terms with a residual, the exact Hessian for the others."""
        H = ca.hessian(penalty, wrt)[0]
        for t, factor, inputs in terms:
            if t.residual is None:
                H += factor * t.weight * ca.hessian(t.fn(*inputs), wrt)[0]
            else:
                J = ca.jacobian(t.residual(*inputs), wrt)
                H += factor * 2 * t.weight * (J.T @ J)
        return H

    def total(self, zs: np.ndarray, us: np.ndarray) -> float:
        """Total cost of a trajectory zs (T + 1, nz), us (T, nu), in two calls."""
        if self._values is None:
            self._values = (NumericFunction(self._value.map(self.T)), NumericFunction(self._terminal_value))
        run_map, term_fn = self._values
        run = run_map(zs[:-1].T, us.T, np.tile(self.p[:, None], (1, self.T)), self.on)[0]
        return float(run.sum() + term_fn(zs[-1], self.p)[0][0, 0])

    def derivatives(self, zs: np.ndarray, us: np.ndarray):
        """Gradients and Hessians along (zs, us): g (T, n), H (T, n, n), gT, HT."""
        return self.expansion(zs, us)[1:3] + self.expansion_terminal(zs[-1])[1:]

    def expansion(self, zs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Running costs l (T,), gradients g (T, n) and Hessians H (T, n, n) along (zs, us)."""
        P = np.tile(self.p[:, None], (1, self.T))
        lv, g, H = self.running(zs[:-1].T, us.T, P, self.on)
        n = self.nz + self.nu
        H = np.asarray(H).reshape(n, n, self.T, order="F").transpose(2, 0, 1)  # (n, T n) -> (T, n, n)
        return lv.ravel(), g.T, H  # g: (n, T) -> (T, n)

    def expansion_terminal(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Terminal cost, gradient and Hessian at z."""
        lT, gT, HT = self.terminal(z, self.p)
        return float(lT.item()), gT.ravel(), HT


def ilqr(
    ocp: OCP,
    model: DiscreteModel,
    x0: np.ndarray,
    p: np.ndarray | None = None,
    *,
    us0: np.ndarray | None = None,
    xs0: np.ndarray | None = None,
    K0: np.ndarray | None = None,
    config: ILQRConfig | None = None,
    callback: Callable[[int, float, float], None] | None = None,
) -> ILQRResult:
    """Solve `ocp` from x0 by iLQR.

    Warm starts: `us0` (T, nu) controls; with a reference `xs0` (T + 1, nx) and gains `K0`
    (T, nu, nx) or (nu, nx), the first rollout is closed-loop, u_t = us0_t + K0_t (x_t - xs0_t),
    so an open-loop-unstable guess (an arm falling off its path) still starts near the path.
    """
    cfg = config or ILQRConfig()
    if ocp.terminal_constraint is not None:
        raise ValueError("iLQR takes no terminal equality constraint; use the IPOPT transcriptions")
    x0 = ocp.check_x0(x0)
    p = ocp.check_params(p)
    T, nx, nu = ocp.T, ocp.nx, ocp.nu
    lo, hi = ocp.u_lower, ocp.u_upper
    costs = CostDerivatives(ocp, p, cfg.state_bound_weight, gauss_newton=cfg.hessian == "gauss_newton")
    aug = costs.augmented
    nz = costs.nz
    us = np.zeros((T, nu)) if us0 is None else np.clip(np.asarray(us0, dtype=np.float64), lo, hi)
    if us.shape != (T, nu):
        raise ValueError(f"us0 has shape {us.shape}, expected ({T}, {nu})")
    t0 = time.perf_counter()

    def augment(xs_: np.ndarray, us_: np.ndarray) -> np.ndarray:
        """(..., T + 1, nx) -> (..., T + 1, nz): the state with the previous control appended."""
        if not aug:
            return xs_
        prev = np.concatenate([np.zeros((*us_.shape[:-2], 1, nu)), us_], axis=-2)  # u_{-1} is unused
        return np.concatenate([xs_, prev], axis=-1)

    zero_prev = np.zeros((T, nu, nu))
    if xs0 is not None:  # the first rollout is closed-loop about the guess
        xs0 = np.asarray(xs0, dtype=np.float64)
        if xs0.shape != (T + 1, nx):
            raise ValueError(f"xs0 has shape {xs0.shape}, expected ({T + 1}, {nx})")
        Kfb = np.zeros((T, nu, nx)) if K0 is None else np.broadcast_to(np.asarray(K0, dtype=np.float64), (T, nu, nx))
        law0 = FeedbackLaw(us, xs0, np.zeros((T, nu)), Kfb, zero_prev, lo, hi)
    else:
        law0 = FeedbackLaw(us, np.zeros((T, nx)), np.zeros((T, nu)), np.zeros((T, nu, nx)), zero_prev, lo, hi)
    xs, us = model.rollout(x0, law0, 0.0)
    J = costs.total(augment(xs, us), us) if np.all(np.isfinite(xs)) else np.inf
    mu = cfg.mu_init
    K = np.zeros((T, nu, nz))
    k = np.zeros((T, nu))
    hist, mus = [J], [mu]
    nonpd = 0
    status, message = Status.MAX_ITER, f"iteration limit ({cfg.max_iter}) reached"
    it = 0
    alphas = np.asarray(cfg.line_search, dtype=np.float64)
    if not np.isfinite(J):
        status, message = Status.NAN, "the initial rollout is not finite"
        it = cfg.max_iter
    while it < cfg.max_iter:
        it += 1
        zs = augment(xs, us)
        Fx, Fu = model.linearize(xs, us)
        if aug:  # z = [x; u_prev], z' = [F(x, u); u]
            Zx = np.zeros((T, nz, nz))
            Zx[:, :nx, :nx] = Fx
            Zu = np.zeros((T, nz, nu))
            Zu[:, :nx] = Fu
            Zu[:, nx:] = np.eye(nu)
            Fx, Fu = Zx, Zu
        g, H, gT, HT = costs.derivatives(zs, us)
        if cfg.convexify and not costs.psd:
            H, HT = psd_projection(H), psd_projection(HT[None])[0]
        Fx, Fu = np.ascontiguousarray(Fx, dtype=np.float64), np.ascontiguousarray(Fu, dtype=np.float64)
        FuT = Fu.transpose(0, 2, 1)
        BtB, BtA = FuT @ Fu, FuT @ Fx  # the regulariser's terms, mu B'B and mu B'A
        # --- backward pass (repeated with a larger mu until Q_uu is positive definite) ---
        parts = [np.ascontiguousarray(a) for a in (g[:, :nz], g[:, nz:], H[:, :nz, :nz], H[:, nz:, nz:],
                                                   H[:, nz:, :nz])]
        while True:
            ok, dV0, dV1 = _riccati(Fx, Fu, *parts, gT, HT, BtB, BtA,  # type: ignore[call-arg]
                                    np.ascontiguousarray(us), lo, hi, k, K, mu)
            if ok:
                break
            nonpd += 1
            mu = max(mu * cfg.mu_factor, cfg.mu_min)
            if mu > cfg.mu_max:
                break
        if not ok:
            status = Status.FAILED
            message = (f"backward pass not positive definite even with regularisation mu = {mu:.1e} > mu_max "
                       f"({nonpd} non-PD events)")
            break
        # --- forward pass with line search, one compiled rollout per step size: on the crocoddyl
        # benchmark about 3 are tried per iteration, and on the Panda a rollout costs ~0.6 ms ---
        law = FeedbackLaw(us, xs, k, K[:, :, :nx], K[:, :, nx:] if aug else zero_prev, lo, hi)
        accepted = False
        for alpha in alphas:
            xn, un = model.rollout(x0, law, float(alpha))
            Jn = costs.total(augment(xn, un), un) if np.all(np.isfinite(xn)) else np.inf
            if not np.isfinite(Jn):
                continue
            expected = -(alpha * dV0 + alpha**2 * dV1)
            if expected <= 0:
                accepted = bool(Jn < J)
            else:
                accepted = bool((J - Jn) / expected > cfg.armijo)
            if accepted:
                break
        if accepted:
            rel = (J - Jn) / max(abs(J), 1e-12)
            xs, us, J = xn, un, Jn
            mu = max(mu / cfg.mu_factor, cfg.mu_min)
            hist.append(J)
            mus.append(mu)
            if callback is not None:
                callback(it, J, mu)
            if rel < cfg.tol:
                status, message = Status.SUCCESS, f"converged: relative cost decrease {rel:.1e} < tol {cfg.tol:.0e}"
                break
        else:
            if max(abs(dV0), abs(dV1)) < cfg.tol * max(abs(J), 1e-12):
                status, message = Status.SUCCESS, "converged: no further decrease is predicted"
                break
            mu = max(mu * cfg.mu_factor, cfg.mu_min)
            mus.append(mu)
            if mu > cfg.mu_max:
                status, message = Status.FAILED, f"line search failed with mu = {mu:.1e} > mu_max"
                break
    wall = time.perf_counter() - t0  # the final costing below is reporting, as in `Solver.solve`
    viol = float(np.max(np.maximum(ocp.x_lower - xs, xs - ocp.x_upper), initial=0.0))
    K_x = K[:, :, :nx]  # feedback on the physical state (the augmented part is the previous control)
    return ILQRResult(xs, us, K_x, k, float(ocp.cost(xs, us, p)) if np.isfinite(J) else float("nan"), status,
                      message, it, wall, hist, mus, nonpd, max(viol, 0.0))
