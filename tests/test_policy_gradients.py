"""Every gradient estimator against the exact LQR gradient, and the variance reducers' ordering.

Tolerance: 4 standard errors per coordinate at a fixed seed (the estimators are unbiased, or, for
finite differences, biased by O(scale^2) far below one standard error at these settings).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from policysearch.advantages import gae
from policysearch.envs.lqr import LQRProblem, default_problem, lqr_dataset
from policysearch.finite_difference import FDConfig, fd_gradient, lqr_evaluator
from policysearch.policies import LinearGaussianPolicy
from policysearch.reinforce import ReinforceConfig, reinforce_gradient

SIGMA = 0.5
N = 20_000


@pytest.fixture(scope="module")
def lqr() -> tuple[LQRProblem, np.ndarray]:
    p = default_problem(T=20)
    return p, 0.5 * p.dare_gain()


@pytest.fixture(scope="module")
def lqr_data(lqr):
    p, K = lqr
    return lqr_dataset(p, K, SIGMA, N, np.random.default_rng(0))


def _within(est_mean, est_se, exact, k=4.0) -> None:
    z = (np.asarray(est_mean) - exact) / np.asarray(est_se)
    assert np.all(np.abs(z) < k), f"z-scores {z} (estimate {est_mean}, exact {exact}, s.e. {est_se})"


@pytest.mark.parametrize("weights", ["return", "reward_to_go"])
@pytest.mark.parametrize("baseline", ["none", "constant", "time", "optimal"])
def test_reinforce_is_unbiased_on_lqr(lqr, lqr_data, weights: str, baseline: str) -> None:
    p, K = lqr
    pol = LinearGaussianPolicy(p.n, p.m, init_std=SIGMA, init_gain=K)
    est = reinforce_gradient(pol, lqr_data, ReinforceConfig(weights=weights, baseline=baseline))
    _within(est.mean, est.stderr, p.gradient(K, SIGMA).ravel())


def test_learned_std_gradient_is_unbiased(lqr, lqr_data) -> None:
    """The score of log sigma as well: theta = [vec K, log sigma]."""
    p, K = lqr
    pol = LinearGaussianPolicy(p.n, p.m, init_std=SIGMA, init_gain=K, learn_std=True)
    est = reinforce_gradient(pol, lqr_data, ReinforceConfig(baseline="time"))
    exact = np.concatenate([p.gradient(K, SIGMA).ravel(), p.gradient_log_std(K, SIGMA)])
    _within(est.mean, est.stderr, exact)


def _stationary_value(p: LQRProblem, K: np.ndarray, sigma: float):
    """Exact discounted value of the stationary policy on an infinite horizon: V(x) = -(x'Px + c)."""
    F = p.A + p.B @ K
    M = p.Q + K.T @ p.R @ K
    P = scipy.linalg.solve_discrete_lyapunov(np.sqrt(p.gamma) * F.T, M)
    Su = sigma**2 * np.eye(p.m)
    c = (np.trace(p.R @ Su) + p.gamma * np.trace(P @ (p.B @ Su @ p.B.T + p.W))) / (1 - p.gamma)
    return P, (lambda obs: -(np.einsum("...i,ij,...j->...", obs, P, obs) + c))


@pytest.mark.parametrize(
    "config",
    [
        ReinforceConfig(weights="reward_to_go", baseline="value", gamma=0.9),
        ReinforceConfig(weights="q", baseline="none", gamma=0.9),
        ReinforceConfig(weights="q", baseline="value", gamma=0.9),
        ReinforceConfig(weights="advantage", gamma=0.9, lam=0.0),
        ReinforceConfig(weights="advantage", gamma=0.9, lam=0.7),
        ReinforceConfig(weights="advantage", gamma=0.9, lam=1.0),
        ReinforceConfig(weights="reward_to_go", baseline="optimal", gamma=0.9),
    ],
    ids=lambda c: f"{c.weights}-{c.baseline}-lam{c.lam}",
)
def test_critic_forms_are_unbiased_with_the_exact_value(config: ReinforceConfig) -> None:
    """Q- and advantage-based forms are unbiased when V is the true value: a discounted LQR whose
    horizon (150 steps at gamma = 0.9) makes the stationary value exact to ~1e-7."""
    base = default_problem(T=150, gamma=0.9)
    K = 0.5 * base.dare_gain()
    P, V = _stationary_value(base, K, SIGMA)
    p = LQRProblem(A=base.A, B=base.B, Q=base.Q, R=base.R, T=150, W=base.W, Sigma0=base.Sigma0, Q_T=P, gamma=0.9)
    data = lqr_dataset(p, K, SIGMA, 4000, np.random.default_rng(1))
    pol = LinearGaussianPolicy(p.n, p.m, init_std=SIGMA, init_gain=K)
    est = reinforce_gradient(pol, data, config, value_fn=V)
    _within(est.mean, est.stderr, p.gradient(K, SIGMA).ravel())


def test_variance_ordering_on_the_same_rollouts(lqr, lqr_data) -> None:
    """REINFORCE > reward-to-go > reward-to-go with a baseline (> with the optimal baseline)."""
    p, K = lqr
    pol = LinearGaussianPolicy(p.n, p.m, init_std=SIGMA, init_gain=K)
    var = {
        name: reinforce_gradient(pol, lqr_data, ReinforceConfig(weights=w, baseline=b)).variance()
        for name, (w, b) in {
            "reinforce": ("return", "none"),
            "reward_to_go": ("reward_to_go", "none"),
            "time_baseline": ("reward_to_go", "time"),
            "optimal_baseline": ("reward_to_go", "optimal"),
        }.items()
    }
    assert var["reinforce"] > var["reward_to_go"] > var["time_baseline"] > var["optimal_baseline"], var


@pytest.mark.parametrize("scheme", ["forward", "central"])
@pytest.mark.parametrize("perturbation", ["random", "coordinate"])
@pytest.mark.parametrize("crn", [True, False])
def test_finite_differences_match_the_exact_gradient(lqr, scheme, perturbation, crn) -> None:
    p, K = lqr
    scale = 0.05 if scheme == "central" else 0.01  # forward's O(scale) bias must stay below one s.e.
    cfg = FDConfig(scheme=scheme, perturbation=perturbation, common_random_numbers=crn, scale=scale,
                   n_perturbations=20)
    est = fd_gradient(lqr_evaluator(p, SIGMA, 1000), K.ravel(), cfg, np.random.default_rng(0))
    _within(est.mean, est.stderr, p.gradient(K, SIGMA).ravel())
    assert est.n_rollouts == (21_000 if scheme == "forward" else 40_000)


def test_common_random_numbers_reduce_fd_variance(lqr) -> None:
    p, K = lqr
    se = {crn: fd_gradient(lqr_evaluator(p, SIGMA, 500), K.ravel(),
                           FDConfig(scheme="central", common_random_numbers=crn, n_perturbations=10),
                           np.random.default_rng(3)).stderr for crn in (True, False)}
    assert np.all(se[True] < 0.2 * se[False])


def test_fd_rejects_perturbations_that_do_not_span(lqr) -> None:
    p, K = lqr
    with pytest.raises(ValueError, match="do not span the 2 parameters"):
        fd_gradient(lqr_evaluator(p, SIGMA, 10), K.ravel(),
                    FDConfig(perturbation="coordinate", n_perturbations=1), np.random.default_rng(0))


def test_softmax_bandit_score_matches_closed_form() -> None:
    """Two-armed bandit, pi(1) = sigmoid(theta): dJ/dtheta = p (1 - p) (r1 - r0)."""
    from policysearch.data import Dataset, Trajectory
    from policysearch.policies import TabularSoftmaxPolicy

    r = np.array([0.3, 1.7])
    theta = 0.8
    pol = TabularSoftmaxPolicy(1, 2)
    pol.set_flat(np.array([0.0, theta]))
    pr = 1 / (1 + np.exp(-theta))
    closed = pr * (1 - pr) * (r[1] - r[0])
    rng = np.random.default_rng(0)
    acts = (rng.random(40_000) < pr).astype(np.int64)
    data = Dataset(tuple(Trajectory(obs=np.zeros(2, np.int64), acts=np.array([a]), rews=np.array([r[a]]),
                                    terminated=True) for a in acts))
    est = reinforce_gradient(pol, data, ReinforceConfig(weights="return"))
    # theta = [logit of arm 0, logit of arm 1]: the gradients are -closed and +closed.
    _within(est.mean, est.stderr, np.array([-closed, closed]))
    # The exact expectation sum_a pi(a) grad log pi(a) r(a) from the policy's own scores:
    from policysearch.likelihood import per_step_scores

    S = per_step_scores(pol, np.zeros(2, np.int64), np.array([0, 1]))
    np.testing.assert_allclose((np.array([1 - pr, pr]) * r) @ S, [-closed, closed], rtol=1e-12)


# --- GAE -------------------------------------------------------------------------------------------


def test_gae_hand_computed_table() -> None:
    """r = [1, 0, 2], V = [0.5, 1.0, 1.5], V(x_3) = 2 (cut episode), gamma = 0.9, lambda = 0.5.

    delta_0 = 1 + 0.9*1.0 - 0.5 = 1.4;  delta_1 = 0 + 0.9*1.5 - 1.0 = 0.35;  delta_2 = 2 + 0.9*2 - 1.5 = 2.3
    A_2 = 2.3;  A_1 = 0.35 + 0.45*2.3 = 1.385;  A_0 = 1.4 + 0.45*1.385 = 2.02325
    """
    rews = np.array([[1.0, 0.0, 2.0]])
    v = np.array([[0.5, 1.0, 1.5]])
    m = np.ones((1, 3), bool)
    np.testing.assert_allclose(gae(rews, v, m, 0.9, 0.5, np.array([2.0])), [[2.02325, 1.385, 2.3]])
    # A terminated episode bootstraps with 0: delta_2 = 2 - 1.5.
    np.testing.assert_allclose(gae(rews, v, m, 0.9, 0.0, np.array([0.0]))[0, 2], 0.5)


def test_gae_lambda_identities(rng: np.random.Generator) -> None:
    from policysearch.advantages import returns_to_go, td_residuals

    N, T = 5, 12
    lengths = rng.integers(3, T + 1, N)
    m = np.arange(T)[None] < lengths[:, None]
    rews = np.where(m, rng.standard_normal((N, T)), 0.0)
    v = np.where(m, rng.standard_normal((N, T)), 0.0)
    boot = rng.standard_normal(N)
    np.testing.assert_allclose(gae(rews, v, m, 0.97, 0.0, boot), td_residuals(rews, v, m, 0.97, boot))
    np.testing.assert_allclose(gae(rews, v, m, 0.97, 1.0, boot),
                               np.where(m, returns_to_go(rews, m, 0.97, boot) - v, 0.0), atol=1e-12)


def test_truncated_episodes_bootstrap_terminated_do_not() -> None:
    from policysearch.advantages import bootstrap_values, returns_to_go

    boot = bootstrap_values(np.array([True, False]), np.array([10.0, 10.0]))
    np.testing.assert_array_equal(boot, [0.0, 10.0])
    g = returns_to_go(np.ones((2, 2)), np.ones((2, 2), bool), 0.5, boot)
    np.testing.assert_allclose(g, [[1.5, 1.0], [4.0, 6.0]])


def test_bad_estimator_configs_are_named() -> None:
    with pytest.raises(ValueError, match="weights must be one of"):
        ReinforceConfig(weights="returns")
    with pytest.raises(ValueError, match="GAE advantages already subtract V"):
        ReinforceConfig(weights="advantage", baseline="time")
    p = default_problem(T=3)
    data = lqr_dataset(p, p.dare_gain(), 0.5, 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="needs a value function"):
        reinforce_gradient(LinearGaussianPolicy(2, 1), data, ReinforceConfig(weights="advantage"))
