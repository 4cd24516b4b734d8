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
import numpy as np

from trajopt.ocp import OCP
from trajopt.solve import Status


class DiscreteModel(Protocol):
    """x_{t+1} = F(x_t, u_t) with Jacobians, for iLQR."""

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F_x (T, nx, nx), F_u (T, nx, nu) at (xs[t], us[t]), t < T."""
        ...


class CasadiDiscrete:
    """Dynamics from a casadi.Function F(x, u); Jacobians of all steps in one mapped call."""

    def __init__(self, F: ca.Function) -> None:
        self.F = F
        nx, nu = F.size1_in(0), F.size1_in(1)
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        J = ca.jacobian(F(x, u), ca.vertcat(x, u))
        self.J = ca.Function("FJ", [x, u], [J])
        self.nx, self.nu = nx, nu
        self._maps: dict[int, ca.Function] = {}

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.asarray(self.F(x, u)).ravel()

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        T = len(us)
        if T not in self._maps:
            self._maps[T] = self.J.map(T)
        # The map concatenates the T Jacobians horizontally: (nx, T (nx + nu)).
        J = np.asarray(self._maps[T](xs[:T].T, us.T)).reshape(self.nx, self.nx + self.nu, T, order="F")
        J = J.transpose(2, 0, 1)
        return J[:, :, : self.nx], J[:, :, self.nx :]


class PinocchioDiscrete:
    """Dynamics from `trajopt.robot.PinocchioRK4` (analytic ABA derivatives, chain rule in numpy)."""

    def __init__(self, rk4: object) -> None:
        self.rk4 = rk4

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.rk4.step(x, u)  # type: ignore[attr-defined]

    def linearize(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out = [self.rk4.step_with_jacobians(xs[t], us[t]) for t in range(len(us))]  # type: ignore[attr-defined]
        return np.stack([o[1] for o in out]), np.stack([o[2] for o in out])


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
    convexify: bool = True
    """Project each step's cost Hessian onto the positive semi-definite cone (clip negative
    eigenvalues): the end-effector distance's Hessian carries indefinite curvature of the forward
    kinematics, which otherwise makes most backward passes non-positive-definite."""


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


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray,
           max_iter: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """min 1/2 x'Hx + g'x s.t. lo <= x <= hi by projected Newton.

    Returns (x, free mask, Cholesky factor of H on the free set or None if not positive definite).
    """
    n = len(g)
    free = np.ones(n, dtype=bool)
    L: np.ndarray | None = None
    try:  # the unconstrained minimiser, when it is feasible, is the answer
        L = np.linalg.cholesky(H)
        x = -np.linalg.solve(L.T, np.linalg.solve(L, g))
        if np.all(x >= lo) and np.all(x <= hi):
            return x, free, L
    except np.linalg.LinAlgError:
        pass
    x = np.clip(x0, lo, hi)
    value = lambda z: 0.5 * z @ H @ z + g @ z  # noqa: E731
    for _ in range(max_iter):
        grad = g + H @ x
        clamped = ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))
        free = ~clamped
        if not free.any():
            return x, free, None
        try:
            L = np.linalg.cholesky(H[np.ix_(free, free)])
        except np.linalg.LinAlgError:
            return x, free, None
        dx = np.zeros(n)
        dx[free] = -np.linalg.solve(L.T, np.linalg.solve(L, grad[free]))
        step, v0 = 1.0, value(x)
        while True:
            xn = np.clip(x + step * dx, lo, hi)
            if value(xn) <= v0 + 0.1 * grad @ (xn - x) or step < 1e-8:
                break
            step *= 0.5
        done = np.max(np.abs(xn - x)) < 1e-12
        x = xn
        if done:
            break
    grad = g + H @ x
    free = ~(((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0)))
    try:
        L = np.linalg.cholesky(H[np.ix_(free, free)]) if free.any() else None
    except np.linalg.LinAlgError:
        L = None
    return x, free, L


class CostDerivatives:
    """Running/terminal costs and their derivatives as mapped casadi.Functions (state possibly
    augmented with the previous control for transition terms, plus the state-bound penalty)."""

    def __init__(self, ocp: OCP, p: np.ndarray, bound_weight: float) -> None:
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
        H, grad = ca.hessian(run, zu)
        self.running = ca.Function("l", [z, u, pp, on], [run, grad, H]).map(ocp.T)
        Ht, gt = ca.hessian(term, z)
        self.terminal = ca.Function("lT", [z, pp], [term, gt, Ht])
        self.value = ca.Function("lsum", [z, u, pp, on], [run]).map(ocp.T)
        self.nz, self.nu, self.T, self.p = nz, nu, ocp.T, p
        self.on = np.ones(ocp.T)
        self.on[0] = 0.0  # no transition term before the first control

    def total(self, zs: np.ndarray, us: np.ndarray) -> float:
        P = np.tile(self.p[:, None], (1, self.T))
        run = float(np.sum(np.asarray(self.value(zs[:-1].T, us.T, P, self.on))))
        return run + float(self.terminal(zs[-1], self.p)[0])

    def derivatives(self, zs: np.ndarray, us: np.ndarray):
        """Gradients and Hessians along (zs, us): g (T, n), H (T, n, n), gT, HT."""
        return self.expansion(zs, us)[1:3] + self.expansion_terminal(zs[-1])[1:]

    def expansion(self, zs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Running costs l (T,), gradients g (T, n) and Hessians H (T, n, n) along (zs, us)."""
        P = np.tile(self.p[:, None], (1, self.T))
        lv, g, H = self.running(zs[:-1].T, us.T, P, self.on)
        n = self.nz + self.nu
        H = np.asarray(H).reshape(n, n, self.T, order="F").transpose(2, 0, 1)  # (n, T n) -> (T, n, n)
        return np.asarray(lv).ravel(), np.asarray(g).T, H  # g: (n, T) -> (T, n)

    def expansion_terminal(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Terminal cost, gradient and Hessian at z."""
        lT, gT, HT = self.terminal(z, self.p)
        return float(lT), np.asarray(gT).ravel(), np.asarray(HT)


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
    costs = CostDerivatives(ocp, p, cfg.state_bound_weight)
    aug = costs.augmented
    nz = costs.nz
    us = np.zeros((T, nu)) if us0 is None else np.clip(np.asarray(us0, dtype=np.float64), lo, hi)
    if us.shape != (T, nu):
        raise ValueError(f"us0 has shape {us.shape}, expected ({T}, {nu})")
    t0 = time.perf_counter()

    def simulate(us_: np.ndarray) -> np.ndarray:
        xs_ = np.empty((T + 1, nx))
        xs_[0] = x0
        for t in range(T):
            xs_[t + 1] = model.step(xs_[t], us_[t])
        return xs_

    def augment(xs_: np.ndarray, us_: np.ndarray) -> np.ndarray:
        if not aug:
            return xs_
        prev = np.vstack([np.zeros((1, nu)), us_])  # u_{-1} is unused (its term is off at t = 0)
        return np.hstack([xs_, prev[: T + 1]])

    if xs0 is not None:
        xs0 = np.asarray(xs0, dtype=np.float64)
        if xs0.shape != (T + 1, nx):
            raise ValueError(f"xs0 has shape {xs0.shape}, expected ({T + 1}, {nx})")
        Kfb = np.zeros((T, nu, nx)) if K0 is None else np.broadcast_to(np.asarray(K0, dtype=np.float64), (T, nu, nx))
        xs = np.empty((T + 1, nx))
        xs[0] = x0
        for t in range(T):
            us[t] = np.clip(us[t] + Kfb[t] @ (xs[t] - xs0[t]), lo, hi)
            xs[t + 1] = model.step(xs[t], us[t])
    else:
        xs = simulate(us)
    J = costs.total(augment(xs, us), us) if np.all(np.isfinite(xs)) else np.inf
    mu = cfg.mu_init
    K = np.zeros((T, nu, nz))
    k = np.zeros((T, nu))
    hist, mus = [J], [mu]
    nonpd = 0
    status, message = Status.MAX_ITER, f"iteration limit ({cfg.max_iter}) reached"
    it = 0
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
        if cfg.convexify:
            H, HT = psd_projection(H), psd_projection(HT[None])[0]
        # --- backward pass (repeated with a larger mu until Q_uu is positive definite) ---
        while True:
            Vx, Vxx = gT.copy(), HT.copy()
            dV = np.zeros(2)
            ok = True
            for t in range(T - 1, -1, -1):
                lx, lu = g[t, :nz], g[t, nz:]
                lxx, luu, lux = H[t, :nz, :nz], H[t, nz:, nz:], H[t, nz:, :nz]
                A, B = Fx[t], Fu[t]
                Qx = lx + A.T @ Vx
                Qu = lu + B.T @ Vx
                Qxx = lxx + A.T @ Vxx @ A
                Vreg = Vxx + mu * np.eye(nz)
                Quu = luu + B.T @ Vreg @ B
                Qux = lux + B.T @ Vreg @ A
                kt, free, L = box_qp(Quu, Qu, lo - us[t], hi - us[t], k[t])
                if L is None and free.any():
                    ok = False
                    break
                Kt = np.zeros((nu, nz))
                if free.any():
                    assert L is not None
                    Kt[free] = -np.linalg.solve(L.T, np.linalg.solve(L, Qux[free]))
                k[t], K[t] = kt, Kt
                Quu_raw = luu + B.T @ Vxx @ B
                Qux_raw = lux + B.T @ Vxx @ A
                dV += np.array([kt @ Qu, 0.5 * kt @ Quu_raw @ kt])
                Vx = Qx + Kt.T @ Quu_raw @ kt + Kt.T @ Qu + Qux_raw.T @ kt
                Vxx = Qxx + Kt.T @ Quu_raw @ Kt + Kt.T @ Qux_raw + Qux_raw.T @ Kt
                Vxx = 0.5 * (Vxx + Vxx.T)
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
        # --- forward pass with line search ---
        accepted = False
        for alpha in cfg.line_search:
            xn = np.empty((T + 1, nx))
            un = np.empty((T, nu))
            xn[0] = x0
            zn_prev = np.zeros(nu)
            for t in range(T):
                z_t = np.concatenate([xn[t], zn_prev]) if aug else xn[t]
                un[t] = np.clip(us[t] + alpha * k[t] + K[t] @ (z_t - zs[t]), lo, hi)
                xn[t + 1] = model.step(xn[t], un[t])
                zn_prev = un[t]
            if not np.all(np.isfinite(xn)):
                continue
            Jn = costs.total(augment(xn, un), un)
            expected = -(alpha * dV[0] + alpha**2 * dV[1])
            if expected <= 0:
                if Jn < J:
                    accepted = True
            elif (J - Jn) / expected > cfg.armijo:
                accepted = True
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
            if max(abs(dV[0]), abs(dV[1])) < cfg.tol * max(abs(J), 1e-12):
                status, message = Status.SUCCESS, "converged: no further decrease is predicted"
                break
            mu = max(mu * cfg.mu_factor, cfg.mu_min)
            mus.append(mu)
            if mu > cfg.mu_max:
                status, message = Status.FAILED, f"line search failed with mu = {mu:.1e} > mu_max"
                break
    viol = float(np.max(np.maximum(ocp.x_lower - xs, xs - ocp.x_upper), initial=0.0))
    K_x = K[:, :, :nx]  # feedback on the physical state (the augmented part is the previous control)
    return ILQRResult(xs, us, K_x, k, float(ocp.cost(xs, us, p)) if np.isfinite(J) else float("nan"), status,
                      message, it, time.perf_counter() - t0, hist, mus, nonpd, max(viol, 0.0))
