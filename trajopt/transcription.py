"""Direct transcriptions of an `OCP` into a nonlinear program (casadi SX, stage-wise ordering).

multiple shooting  variables [x_0, u_0, x_1, u_1, ..., x_T]; constraints x_0 = x0 and the gaps
                   x_{k+1} - F(x_k, u_k) = 0, F the discrete map (for the arms, MuJoCo's RK4
                   substeps, so a feasible plan is exactly what the simulator does).
collocation        Hermite-Simpson (separated form) with the control held over each interval,
                   as the simulator holds it: variables [x_0, x_m0, u_0, x_1, ...];
                   x_mk = (x_k + x_k+1)/2 + h/8 (f_k - f_k+1),
                   x_k+1 - x_k = h/6 (f_k + 4 f_mk + f_k+1), f = xdot(x, u_k).
                   It integrates the continuous dynamics at the control step, not the
                   simulator's substeps, so its plans drift slightly when replayed.

Parameters of the NLP: [x0; p] (initial state and the OCP's parameters), so one transcription
solves every start and target. The problem is built from MX symbols with the dynamics and cost
functions `map`ped over the horizon: inlining the whole horizon into one SX graph made the
Panda's exact Hessian too large to build (the process ran out of memory).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from trajopt.ocp import OCP

METHODS = ("multiple_shooting", "collocation")


@dataclass
class Transcription:
    ocp: OCP
    method: str
    nlp: dict
    """{'x': w, 'p': [x0; p], 'f': cost, 'g': constraints}."""
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    x_index: np.ndarray
    """Indices of x_0..x_T in w, (T + 1, nx)."""
    u_index: np.ndarray
    """Indices of u_0..u_{T-1} in w, (T, nu)."""
    m_index: np.ndarray | None
    """Collocation midpoints' indices, (T, nx)."""
    n_dynamics: int
    """Number of dynamics equality constraints (the 'defects')."""
    defect_slice: slice

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = np.asarray(w).ravel()
        return w[self.x_index], w[self.u_index]

    def pack(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        """An initial guess from states (T + 1, nx) and controls (T, nu); midpoints are averaged."""
        w = np.zeros(len(self.lbw))
        w[self.x_index] = xs
        w[self.u_index] = us
        if self.m_index is not None:
            w[self.m_index] = 0.5 * (xs[:-1] + xs[1:])
        return w


def _layout(ocp: OCP, collocation: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """Stage-wise indices [x_0, (x_m0,) u_0, x_1, ...] and the variable bounds."""
    nx, nu, T = ocp.nx, ocp.nu, ocp.T
    x_idx = np.zeros((T + 1, nx), dtype=np.int64)
    u_idx = np.zeros((T, nu), dtype=np.int64)
    m_idx = np.zeros((T, nx), dtype=np.int64) if collocation else None
    lo: list[np.ndarray] = []
    hi: list[np.ndarray] = []
    offset = 0

    def take(n: int, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        nonlocal offset
        lo.append(lower)
        hi.append(upper)
        idx = np.arange(offset, offset + n)
        offset += n
        return idx

    for k in range(T + 1):
        x_idx[k] = take(nx, ocp.x_lower, ocp.x_upper)
        if k == T:
            break
        if m_idx is not None:
            m_idx[k] = take(nx, ocp.x_lower, ocp.x_upper)
        u_idx[k] = take(nu, ocp.u_lower, ocp.u_upper)
    return x_idx, u_idx, m_idx, np.concatenate(lo), np.concatenate(hi)


def _gather(w: ca.MX, idx: np.ndarray) -> ca.MX:
    """Columns w[idx[k]] stacked as a (n, K) matrix."""
    return ca.horzcat(*[w[[int(i) for i in row]] for row in idx])


def transcribe(ocp: OCP, method: str = "multiple_shooting") -> Transcription:
    """Build the NLP with MX symbols; the dynamics and costs are `map`ped function calls, so their
    derivatives come from each function's own (SX) derivative, not from one inlined graph."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if method == "collocation" and ocp.continuous is None:
        raise ValueError("collocation needs the continuous dynamics (OCP.continuous)")
    nx, T = ocp.nx, ocp.T
    x_idx, u_idx, m_idx, lbw, ubw = _layout(ocp, method == "collocation")
    w = ca.MX.sym("w", len(lbw))
    x0p = ca.MX.sym("x0", nx)
    pp = ca.MX.sym("p", ocp.n_params)
    X = _gather(w, x_idx)  # (nx, T + 1)
    U = _gather(w, u_idx)  # (nu, T)
    g: list[ca.MX] = [X[:, 0] - x0p]
    if method == "multiple_shooting":
        gaps = X[:, 1:] - ocp.discrete.map(T)(X[:, :T], U)
        g.extend(gaps[:, k] for k in range(T))
    else:
        assert ocp.continuous is not None and m_idx is not None
        Mid = _gather(w, m_idx)
        f = ocp.continuous.map(T)
        fk, fk1, fm = f(X[:, :T], U), f(X[:, 1:], U), f(Mid, U)
        h = ocp.dt
        mid_err = Mid - (0.5 * (X[:, :T] + X[:, 1:]) + h / 8.0 * (fk - fk1))
        simpson = X[:, 1:] - X[:, :T] - h / 6.0 * (fk + 4.0 * fm + fk1)
        for k in range(T):
            g.extend([mid_err[:, k], simpson[:, k]])
    n_dyn = nx * T * (1 if method == "multiple_shooting" else 2)
    if ocp.terminal_constraint is not None:
        g.append(ocp.terminal_constraint(X[:, T], pp))
    P = ca.repmat(pp, 1, T)
    cost = ca.MX(0)
    for term in ocp.running:
        cost += term.weight * ca.sum2(term.fn.map(T)(X[:, :T], U, P))
    if T > 1:
        for term in ocp.transitions:
            cost += term.weight * ca.sum2(term.fn.map(T - 1)(U[:, : T - 1], U[:, 1:], P[:, : T - 1]))
    for term in ocp.terminal:
        cost += term.weight * term.fn(X[:, T], pp)
    gv = ca.vertcat(*g)
    ng = int(gv.numel())
    return Transcription(
        ocp=ocp, method=method,
        nlp={"x": w, "p": ca.vertcat(x0p, pp), "f": cost, "g": gv},
        lbw=lbw, ubw=ubw, lbg=np.zeros(ng), ubg=np.zeros(ng),
        x_index=x_idx, u_index=u_idx, m_index=m_idx, n_dynamics=n_dyn, defect_slice=slice(nx, nx + n_dyn),
    )
