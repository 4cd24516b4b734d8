"""The control-limited Riccati recursion: one backward pass for every linear-quadratic problem in
the suite (time-varying LQR tracking, the exact LQR optimum, iLQR's backward pass, the guided
policy search C-step).

Problem, in deviations from a nominal trajectory, t = 0..T-1:

    x_{t+1} = A_t x_t + B_t u_t + d_t                         (d_t: the nominal's defect)
    cost    sum_t gamma^t [1/2 x'H^xx_t x + u'H^ux_t x + 1/2 u'H^uu_t u + g^x_t'x + g^u_t'u]
            + gamma^T [1/2 x'H_T x + g_T'x]
    bounds  lo_t <= u_t <= hi_t

Backward pass from V_T = (H_T, g_T), for t = T-1..0 (Tassa, Mansard & Todorov 2014):

    v'  = gamma (V_x + V_xx d_t),   V'' = gamma V_xx
    Q_x = g^x + A'v',   Q_u = g^u + B'v',   Q_xx = H^xx + A'V''A,
    Q_uu = H^uu + B'V''B,   Q_ux = H^ux + B'V''A
    k   = argmin_{lo <= k <= hi} 1/2 k'(Q_uu + mu B'B)k + Q_u'k       (box QP, projected Newton)
    K   = -(Q_uu + mu B'B)_ff^-1 (Q_ux + mu B'A)_f on the free controls, 0 on the clamped ones
    V_x = Q_x + K'(Q_uu k + Q_u) + Q_ux'k,   V_xx = Q_xx + K'Q_uu K + K'Q_ux + Q_ux'K

and the predicted change of the cost for a step alpha k is alpha dV_0 + alpha^2 dV_1 with
dV_0 = sum_t k'Q_u, dV_1 = sum_t 1/2 k'Q_uu k. `mu` is the state-space regularisation of
Tassa et al. 2012 (it shapes the step, not the value function). Without bounds (infinite lo, hi)
the box QP is the unconstrained minimiser and this is the plain LQR recursion, which is how
`tvlqr` and `LQRProblem.riccati_gains` use it.

The loop is compiled with numba: it is T steps of small matrix products and a box QP each,
whose Python overhead would otherwise exceed the arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

BOX_QP_ITERATIONS = 100
"""Projected-Newton iterations per backward step's box QP (`box_qp`'s default). The pass hands
them over as an int64, the type a Python caller's int has, so the compiled QP serves both."""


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
def _box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray, max_iter: int | np.int64):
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
def _pass(A, B, d, Hxx, Huu, Hux, gx, gu, HT, gT, lo, hi, k, mu, BtB, BtA, gamma):
    """The backward pass of the module docstring; k (T, nu) is the box QP's warm start and is
    overwritten. Returns (t_fail or -1, K, Vxx, Vx, Quu, free, dV0, dV1)."""
    T, nx, nu = B.shape
    K = np.zeros((T, nu, nx))
    Vxx_all = np.empty((T + 1, nx, nx))
    Vx_all = np.empty((T + 1, nx))
    Quu_all = np.empty((T, nu, nu))
    free_all = np.zeros((T, nu), dtype=np.bool_)
    Vx, Vxx = gT.copy(), HT.copy()
    Vxx_all[T], Vx_all[T] = Vxx, Vx
    dV0, dV1 = 0.0, 0.0
    defects, discounted = np.any(d != 0.0), gamma != 1.0  # iLQR's passes have neither
    for t in range(T - 1, -1, -1):
        At, Bt = A[t], B[t]
        vn = Vx + Vxx @ d[t] if defects else Vx
        Vn = Vxx
        if discounted:
            vn = gamma * vn
            Vn = gamma * Vxx
        VA = Vn @ At
        Qx = gx[t] + At.T @ vn
        Qu = gu[t] + Bt.T @ vn
        Qxx = Hxx[t] + At.T @ VA
        Quu_raw = Huu[t] + Bt.T @ (Vn @ Bt)
        Qux_raw = Hux[t] + Bt.T @ VA
        Quu = Quu_raw + mu * BtB[t]
        Qux = Qux_raw + mu * BtA[t]
        kt, free, L, ok = _box_qp(Quu, Qu, lo[t], hi[t], k[t].copy(), np.int64(BOX_QP_ITERATIONS))
        if not ok:
            return t, K, Vxx_all, Vx_all, Quu_all, free_all, dV0, dV1
        Kt = _free_gains(L, free, Qux)
        k[t] = kt
        K[t] = Kt
        Quu_all[t] = Quu_raw
        free_all[t] = free
        Qk = Quu_raw @ kt
        dV0 += kt @ Qu
        dV1 += 0.5 * (kt @ Qk)
        Vx = Qx + Kt.T @ (Qk + Qu) + Qux_raw.T @ kt
        Vxx = Qxx + Kt.T @ (Quu_raw @ Kt) + Kt.T @ Qux_raw + Qux_raw.T @ Kt
        Vxx = 0.5 * (Vxx + Vxx.T)
        Vxx_all[t], Vx_all[t] = Vxx, Vx
    return -1, K, Vxx_all, Vx_all, Quu_all, free_all, dV0, dV1


@dataclass(frozen=True)
class RiccatiSolution:
    """The result of one backward pass. Shapes: K (T, nu, nx), k (T, nu), Vxx (T + 1, nx, nx),
    Vx (T + 1, nx), Quu (T, nu, nu), free (T, nu)."""

    ok: bool
    """False when Q_uu (regularised, on the free controls) was not positive definite at `failed_at`."""
    failed_at: int
    """The step where the pass stopped (-1 when it completed)."""
    K: np.ndarray
    """Feedback gains: u = k + K x in deviation coordinates (zero rows for clamped controls)."""
    k: np.ndarray
    """Feedforward terms (the box QP's solutions)."""
    Vxx: np.ndarray
    """Cost-to-go Hessians, V_t(x) = 1/2 x'Vxx_t x + Vx_t'x + const."""
    Vx: np.ndarray
    Quu: np.ndarray
    """Q_uu at each step (without the regulariser)."""
    free: np.ndarray
    """Controls not clamped at a bound by the box QP, (T, nu) bool."""
    expected_change: tuple[float, float]
    """(dV_0, dV_1): a step alpha k changes the cost by about alpha dV_0 + alpha^2 dV_1."""


def _kernel(a: Any) -> np.ndarray:
    """float64, C-contiguous and writable: the one array type the compiled kernels see. A read-only
    array (a frozen field, a broadcast view) is another numba type, so another compilation of
    `_pass` on a fresh checkout; a copy is far cheaper."""
    arr = np.ascontiguousarray(a, dtype=np.float64)
    return arr if arr.flags.writeable else arr.copy()


def _stack(a: np.ndarray | None, shape: tuple[int, ...], name: str) -> np.ndarray:
    """A per-step array (T, ...) from a constant (...) or a stack, float64, contiguous, writable."""
    if a is None:
        return np.zeros(shape)
    if (isinstance(a, np.ndarray) and a.shape == shape and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.writeable):
        return a  # the common case, without a copy (iLQR calls this every iteration)
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape == shape[1:]:
        arr = np.broadcast_to(arr, shape)
    if arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape} or {shape[1:]}")
    return _kernel(arr)


def riccati(
    A: np.ndarray,
    B: np.ndarray,
    Hxx: np.ndarray,
    Huu: np.ndarray,
    HT: np.ndarray,
    *,
    Hux: np.ndarray | None = None,
    gx: np.ndarray | None = None,
    gu: np.ndarray | None = None,
    gT: np.ndarray | None = None,
    d: np.ndarray | None = None,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    k0: np.ndarray | None = None,
    mu: float = 0.0,
    BtB: np.ndarray | None = None,
    BtA: np.ndarray | None = None,
    gamma: float = 1.0,
) -> RiccatiSolution:
    """One control-limited Riccati backward pass (module docstring).

    Shapes: A (T, nx, nx), B (T, nx, nu); the cost blocks Hxx (nx, nx), Huu (nu, nu), Hux
    (nu, nx), gx (nx,), gu (nu,), the defects d (nx,) and the bounds lower, upper (nu,) are
    constant or stacked over T; HT (nx, nx), gT (nx,). Missing linear terms, defects and cross
    terms are zero, missing bounds infinite. `k0` (T, nu) warm-starts the box QPs. With mu > 0,
    B'B and B'A may be passed precomputed (iLQR reuses them across regularisation retries).
    """
    A, B = _kernel(A), _kernel(B)
    if A.ndim != 3 or B.ndim != 3 or A.shape[:2] != B.shape[:2] or A.shape[1] != A.shape[2]:
        raise ValueError(f"A must be (T, nx, nx) and B (T, nx, nu), got {A.shape} and {B.shape}")
    T, nx, nu = B.shape
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    if mu < 0:
        raise ValueError(f"the regulariser mu must be non-negative, got {mu}")
    if mu > 0 and (BtB is None or BtA is None):
        Bt = B.transpose(0, 2, 1)
        BtB, BtA = Bt @ B, Bt @ A
    lo = _stack(np.full(nu, -np.inf) if lower is None else lower, (T, nu), "lower")
    hi = _stack(np.full(nu, np.inf) if upper is None else upper, (T, nu), "upper")
    if np.any(lo > hi):
        raise ValueError("lower bounds must not exceed upper bounds")
    k = _stack(k0, (T, nu), "k0").copy()
    t_fail, K, Vxx, Vx, Quu, free, dV0, dV1 = _pass(
        A, B, _stack(d, (T, nx), "d"), _stack(Hxx, (T, nx, nx), "Hxx"), _stack(Huu, (T, nu, nu), "Huu"),
        _stack(Hux, (T, nu, nx), "Hux"), _stack(gx, (T, nx), "gx"), _stack(gu, (T, nu), "gu"),
        _kernel(HT), _stack(gT, (1, nx), "gT")[0].copy(), lo, hi, k, float(mu),
        _stack(BtB, (T, nu, nu), "BtB"), _stack(BtA, (T, nu, nx), "BtA"), float(gamma))
    return RiccatiSolution(t_fail < 0, int(t_fail), K, k, Vxx, Vx, Quu, free, (float(dV0), float(dV1)))


def compiled_signatures() -> dict[str, int]:
    """How many argument types each compiled kernel of this module has been compiled (or loaded
    from numba's cache) for in this process: a diagnostic. `_kernel` keeps it at one at most, so a
    fresh checkout compiles each kernel once (a kernel only `_pass` calls shows none when the pass
    comes from the cache, which holds it inside the pass)."""
    kernels = (_cholesky, _cho_solve, _free_set, _free_cholesky, _box_qp, _free_gains, _pass)
    return {k.py_func.__name__: len(k.signatures) for k in kernels}


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray,
           max_iter: int = BOX_QP_ITERATIONS) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """min 1/2 x'Hx + g'x s.t. lo <= x <= hi by projected Newton (the QP of each backward step).

    Returns (x, free mask, Cholesky factor of H on the free set or None if not positive definite).
    """
    n = len(g)
    x, free, L, ok = _box_qp(_kernel(H), _kernel(g), _kernel(np.broadcast_to(lo, (n,))),
                             _kernel(np.broadcast_to(hi, (n,))), _kernel(x0), int(max_iter))
    nf = int(free.sum())
    return x, free, (L[:nf, :nf].copy() if ok and nf else None)
