"""The LQR problem's exact return, gradient and Riccati optimum against differences, Monte Carlo,
scipy's DARE, and the env."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from policysearch.envs.lqr import LQREnv, LQRProblem, default_problem
from policysearch.policies import LinearGaussianPolicy
from policysearch.rollout import rollout


def _central_diff(f, K: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros_like(K)
    for idx in np.ndindex(K.shape):
        d = np.zeros_like(K)
        d[idx] = h
        g[idx] = (f(K + d) - f(K - d)) / (2 * h)
    return g


@pytest.mark.parametrize("n,m,gamma", [(2, 1, 1.0), (3, 2, 0.95), (4, 2, 1.0)])
def test_exact_gradient_matches_central_differences(n: int, m: int, gamma: float) -> None:
    p = default_problem(n, m, T=15, seed=n, gamma=gamma)
    K = 0.7 * p.dare_gain() + 0.05
    sigma = np.linspace(0.2, 0.5, m)
    g = p.gradient(K, sigma)
    fd = _central_diff(lambda k: p.expected_return(k, sigma), K)
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * np.abs(g).max())
    # and with respect to log sigma
    gs = p.gradient_log_std(K, sigma)
    h = 1e-6
    J = lambda s: p.expected_return(K, s)  # noqa: E731
    fds = np.array([(J(sigma * np.exp(h * e)) - J(sigma * np.exp(-h * e))) / (2 * h) for e in np.eye(m)])
    np.testing.assert_allclose(gs, fds, rtol=1e-6)


def test_riccati_gains_beat_every_stationary_gain() -> None:
    p = default_problem(T=10)
    _, P = p.riccati_gains()
    # The optimal deterministic return is -tr(P_0 X_0) - sum_t tr(P_{t+1} W) (gamma = 1).
    X0 = p.Sigma0 + np.outer(p.mu0, p.mu0)
    J_opt = -np.trace(P[0] @ X0) - sum(np.trace(P[t + 1] @ p.W) for t in range(p.T))
    K_s = p.optimal_stationary_gain()
    assert J_opt >= p.expected_return(K_s) - 1e-12
    assert np.linalg.norm(p.gradient(K_s)) < 1e-6
    # A one-step problem: the Riccati gain is the stationary optimum exactly.
    p1 = default_problem(T=1)
    np.testing.assert_allclose(p1.optimal_stationary_gain(), p1.riccati_gains()[0][0], rtol=1e-6)


def test_long_horizon_stationary_optimum_approaches_dare() -> None:
    p = LQRProblem(A=[[0.9, 0.2], [0.0, 0.95]], B=[[0.0], [1.0]], Q=np.eye(2), R=[[0.5]], T=400, Sigma0=np.eye(2))
    np.testing.assert_allclose(p.optimal_stationary_gain(), p.dare_gain(), rtol=1e-4)


def test_monte_carlo_return_matches_exact(seed: int) -> None:
    """The vectorised simulator's mean return within 4 standard errors of J (fixed seed)."""
    p = default_problem(3, 2, T=12, seed=1, gamma=0.97)
    K = 0.8 * p.dare_gain()
    _, _, r = p.simulate(K, 0.4, 50_000, np.random.default_rng(seed))
    ret = r @ (p.gamma ** np.arange(p.T))
    assert abs(ret.mean() - p.expected_return(K, 0.4)) < 4 * ret.std(ddof=1) / np.sqrt(len(ret))


def _simulate_step_by_step(p: LQRProblem, K: np.ndarray, sigma: float, N: int, rng: np.random.Generator) -> tuple:
    """The simulator's recursion written plainly: one draw per noise term and step."""
    w, V = np.linalg.eigh(p.Sigma0)
    L0 = V * np.sqrt(np.clip(w, 0, None))
    w, V = np.linalg.eigh(p.W)
    LW = V * np.sqrt(np.clip(w, 0, None))
    xs, us, rews = np.empty((N, p.T + 1, p.n)), np.empty((N, p.T, p.m)), np.empty((N, p.T))
    xs[:, 0] = p.mu0 + rng.standard_normal((N, p.n)) @ L0.T
    for t in range(p.T):
        x = xs[:, t]
        u = x @ K.T + sigma * rng.standard_normal((N, p.m))
        us[:, t] = u
        rews[:, t] = -(np.einsum("ni,ij,nj->n", x, p.Q, x) + np.einsum("ni,ij,nj->n", u, p.R, u))
        xs[:, t + 1] = x @ p.A.T + u @ p.B.T + rng.standard_normal((N, p.n)) @ LW.T
    rews[:, -1] -= p.gamma * np.einsum("ni,ij,nj->n", xs[:, -1], p.Q_T, xs[:, -1])
    return xs, us, rews


@pytest.mark.parametrize("n,m,N", [(2, 1, 1), (2, 1, 20), (4, 2, 3)])
def test_simulate_is_the_step_by_step_recursion_to_the_bit(n: int, m: int, N: int) -> None:
    """`simulate` draws all its noise at once; the numbers (and the stream) are those of one draw
    per noise term and step, exactly."""
    p = default_problem(n, m, T=15, seed=3, gamma=0.95)
    p = LQRProblem(p.A, p.B, p.Q, p.R, p.T, W=0.01 * np.eye(n), mu0=np.ones(n), Sigma0=0.5 * np.eye(n), gamma=0.95)
    K = np.random.default_rng(1).normal(size=(m, n)) * 0.3
    for seed in range(5):
        a = p.simulate(K, 0.3, N, np.random.default_rng(seed))
        b = _simulate_step_by_step(p, K, 0.3, N, np.random.default_rng(seed))
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("n,m,N", [(2, 1, 1), (3, 2, 4), (5, 3, 2)])
def test_many_gains_at_once_are_each_gains_own_rollouts_to_the_bit(n: int, m: int, N: int) -> None:
    """`simulate_gains` steps every gain in one loop; gain k's rollouts are `simulate`'s with its
    generator, exactly, and `lqr_returns` is `lqr_evaluator` row by row."""
    from policysearch.pg.finite_difference import lqr_evaluator, lqr_returns

    p = default_problem(n, m, T=20, seed=4, gamma=0.97)
    p = LQRProblem(p.A, p.B, p.Q, p.R, p.T, W=0.02 * np.eye(n), mu0=np.ones(n), Sigma0=0.5 * np.eye(n), gamma=0.97)
    Ks = np.random.default_rng(2).normal(size=(9, m, n)) * 0.3
    sigma = np.linspace(0.1, 0.5, m)
    many = p.simulate_gains(Ks, sigma, N, [np.random.default_rng(100 + k) for k in range(len(Ks))])
    for k, K in enumerate(Ks):
        for got, want in zip(many, p.simulate(K, sigma, N, np.random.default_rng(100 + k)), strict=True):
            np.testing.assert_array_equal(got[k], want)
    evaluate = lqr_evaluator(p, sigma, N)
    rows = lqr_returns(p, sigma, N, Ks.reshape(len(Ks), -1), [7 * k for k in range(len(Ks))])
    for k, K in enumerate(Ks):
        np.testing.assert_array_equal(rows[k], evaluate(K.ravel(), 7 * k))
    with pytest.raises(ValueError, match="one generator per gain"):
        p.simulate_gains(Ks, sigma, N, [np.random.default_rng(0)])


def test_env_rollouts_match_exact_return(seed: int) -> None:
    """The gymnasium env path, through `rollout`, agrees with J within 4 standard errors."""
    p = default_problem(T=10)
    K = 0.9 * p.dare_gain()
    env = gym.make("psuite/LQR-v0", problem=p)
    data = rollout(env, LinearGaussianPolicy(2, 1, init_std=0.3, init_gain=K), n_episodes=3000, seed=seed)
    ret = data.returns()
    assert all(tr.terminated and len(tr) == p.T for tr in data)
    assert abs(ret.mean() - p.expected_return(K, 0.3)) < 4 * ret.std(ddof=1) / np.sqrt(len(ret))


def test_env_passes_check_env_and_is_reproducible() -> None:
    env = gym.make("psuite/LQR-v0").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded physical spaces are intended
        check_env(env, skip_render_check=True)
    a, _ = env.reset(seed=4)
    b, _ = env.reset(seed=4)
    np.testing.assert_array_equal(a, b)


def test_bad_problem_inputs_are_named() -> None:
    with pytest.raises(ValueError, match=r"B has shape \(3, 1\), expected \(2, m\)"):
        LQRProblem(A=np.eye(2), B=np.ones((3, 1)), Q=np.eye(2), R=np.eye(1), T=5)
    with pytest.raises(ValueError, match="R must be positive definite"):
        LQRProblem(A=np.eye(2), B=np.ones((2, 1)), Q=np.eye(2), R=np.zeros((1, 1)), T=5)
    p = default_problem()
    with pytest.raises(ValueError, match=r"K has shape \(2, 1\), expected \(1, 2\)"):
        p.expected_return(np.zeros((2, 1)))


def test_lqr_env_refuses_non_finite_actions_and_zero_rollouts() -> None:
    p = default_problem()
    env = LQREnv(p)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 1 finite value"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="n_episodes must be a positive integer"):
        p.simulate(np.zeros((1, 2)), 0.1, 0, np.random.default_rng(0))
