"""Time-varying linear-Gaussian controllers and dynamics: the maths guided policy search runs on.

    dynamics    x_{t+1} ~ N(Fx_t x_t + Fu_t u_t + f_t, Sd_t)
    controller  u_t ~ N(K_t x_t + k_t, S_t)

Exact Gaussian propagation of the state-action marginals, the expected KL between two
controllers under those marginals, the maximum-entropy LQR backward pass for a quadratic cost
(its Gaussian optimum has covariance Q_uu^-1), and the KL-constrained step

    min_p E_p[l(x, u)]  s.t.  sum_t E_p[ KL(p(u|x_t) || q(u|x_t)) ] <= epsilon

solved through the dual: for eta > 0 the minimiser of E_p[l/eta - log q(u|x)] - H(p) is the
max-entropy LQR controller of the cost l/eta - log q, and eta is found by bisection in log space
so that the KL equals epsilon (Montgomery & Levine 2016, section 4; Levine & Abbeel 2014).
When Q_uu is not positive definite the pass is repeated with a larger damping on Q_uu, and the
number of such repairs is reported, not hidden.

Shapes: x (nx,), u (nu,); per-step arrays have a leading T.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numba
import numpy as np

if TYPE_CHECKING:  # scikit-learn takes a second to import; only fitting a prior needs it
    from sklearn.mixture import GaussianMixture

from policysearch.control import riccati


@dataclass(frozen=True)
class LinearGaussianController:
    K: np.ndarray
    """(T, nu, nx)."""
    k: np.ndarray
    """(T, nu)."""
    cov: np.ndarray
    """(T, nu, nu), positive definite."""

    def __post_init__(self) -> None:
        T, nu, _ = self.K.shape
        if self.k.shape != (T, nu) or self.cov.shape != (T, nu, nu):
            raise ValueError(f"controller shapes disagree: K {self.K.shape}, k {self.k.shape}, cov {self.cov.shape}")

    @property
    def T(self) -> int:
        return int(self.K.shape[0])

    @property
    def precision(self) -> np.ndarray:
        return np.linalg.inv(self.cov)


@dataclass(frozen=True)
class LinearGaussianDynamics:
    Fx: np.ndarray
    """(T, nx, nx)."""
    Fu: np.ndarray
    """(T, nx, nu)."""
    f: np.ndarray
    """(T, nx) offset."""
    noise: np.ndarray
    """(T, nx, nx) covariance."""


@dataclass(frozen=True)
class Marginals:
    x_mean: np.ndarray
    """(T + 1, nx)."""
    x_cov: np.ndarray
    """(T + 1, nx, nx)."""
    u_mean: np.ndarray
    """(T, nu)."""
    xu_cov: np.ndarray
    """(T, nx + nu, nx + nu): joint covariance of (x_t, u_t)."""


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


# --- The C-step's inner loops, compiled with numba: each KL-constrained step runs a dozen or so
# dual evaluations of (backward pass, forward marginals, expected KL) over the horizon, per
# condition and iteration, each a loop of small matrix products. ---


@numba.njit(cache=True)
def _forward(Fx, Fu, f, noise, K, k, cov, x0_mean, x0_cov):
    T, nu, nx = K.shape
    xm = np.empty((T + 1, nx))
    xc = np.empty((T + 1, nx, nx))
    um = np.empty((T, nu))
    jc = np.empty((T, nx + nu, nx + nu))
    F = np.empty((nx, nx + nu))
    xm[0], xc[0] = x0_mean, x0_cov
    for t in range(T):
        Kt = K[t].copy()
        um[t] = Kt @ xm[t] + k[t]
        Sxu = xc[t] @ Kt.T
        jc[t, :nx, :nx] = xc[t]
        jc[t, :nx, nx:] = Sxu
        jc[t, nx:, :nx] = Sxu.T
        jc[t, nx:, nx:] = Kt @ xc[t] @ Kt.T + cov[t]
        F[:, :nx] = Fx[t]
        F[:, nx:] = Fu[t]
        xm[t + 1] = Fx[t] @ xm[t] + Fu[t] @ um[t] + f[t]
        X = F @ jc[t] @ F.T + noise[t]
        xc[t + 1] = 0.5 * (X + X.T)
    return xm, xc, um, jc


def forward(dyn: LinearGaussianDynamics, ctrl: LinearGaussianController, x0_mean: np.ndarray,
            x0_cov: np.ndarray) -> Marginals:
    """Exact state-action marginals of running `ctrl` on `dyn` from N(x0_mean, x0_cov)."""
    return Marginals(*_forward(_f64(dyn.Fx), _f64(dyn.Fu), _f64(dyn.f), _f64(dyn.noise), _f64(ctrl.K), _f64(ctrl.k),
                               _f64(ctrl.cov), _f64(x0_mean), _f64(x0_cov)))


@numba.njit(cache=True)
def _expected_kl(pK, pk, pcov, qK, qk, qcov, x_mean, x_cov):
    T, nu, _ = pK.shape
    out = np.empty(T)
    for t in range(T):
        Pq = np.linalg.inv(qcov[t])
        dK = pK[t] - qK[t]
        dm = dK @ x_mean[t] + pk[t] - qk[t]  # mean difference at the mean state
        quad = dm @ (Pq @ dm) + np.trace(dK.T @ Pq @ dK @ x_cov[t])
        ld_q = np.linalg.slogdet(qcov[t])[1]
        ld_p = np.linalg.slogdet(pcov[t])[1]
        out[t] = 0.5 * (np.trace(Pq @ pcov[t]) - nu + quad + ld_q - ld_p)
    return out


def expected_kl(p: LinearGaussianController, q: LinearGaussianController, marg: Marginals) -> np.ndarray:
    """E_{x_t ~ p}[ KL(p(u|x_t) || q(u|x_t)) ] per step, (T,), closed form."""
    return _expected_kl(_f64(p.K), _f64(p.k), _f64(p.cov), _f64(q.K), _f64(q.k), _f64(q.cov), _f64(marg.x_mean),
                        _f64(marg.x_cov))


@dataclass(frozen=True)
class QuadraticCost:
    """l_t(x, u) = 1/2 [x; u]' C_t [x; u] + c_t' [x; u] + const_t. Shapes: C (T + 1, n, n), c (T + 1, n),
    const (T + 1,) or None (0), n = nx + nu; the last entry is the terminal cost on x (its u block is
    ignored). The constants do not change any controller; they make expected costs of expansions
    about different trajectories comparable."""

    C: np.ndarray
    c: np.ndarray
    const: np.ndarray | None = None


def expected_cost(cost: QuadraticCost, marg: Marginals, nx: int) -> float:
    """E[sum_t l_t] under the marginals (constants included where the cost has them)."""
    T = len(marg.u_mean)
    total = 0.0
    for t in range(T):
        m = np.concatenate([marg.x_mean[t], marg.u_mean[t]])
        total += 0.5 * (m @ cost.C[t] @ m + np.trace(cost.C[t] @ marg.xu_cov[t])) + cost.c[t] @ m
    CT = cost.C[T][:nx, :nx]
    mT = marg.x_mean[T]
    total += 0.5 * (mT @ CT @ mT + np.trace(CT @ marg.x_cov[T])) + cost.c[T][:nx] @ mT
    return float(total + (0.0 if cost.const is None else np.sum(cost.const)))


@dataclass
class BackwardResult:
    controller: LinearGaussianController
    damping: float
    """Damping added to Q_uu (0 if none was needed)."""
    repairs: int = 0
    """Backward passes restarted because Q_uu was not positive definite."""


def max_ent_backward(dyn: LinearGaussianDynamics, cost: QuadraticCost, *, max_repairs: int = 20) -> BackwardResult:
    """Maximum-entropy LQR: the Gaussian controller minimising E[sum l_t] - sum H(p(u|x_t)).

    V_t(x) = 1/2 x'V x + v'x; Q_t = l_t + V_{t+1}(F [x; u] + f); K = -Q_uu^-1 Q_ux, k = -Q_uu^-1 q_u,
    cov = Q_uu^-1: the control-limited pass below with no limits (about the zero nominal).
    """
    T, nx, nu = dyn.Fu.shape
    return box_lqr_backward(dyn, cost, (np.zeros((T + 1, nx)), np.zeros((T, nu))), np.full(nu, -np.inf),
                            np.full(nu, np.inf), max_repairs=max_repairs)


def box_lqr_backward(
    dyn: LinearGaussianDynamics,
    cost: QuadraticCost,
    nominal: tuple[np.ndarray, np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    max_repairs: int = 20,
) -> BackwardResult:
    """The LQR backward pass with action bounds, in deviations from a nominal (xbar (T+1, nx),
    abar (T, nu)): the feedforward step solves a box QP and clamped actions get no feedback
    (control-limited DDP, Tassa, Mansard & Todorov 2014). Returns the controller in absolute
    coordinates, a = abar + k + K (x - xbar) = K x + (abar + k - K xbar), with covariance
    (Q_uu restricted to the free actions)^-1 and the prior's scale on the clamped ones.
    """
    xbar, abar = nominal
    T, nx, nu = dyn.Fu.shape
    C, c = np.asarray(cost.C, dtype=np.float64), np.asarray(cost.c, dtype=np.float64)
    # The pass runs in deviations from the nominal: the cost's gradient there and the nominal's
    # defect under the linear model, d_t = Fx xbar_t + Fu abar_t + f_t - xbar_{t+1}.
    z = np.concatenate([xbar[:T], abar], axis=1)
    g = np.einsum("tij,tj->ti", C[:T], z) + c[:T]
    d = np.einsum("tij,tj->ti", dyn.Fx, xbar[:T]) + np.einsum("tij,tj->ti", dyn.Fu, abar) + dyn.f - xbar[1:]
    HT = C[T, :nx, :nx]
    Huu = 0.5 * (C[:T, nx:, nx:] + np.swapaxes(C[:T, nx:, nx:], 1, 2))
    lo, hi = np.broadcast_to(lower, (nu,)) - abar, np.broadcast_to(upper, (nu,)) - abar
    repairs, mu = 0, 0.0
    while True:
        # Damping adds mu/2 ||a - abar||^2 to the cost: the value function and covariance see it too.
        sol = riccati(dyn.Fx, dyn.Fu, C[:T, :nx, :nx], Huu + mu * np.eye(nu), HT, Hux=C[:T, nx:, :nx], gx=g[:, :nx],
                      gu=g[:, nx:], gT=HT @ xbar[T] + c[T, :nx], d=d, lower=lo, upper=hi)
        if sol.ok:
            break
        repairs += 1
        mu = max(10 * mu, 1e-6)
        if repairs > max_repairs:
            raise np.linalg.LinAlgError(f"Q_uu not positive definite even with damping {mu:.1e}")
    K = sol.K
    kabs = abar + sol.k - np.einsum("tij,tj->ti", K, xbar[:T])
    cov = np.linalg.inv(sol.Quu)
    clamped = ~sol.free.all(axis=1)  # the prior's scale on every action of a step with a clamped one
    cov[clamped] = np.stack([np.diag(1.0 / np.diag(q)) for q in sol.Quu[clamped]]) if clamped.any() else 0.0
    return BackwardResult(LinearGaussianController(K, kabs, cov), mu, repairs)


def policy_log_likelihood_cost(q: LinearGaussianController, nx: int) -> QuadraticCost:
    """-log q(u|x) as a QuadraticCost: 1/2 (u - Kx - k)' P (u - Kx - k) (+ const), P = cov^-1."""
    T, nu, _ = q.K.shape
    n = nx + nu
    C = np.zeros((T + 1, n, n))
    c = np.zeros((T + 1, n))
    for t in range(T):
        P = np.linalg.inv(q.cov[t])
        M = np.hstack([-q.K[t], np.eye(nu)])  # u - K x
        C[t] = M.T @ P @ M
        c[t] = -M.T @ P @ q.k[t]
    return QuadraticCost(C, c)


@dataclass
class KLStep:
    controller: LinearGaussianController
    eta: float
    kl: float
    """Total expected KL to the reference controller."""
    expected_cost: float
    repairs: int
    iterations: int
    converged: bool
    damping: float
    history: list[tuple[float, float]] = field(default_factory=list)
    """(eta, kl) at every dual evaluation."""


def kl_constrained_step(
    dyn: LinearGaussianDynamics,
    cost: QuadraticCost,
    reference: LinearGaussianController,
    epsilon: float,
    x0_mean: np.ndarray,
    x0_cov: np.ndarray,
    *,
    eta_bounds: tuple[float, float] = (1e-8, 1e16),
    rtol: float = 0.01,
    max_iter: int = 60,
    covariance: str = "max_entropy",
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    nominal: tuple[np.ndarray, np.ndarray] | None = None,
) -> KLStep:
    """min_p E_p[l] s.t. E_p[KL(p || reference)] <= epsilon (module docstring), by bisection on log eta.

    covariance="max_entropy": p's covariance is the optimum's, Q_uu^-1 of l/eta - log q.
    covariance="reference": p keeps the reference's covariance and only the means move (the KL
    is then the precision-weighted mean shift); the mean is the optimum of the same modified cost.
    With action `bounds` (lower, upper) and a `nominal` trajectory (xbar, abar) the backward pass
    is the control-limited one (`box_lqr_backward`): unbounded LQR steps of a saturating task
    asked for actions far beyond the limits, which the simulator then clipped.
    """
    if (bounds is None) != (nominal is None):
        raise ValueError("action bounds need a nominal trajectory to linearise about, and vice versa")
    if epsilon <= 0:
        raise ValueError(f"epsilon must be positive, got {epsilon}")
    if covariance not in ("max_entropy", "reference"):
        raise ValueError(f"covariance must be 'max_entropy' or 'reference', got {covariance!r}")
    nx = dyn.Fx.shape[1]
    prior = policy_log_likelihood_cost(reference, nx)
    hist: list[tuple[float, float]] = []
    repairs = 0

    def solve(eta: float) -> tuple[BackwardResult, float, Marginals]:
        nonlocal repairs
        modified = QuadraticCost(cost.C / eta + prior.C, cost.c / eta + prior.c)
        if bounds is not None and nominal is not None:
            res = box_lqr_backward(dyn, modified, nominal, bounds[0], bounds[1])
        else:
            res = max_ent_backward(dyn, modified)
        repairs += res.repairs
        if covariance == "reference":
            res.controller = LinearGaussianController(res.controller.K, res.controller.k, reference.cov.copy())
        marg = forward(dyn, res.controller, x0_mean, x0_cov)
        kl = float(expected_kl(res.controller, reference, marg).sum())
        hist.append((eta, kl))
        return res, kl, marg

    lo, hi = np.log(eta_bounds[0]), np.log(eta_bounds[1])
    res, kl, marg = solve(np.exp(lo))
    it = 1
    if kl <= epsilon:  # even the (nearly) unconstrained optimum is within the bound
        return KLStep(res.controller, float(np.exp(lo)), kl, expected_cost(cost, marg, nx), repairs, it, True,
                      res.damping, hist)
    best = None
    converged = False
    while it < max_iter:
        mid = 0.5 * (lo + hi)
        res, kl, marg = solve(float(np.exp(mid)))
        it += 1
        if kl > epsilon:
            lo = mid  # not enough weight on staying close: raise eta
        else:
            hi = mid
            best = (res, kl, marg, float(np.exp(mid)))
        if abs(kl - epsilon) <= rtol * epsilon:
            best = (res, kl, marg, float(np.exp(mid)))
            converged = True
            break
    if best is None:
        res, kl, marg = solve(float(np.exp(hi)))
        best = (res, kl, marg, float(np.exp(hi)))
    res, kl, marg, eta = best
    return KLStep(res.controller, eta, kl, expected_cost(cost, marg, nx), repairs, it, converged, res.damping, hist)


class DynamicsPrior(Protocol):
    """A prior over y = [x_t; u_t; x_t+1] for one step's dynamics fit."""

    def moments(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The prior's mean (d,) and covariance (d, d) for one time step's points Y (N, d)."""
        ...


@dataclass(frozen=True)
class PooledPrior:
    """One Gaussian fitted to every transition pooled (all steps, all samples): the same prior at
    every step."""

    mean: np.ndarray
    cov: np.ndarray

    @classmethod
    def fit(cls, Y: np.ndarray, *, reg: float = 1e-6) -> PooledPrior:
        """Y (n, d): pooled transitions."""
        return cls(Y.mean(axis=0), np.cov(Y, rowvar=False) + reg * np.eye(Y.shape[1]))

    def moments(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.mean, self.cov


@dataclass(frozen=True)
class GMMPrior:
    """A Gaussian mixture over pooled transitions (Levine & Abbeel 2014; the GPS code's
    `DynamicsPriorGMM`, after Levine, Finn, Darrell & Abbeel 2016, appendix A.3): each mode a
    region where the dynamics are nearly linear (free motion, sliding along a wall, pushing on
    the bottom). A step's prior is the mixture moment-matched with weights the mean
    responsibility of that step's points, so steps in contact get the contact modes' dynamics.

    scikit-learn's GaussianMixture (EM, full covariances, k-means++ initialisation with a fixed
    seed; the GPS code runs its own EM); the number of modes is the GPS code's (code read:
    max(2, min(max_clusters, n // min_samples_per_cluster)) with max_clusters 20 and
    min_samples_per_cluster 40 in its peg example), `min_clusters` 2 as there. Given the last
    iteration's prior with as many modes (`warm`), EM starts from its mixture, as the GPS code's
    GMM warm-starts; otherwise from k-means++."""

    gmm: GaussianMixture

    @classmethod
    def fit(cls, Y: np.ndarray, *, max_clusters: int = 20, min_per_cluster: int = 40, min_clusters: int = 2,
            reg: float = 1e-6, seed: int = 0, warm: GMMPrior | None = None) -> GMMPrior:
        """Y (n, d): pooled transitions, e.g. the last iterations' samples of every condition."""
        Y = np.asarray(Y, dtype=np.float64)
        if Y.ndim != 2 or len(Y) < 2 or not np.all(np.isfinite(Y)):
            raise ValueError(f"a GMM prior needs finite pooled transitions (n >= 2, d), got shape {Y.shape}")
        if not 1 <= min_clusters <= max_clusters or min_per_cluster < 1:
            raise ValueError(f"need 1 <= min_clusters <= max_clusters and min_per_cluster >= 1, got {min_clusters}, "
                             f"{max_clusters}, {min_per_cluster}")
        from sklearn.mixture import GaussianMixture

        k = int(max(min_clusters, min(max_clusters, len(Y) // min_per_cluster)))
        start: dict[str, np.ndarray] = {}
        if warm is not None and warm.n_modes == k and warm.gmm.means_.shape[1] == Y.shape[1]:
            start = {"weights_init": warm.gmm.weights_, "means_init": warm.gmm.means_,
                     "precisions_init": warm.gmm.precisions_}
        gmm = GaussianMixture(k, covariance_type="full", reg_covar=reg, init_params="k-means++", random_state=seed,
                              max_iter=200, **start)
        gmm.fit(Y)
        return cls(gmm)

    @property
    def n_modes(self) -> int:
        return int(self.gmm.n_components)

    def moments(self, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = self.gmm.predict_proba(Y).mean(axis=0)
        mu = w @ self.gmm.means_
        dev = self.gmm.means_ - mu
        cov = np.einsum("k,kij->ij", w, self.gmm.covariances_) + np.einsum("k,ki,kj->ij", w, dev, dev)
        return mu, 0.5 * (cov + cov.T)


def fit_dynamics(
    X: np.ndarray, U: np.ndarray, *, prior: DynamicsPrior | None = None, prior_strength: float = 1.0,
    reg: float = 1e-6
) -> LinearGaussianDynamics:
    """Time-varying linear-Gaussian dynamics from sampled trajectories, with a prior.

    Shapes: X (N, T + 1, nx), U (N, T, nu). For each t the joint Gaussian of y = [x_t; u_t; x_t+1]
    is the sample estimate blended with a normal-inverse-Wishart-style prior N(mu0, S0) of weight
    `prior_strength` times the dimension d = 2 nx + nu, in samples (at 1 the prior counts as d
    samples; the GPS code's `DynamicsPriorGMM` counts it as about one at its `strength` 1, code
    read: m = 1 and n0 just under 1, so about 1 / d here); conditioning gives
    x_t+1 | x_t, u_t. With few samples per step (N < nx + nu), the prior is what makes the
    regression well posed. `prior` gives (mu0, S0) per step from that step's points
    (`GMMPrior`, Levine & Abbeel 2014's); by default the one Gaussian of all the samples' steps
    pooled (`PooledPrior`, the GMM's one-component case).
    """
    N, T1, nx = X.shape
    T = T1 - 1
    nu = U.shape[2]
    if U.shape[:2] != (N, T):
        raise ValueError(f"U has shape {U.shape}, expected ({N}, {T}, nu)")
    Y = np.concatenate([X[:, :-1], U, X[:, 1:]], axis=2)  # (N, T, d)
    d = 2 * nx + nu
    if prior is None:
        prior = PooledPrior.fit(Y.reshape(-1, d), reg=reg)
    m = prior_strength * d
    Fx = np.empty((T, nx, nx))
    Fu = np.empty((T, nx, nu))
    f = np.empty((T, nx))
    noise = np.empty((T, nx, nx))
    ixu = slice(0, nx + nu)
    iy = slice(nx + nu, d)
    for t in range(T):
        Yt = Y[:, t]
        mu0, S0 = prior.moments(Yt)
        if mu0.shape != (d,) or S0.shape != (d, d):
            raise ValueError(f"the prior's moments have shapes {mu0.shape}, {S0.shape}; expected ({d},), ({d}, {d})")
        mu_t = Yt.mean(axis=0)
        D = Yt - mu_t
        emp = D.T @ D
        mean = (N * mu_t + m * mu0) / (N + m)
        dm = (mu_t - mu0)[:, None]
        S = (emp + m * S0 + (N * m / (N + m)) * (dm @ dm.T)) / (N + m)
        S = 0.5 * (S + S.T) + reg * np.eye(d)
        Sxx = S[ixu, ixu]
        Syx = S[iy, ixu]
        W = np.linalg.solve(Sxx, Syx.T).T  # (nx, nx + nu)
        Fx[t], Fu[t] = W[:, :nx], W[:, nx:]
        f[t] = mean[iy] - W @ mean[ixu]
        cond = S[iy, iy] - W @ Syx.T
        noise[t] = 0.5 * (cond + cond.T)
    return LinearGaussianDynamics(Fx, Fu, f, noise)
