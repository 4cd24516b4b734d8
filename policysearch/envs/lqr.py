"""Finite-horizon linear-quadratic problem with exact expected return and exact policy gradient.

System:   x_{t+1} = A x_t + B u_t + w_t,   w_t ~ N(0, W),   x_0 ~ N(mu0, Sigma0)
Policy:   u_t = K x_t + sigma * eps_t,     eps_t ~ N(0, I)  (stationary gain K, per-dim std sigma)
Return:   J(K, sigma) = -E[ sum_{t<T} gamma^t (x_t' Q x_t + u_t' R u_t) + gamma^T x_T' Q_T x_T ]

Exact answers, no sampling (F = A + B K, S_u = diag(sigma^2)):

    second moments   X_0 = Sigma0 + mu0 mu0',   X_{t+1} = F X_t F' + B S_u B' + W
    value matrices   P_T = Q_T,                 P_t = Q + K' R K + gamma F' P_{t+1} F
    return           J = -sum_t gamma^t [tr((Q + K'RK) X_t) + tr(R S_u)] - gamma^T tr(Q_T X_T)
    gradient         dJ/dK = -2 sum_t gamma^t [(R + gamma B' P_{t+1} B) K + gamma B' P_{t+1} A] X_t
    std gradient     dJ/dlog sigma_i = -2 sigma_i^2 sum_t gamma^t [R + gamma B' P_{t+1} B]_ii

(the finite-horizon, discounted form of Fazel et al. 2018, eq. for grad C(K)). The env version
(`LQREnv`, registered as `psuite/LQR-v0`) samples the same process; its last reward includes the
discounted terminal cost, so sum_t gamma^t r_t has expectation exactly J.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import scipy.linalg
import scipy.optimize
from gymnasium import spaces

from policysearch.control import riccati
from policysearch.data import Dataset, DatasetMeta, Trajectory


def _as_matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    m = np.array(value, dtype=np.float64)
    if m.shape != shape:
        raise ValueError(f"{name} has shape {m.shape}, expected {shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} has non-finite entries")
    m.setflags(write=False)
    return m


def _check_psd(name: str, m: np.ndarray, *, strict: bool = False) -> None:
    if not np.allclose(m, m.T, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    lo = float(np.linalg.eigvalsh(m).min())
    if lo < (1e-12 if strict else -1e-12):
        kind = "definite" if strict else "semi-definite"
        raise ValueError(f"{name} must be positive {kind}; min eigenvalue {lo:.3g}")


@dataclass(frozen=True)
class LQRProblem:
    """Shapes: A (n, n), B (n, m), Q (n, n), R (m, m), Q_T (n, n), W (n, n), mu0 (n,), Sigma0 (n, n)."""

    A: np.ndarray
    """Dynamics matrix, (n, n)."""
    B: np.ndarray
    """Input matrix, (n, m)."""
    Q: np.ndarray
    """State cost, (n, n), positive semi-definite."""
    R: np.ndarray
    """Input cost, (m, m), positive definite."""
    T: int
    """Horizon: number of actions per episode."""
    Q_T: np.ndarray = None  # type: ignore[assignment]  # filled in __post_init__
    """Terminal state cost, (n, n); defaults to Q."""
    W: np.ndarray = None  # type: ignore[assignment]  # filled in __post_init__
    """Process noise covariance, (n, n); defaults to zero."""
    mu0: np.ndarray = None  # type: ignore[assignment]  # filled in __post_init__
    """Initial state mean, (n,); defaults to zero."""
    Sigma0: np.ndarray = None  # type: ignore[assignment]  # filled in __post_init__
    """Initial state covariance, (n, n); defaults to identity."""
    gamma: float = 1.0
    """Discount factor in (0, 1]."""
    n: int = field(init=False)
    m: int = field(init=False)

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=np.float64)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square, got shape {A.shape}")
        n = A.shape[0]
        B = np.asarray(self.B, dtype=np.float64)
        if B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"B has shape {B.shape}, expected ({n}, m)")
        m = B.shape[1]
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("n", n)
        set_("m", m)
        set_("A", _as_matrix("A", A, (n, n)))
        set_("B", _as_matrix("B", B, (n, m)))
        set_("Q", _as_matrix("Q", self.Q, (n, n)))
        set_("R", _as_matrix("R", self.R, (m, m)))
        set_("Q_T", _as_matrix("Q_T", self.Q if self.Q_T is None else self.Q_T, (n, n)))
        set_("W", _as_matrix("W", np.zeros((n, n)) if self.W is None else self.W, (n, n)))
        set_("Sigma0", _as_matrix("Sigma0", np.eye(n) if self.Sigma0 is None else self.Sigma0, (n, n)))
        mu0 = np.zeros(n) if self.mu0 is None else np.array(self.mu0, dtype=np.float64)
        if mu0.shape != (n,):
            raise ValueError(f"mu0 has shape {mu0.shape}, expected ({n},)")
        mu0.setflags(write=False)
        set_("mu0", mu0)
        for name in ("Q", "Q_T", "W", "Sigma0"):
            _check_psd(name, getattr(self, name))
        _check_psd("R", self.R, strict=True)
        if int(self.T) != self.T or self.T < 1:
            raise ValueError(f"T must be a positive integer, got {self.T}")
        set_("T", int(self.T))
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")

    @functools.cached_property
    def _noise_roots(self) -> tuple[np.ndarray, np.ndarray]:
        """Square roots of Sigma0 and W (`_psd_sqrt`), for sampling."""
        return _psd_sqrt(self.Sigma0), _psd_sqrt(self.W)

    # --- argument checks -------------------------------------------------------------------------
    def _gain(self, K: np.ndarray) -> np.ndarray:
        return _as_matrix("K", K, (self.m, self.n))

    def _sigma(self, sigma: float | np.ndarray) -> np.ndarray:
        s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (self.m,)).copy()
        if np.any(s < 0) or not np.all(np.isfinite(s)):
            raise ValueError(f"sigma must be finite and non-negative, got {sigma}")
        return s

    # --- exact recursions ------------------------------------------------------------------------
    def second_moments(self, K: np.ndarray, sigma: float | np.ndarray = 0.0) -> np.ndarray:
        """X_t = E[x_t x_t'] for t = 0..T, (T + 1, n, n)."""
        K, s = self._gain(K), self._sigma(sigma)
        F = self.A + self.B @ K
        N = self.B @ np.diag(s**2) @ self.B.T + self.W
        X = np.empty((self.T + 1, self.n, self.n))
        X[0] = self.Sigma0 + np.outer(self.mu0, self.mu0)
        for t in range(self.T):
            X[t + 1] = F @ X[t] @ F.T + N
        return X

    def value_matrices(self, K: np.ndarray) -> np.ndarray:
        """P_t with cost-to-go x'P_t x (+ constants) under the mean policy, t = 0..T, (T + 1, n, n)."""
        K = self._gain(K)
        F = self.A + self.B @ K
        M = self.Q + K.T @ self.R @ K
        P = np.empty((self.T + 1, self.n, self.n))
        P[self.T] = self.Q_T
        for t in range(self.T - 1, -1, -1):
            P[t] = M + self.gamma * F.T @ P[t + 1] @ F
        return P

    def expected_return(self, K: np.ndarray, sigma: float | np.ndarray = 0.0) -> float:
        """J(K, sigma), the exact expected (discounted) return."""
        K, s = self._gain(K), self._sigma(sigma)
        X = self.second_moments(K, s)
        M = self.Q + K.T @ self.R @ K
        disc = self.gamma ** np.arange(self.T + 1)
        stage = np.einsum("ij,tji->t", M, X[:-1]) + np.trace(self.R * s**2)
        cost = float(disc[:-1] @ stage + disc[-1] * np.trace(self.Q_T @ X[-1]))
        return -cost

    def gradient(self, K: np.ndarray, sigma: float | np.ndarray = 0.0) -> np.ndarray:
        """dJ/dK, (m, n), exact."""
        K, s = self._gain(K), self._sigma(sigma)
        X = self.second_moments(K, s)
        P = self.value_matrices(K)
        g = np.zeros((self.m, self.n))
        for t in range(self.T):
            Pn = self.gamma * P[t + 1]
            g += self.gamma**t * ((self.R + self.B.T @ Pn @ self.B) @ K + self.B.T @ Pn @ self.A) @ X[t]
        return -2.0 * g

    def gradient_log_std(self, K: np.ndarray, sigma: float | np.ndarray) -> np.ndarray:
        """dJ/d log sigma, (m,), exact."""
        K, s = self._gain(K), self._sigma(sigma)
        P = self.value_matrices(K)
        H = sum(self.gamma**t * (self.R + self.gamma * self.B.T @ P[t + 1] @ self.B) for t in range(self.T))
        return -2.0 * s**2 * np.diag(H)

    # --- optima ----------------------------------------------------------------------------------
    def riccati_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """Optimal time-varying gains of the finite-horizon problem: u_t = K_t x_t.

        Returns (K (T, m, n), P (T + 1, n, n)); the optimal return is -tr(P_0 X_0) - noise terms.
        The discounted Riccati recursion, by the suite's one kernel (`policysearch.control.riccati`).
        """
        T, n, m = self.T, self.n, self.m
        sol = riccati(np.broadcast_to(self.A, (T, n, n)), np.broadcast_to(self.B, (T, n, m)), self.Q, self.R, self.Q_T,
                      gamma=self.gamma)
        if not sol.ok:  # R is positive definite, so this is a numerical failure
            raise np.linalg.LinAlgError(f"R + gamma B'PB is not positive definite at step {sol.failed_at}")
        return sol.K, sol.Vxx

    def dare_gain(self) -> np.ndarray:
        """Infinite-horizon (discounted) LQR gain from `scipy.linalg.solve_discrete_are`, (m, n)."""
        g = np.sqrt(self.gamma)
        P = scipy.linalg.solve_discrete_are(g * self.A, g * self.B, self.Q, self.R)
        return -np.linalg.solve(self.R + self.gamma * self.B.T @ P @ self.B, self.gamma * self.B.T @ P @ self.A)

    def optimal_stationary_gain(self, sigma: float | np.ndarray = 0.0, *, tol: float = 1e-12) -> np.ndarray:
        """argmax_K J(K, sigma) over stationary gains, by L-BFGS on the exact gradient from the DARE gain.

        For finite T the stationary optimum differs slightly from the DARE gain; this is the
        optimum a stationary linear policy can reach, the reference for "95 % of the optimum".
        """
        s = self._sigma(sigma)

        def fun(k: np.ndarray) -> tuple[float, np.ndarray]:
            K = k.reshape(self.m, self.n)
            return -self.expected_return(K, s), -self.gradient(K, s).ravel()

        res = scipy.optimize.minimize(fun, self.dare_gain().ravel(), jac=True, method="L-BFGS-B",
                                      options={"gtol": tol, "ftol": 1e-15, "maxiter": 10_000})
        return np.asarray(res.x.reshape(self.m, self.n))

    def is_stable(self, K: np.ndarray) -> bool:
        """True if the closed loop A + B K has spectral radius below 1."""
        return bool(np.max(np.abs(np.linalg.eigvals(self.A + self.B @ self._gain(K)))) < 1.0)

    # --- sampling --------------------------------------------------------------------------------
    def simulate(
        self, K: np.ndarray, sigma: float | np.ndarray, n_episodes: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vectorised rollouts of u = K x + sigma eps.

        Returns xs (N, T + 1, n), us (N, T, m), rews (N, T); the last reward includes the
        discounted terminal cost as in `LQREnv`.
        """
        xs, us, rews = self.simulate_gains([K], sigma, n_episodes, [rng])
        return xs[0], us[0], rews[0]

    def simulate_gains(
        self, Ks: Sequence[np.ndarray] | np.ndarray, sigma: float | np.ndarray, n_episodes: int,
        rngs: Sequence[np.random.Generator],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`simulate` for several gains at once, gain k's rollouts drawn from rngs[k]: xs (S, N, T + 1, n),
        us (S, N, T, m), rews (S, N, T), each [k] exactly what `simulate(Ks[k], sigma, N, rngs[k])`
        returns (one loop over time for all gains; the rewards gain by gain, as numpy's einsum
        sums in another order when given the extra axis)."""
        if len(Ks) != len(rngs) or len(Ks) == 0:
            raise ValueError(f"need one generator per gain and at least one gain, got {len(Ks)} gains and "
                             f"{len(rngs)} generators")
        Kt = np.swapaxes(np.stack([self._gain(K) for K in Ks]), 1, 2)  # (S, n, m), each K' as a view
        s = self._sigma(sigma)
        if isinstance(n_episodes, bool) or int(n_episodes) != n_episodes or n_episodes < 1:
            raise ValueError(f"n_episodes must be a positive integer, got {n_episodes!r}")
        S, N, T, n, m = len(Kt), int(n_episodes), self.T, self.n, self.m
        L0, LW = self._noise_roots
        # Every normal draw of a gain's rollouts at once, in the order a per-step loop would make
        # them (x_0's, then per step the action noise and the process noise): the same numbers, a
        # fraction of the calls.
        z = np.stack([rng.standard_normal(N * n + T * N * (m + n)) for rng in rngs])
        steps = z[:, N * n:].reshape(S, T, N * (m + n))
        eps = steps[:, :, : N * m].reshape(S, T, N, m)
        w = steps[:, :, N * m:].reshape(S, T, N, n) @ LW.T
        xs = np.empty((S, N, T + 1, n))
        us = np.empty((S, N, T, m))
        xs[:, :, 0] = self.mu0 + z[:, : N * n].reshape(S, N, n) @ L0.T
        At, Bt = self.A.T, self.B.T
        for t in range(T):
            x = xs[:, :, t]
            u = x @ Kt + s * eps[:, t]
            us[:, :, t] = u
            xs[:, :, t + 1] = x @ At + u @ Bt + w[:, t]
        rews = np.empty((S, N, T))
        for k in range(S):
            X, U = xs[k, :, :-1], us[k]
            rews[k] = -(np.einsum("nti,ij,ntj->nt", X, self.Q, X) + np.einsum("nti,ij,ntj->nt", U, self.R, U))
            xT = xs[k, :, -1]
            rews[k, :, -1] -= self.gamma * np.einsum("ni,ij,nj->n", xT, self.Q_T, xT)
        return xs, us, rews


def lqr_dataset(
    problem: LQRProblem, K: np.ndarray, sigma: float | np.ndarray, n_episodes: int, rng: np.random.Generator
) -> Dataset:
    """`LQRProblem.simulate` packaged as a `Dataset` (what rolling out `LQREnv` would record)."""
    xs, us, rews = problem.simulate(K, sigma, n_episodes, rng)
    trajs = tuple(Trajectory(obs=xs[i], acts=us[i], rews=rews[i], terminated=True) for i in range(len(xs)))
    return Dataset(trajs, DatasetMeta(env_id="psuite/LQR-v0", source="lqr-simulate"))


def _psd_sqrt(M: np.ndarray) -> np.ndarray:
    """L with L L' = M for a PSD matrix (eigendecomposition, so singular M works)."""
    w, V = np.linalg.eigh(M)
    return np.asarray(V * np.sqrt(np.clip(w, 0.0, None)))


def default_problem(n: int = 2, m: int = 1, T: int = 20, *, seed: int = 0, gamma: float = 1.0) -> LQRProblem:
    """A reproducible, open-loop unstable-ish LQR task used by demos, tests and reproductions.

    n = 2, m = 1 is a discretised double integrator with dt = 0.1 and a light unstable drift;
    other sizes draw a random system with spectral radius 1.05 from `seed`.
    """
    if n == 2 and m == 1:
        dt = 0.1
        A = np.array([[1.0, dt], [0.05, 1.0]])
        B = np.array([[0.5 * dt * dt], [dt]])
        Q = np.diag([1.0, 0.1])
        R = np.array([[0.01]])
    else:
        rng = np.random.default_rng(seed)
        A = rng.standard_normal((n, n))
        A *= 1.05 / np.max(np.abs(np.linalg.eigvals(A)))
        B = rng.standard_normal((n, m))
        Q = np.eye(n)
        R = 0.1 * np.eye(m)
    return LQRProblem(A=A, B=B, Q=Q, R=R, T=T, W=0.01 * np.eye(n), Sigma0=np.eye(n), gamma=gamma)


class LQREnv(gym.Env[np.ndarray, np.ndarray]):
    """Gymnasium version of an `LQRProblem`: obs = x (n,), action = u (m,), reward = -stage cost.

    The episode ends after T steps with `terminated=True`: the horizon is part of the problem and
    the terminal cost is paid in the last reward, so nothing is left to bootstrap.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, problem: LQRProblem | None = None, *, action_bound: float = 1e3) -> None:
        self.problem = problem if problem is not None else default_problem()
        p = self.problem
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(p.n,), dtype=np.float64)
        # A finite (large) bound: actions are used unclipped, the bound only documents the scale.
        self.action_space = spaces.Box(-action_bound, action_bound, shape=(p.m,), dtype=np.float64)
        self._L0 = _psd_sqrt(p.Sigma0)
        self._LW = _psd_sqrt(p.W)
        self._x = np.zeros(p.n)
        self._t = 0

    @property
    def state(self) -> np.ndarray:
        """The raw state x (a copy)."""
        return self._x.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        p = self.problem
        self._x = p.mu0 + self._L0 @ self.np_random.standard_normal(p.n)
        self._t = 0
        return self._x.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        p = self.problem
        if self._t >= p.T:
            raise RuntimeError("step() called after the episode ended; call reset()")
        u = np.asarray(action, dtype=np.float64)
        if u.size != p.m or not np.all(np.isfinite(u)):
            raise ValueError(f"action must be {p.m} finite value(s), got {u}")
        u = u.reshape(p.m)
        x = self._x
        cost = float(x @ p.Q @ x + u @ p.R @ u)
        self._x = p.A @ x + p.B @ u + self._LW @ self.np_random.standard_normal(p.n)
        self._t += 1
        terminated = self._t == p.T
        if terminated:
            cost += p.gamma * float(self._x @ p.Q_T @ self._x)
        return self._x.copy(), -cost, terminated, False, {}
