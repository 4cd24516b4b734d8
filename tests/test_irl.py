from __future__ import annotations

import numpy as np
import pytest

from irl.bc import BCConfig, tabular_bc, train_bc
from irl.maxmargin import (
    ApprenticeshipConfig,
    apprenticeship,
    closest_mixture,
    max_margin_weights,
)
from irl.mdp import (
    TabularMDP,
    feature_expectations,
    mc_feature_expectations,
    policy_evaluation,
    policy_iteration,
    sample_trajectories,
    tabular_planner,
    value_iteration,
)
from policysearch.data import Dataset, Trajectory
from policysearch.envs.gridworld import GridWorld, sparse_random_weights
from policysearch.policies import LinearGaussianPolicy, load_policy, save_policy


def _linear_data(rng: np.random.Generator, n: int = 4000):
    K = np.array([[1.5, -2.0, 0.5], [0.2, 0.0, -1.0]])
    k = np.array([0.3, -0.7])
    x = rng.normal([1.0, -2.0, 0.5], [1.0, 3.0, 0.2], size=(n, 3))
    a = x @ K.T + k + 0.3 * rng.standard_normal((n, 2))
    trajs = [Trajectory(obs=np.vstack([x[i : i + 10], x[i + 9 : i + 10]]), acts=a[i : i + 10], rews=np.zeros(10))
             for i in range(0, n, 10)]
    return Dataset(tuple(trajs)), x, a


def test_bc_on_linear_gaussian_data_recovers_least_squares(rng) -> None:
    """The fitted affine map equals the least-squares solution; the observation normaliser (fitted
    on the data, stored in the policy) reparameterises the map without changing it."""
    data, _, _ = _linear_data(rng)
    tr = data.transitions()
    X = np.hstack([tr.obs, np.ones((len(tr.obs), 1))])
    coef, *_ = np.linalg.lstsq(X, tr.acts, rcond=None)  # (4, 2): [K'; k']
    pol = LinearGaussianPolicy(3, 2, bias=True)
    # Full-batch Adam, so the optimiser's own noise does not blur the comparison.
    train_bc(pol, data, BCConfig(loss="mse", epochs=3000, lr=0.01, batch_size=len(tr.obs), val_fraction=0.0))
    np.testing.assert_allclose(pol.normalizer.mean.numpy(), tr.obs.mean(axis=0))
    # Compare the fitted affine map on the raw observations (normalisation reparameterises it).
    probe = np.vstack([np.zeros(3), np.eye(3)])
    fitted = pol.act(probe)
    expected = np.hstack([probe, np.ones((4, 1))]) @ coef
    np.testing.assert_allclose(fitted, expected, atol=1e-4)


def test_bc_gaussian_nll_learns_the_noise(rng) -> None:
    data, _, _ = _linear_data(rng)
    pol = LinearGaussianPolicy(3, 2, bias=True, learn_std=True, init_std=1.0)
    res = train_bc(pol, data, BCConfig(loss="gaussian_nll", epochs=300, lr=0.02, batch_size=512, patience=50))
    np.testing.assert_allclose(pol.std.detach().numpy(), [0.3, 0.3], rtol=0.05)
    assert len(res.val_loss) == len(res.train_loss) and res.val_loss[res.best_epoch] == min(res.val_loss)


def test_bc_early_stopping_and_exact_reload(tmp_path, rng) -> None:
    data, x, _ = _linear_data(rng, n=500)
    from policysearch.policies import MLPGaussianPolicy

    pol = MLPGaussianPolicy(3, 2, hidden=(64, 64), seed=0)
    res = train_bc(pol, data, BCConfig(epochs=2000, lr=3e-3, val_fraction=0.3, patience=15))
    assert res.stopped_early and len(res.train_loss) < 2000
    save_policy(pol, tmp_path / "bc.pt")
    back = load_policy(tmp_path / "bc.pt")
    np.testing.assert_array_equal(back.act(x[:20]), pol.act(x[:20]))
    np.testing.assert_array_equal(back.normalizer.mean.numpy(), pol.normalizer.mean.numpy())


def test_bc_bad_input_is_named() -> None:
    pol = LinearGaussianPolicy(3, 2)
    with pytest.raises(ValueError, match="empty dataset"):
        train_bc(pol, Dataset(()), BCConfig())
    with pytest.raises(ValueError, match=r"observation has shape \(10, 4\), expected \(\.\.\., 3\)"):
        bad = Dataset((Trajectory(obs=np.zeros((11, 4)), acts=np.zeros((10, 2)), rews=np.zeros(10)),))
        train_bc(pol, bad, BCConfig(epochs=1))
    from policysearch.data import Transitions

    nan = Transitions(obs=np.full((5, 3), np.nan), acts=np.zeros((5, 2)), rews=np.zeros(5), next_obs=np.zeros((5, 3)),
                      terminated=np.zeros(5, bool), episode=np.zeros(5, int), t=np.arange(5))
    with pytest.raises(ValueError, match="obs contain NaN"):
        train_bc(pol, nan, BCConfig(epochs=1))
    with pytest.raises(ValueError, match="mse needs continuous actions"):
        from policysearch.policies import SoftmaxPolicy

        d = Dataset((Trajectory(obs=np.zeros((3, 3)), acts=np.array([0, 1]), rews=np.zeros(2)),))
        train_bc(SoftmaxPolicy(3, 2), d, BCConfig(epochs=1, val_fraction=0.0))


def test_tabular_bc_counts() -> None:
    trajs = (Trajectory(obs=np.array([0, 0, 1, 1]), acts=np.array([2, 2, 1]), rews=np.zeros(3)),
             Trajectory(obs=np.array([0, 1, 2]), acts=np.array([1, 1]), rews=np.zeros(2)))
    probs = tabular_bc(Dataset(trajs), 4, 3)
    np.testing.assert_allclose(probs[0], [0, 1 / 3, 2 / 3])
    np.testing.assert_allclose(probs[1], [0, 1, 0])
    np.testing.assert_allclose(probs[3], [1 / 3] * 3)  # never visited: uniform
    det = tabular_bc(Dataset(trajs), 4, 3, deterministic=True)
    np.testing.assert_array_equal(det[0], [0, 0, 1])
    grouped = tabular_bc(Dataset(trajs), 4, 3, groups=np.array([0, 0, 1, 1]))
    np.testing.assert_allclose(grouped[1], [0, 3 / 5, 2 / 5])


# --- the max-margin QP --------------------------------------------------------------------------


def test_svm_qp_matches_a_case_solved_by_hand_and_its_kkt_conditions() -> None:
    """mu_E - mu_1 = (1, 0), mu_E - mu_2 = (0, 2): min ||w||^2 s.t. w1 >= 1, 2 w2 >= 1 -> w = (1, 1/2)."""
    mu_E = np.array([1.0, 2.0])
    mus = np.array([[0.0, 2.0], [1.0, 0.0]])
    res = max_margin_weights(mu_E, mus, form="svm", solver="OSQP")
    assert res.status == "optimal" and res.solver == "OSQP"
    np.testing.assert_allclose(res.raw_w, [1.0, 0.5], atol=1e-7)
    assert res.margin == pytest.approx(1 / np.sqrt(1.25), abs=1e-7)
    # KKT: 2 w = sum_j lambda_j d_j, lambda >= 0, lambda_j (d_j'w - 1) = 0, d_j'w >= 1.
    D = mu_E - mus
    lam = res.duals
    assert lam is not None and np.all(lam >= -1e-8)
    np.testing.assert_allclose(2 * res.raw_w, D.T @ lam, atol=1e-6)
    np.testing.assert_allclose(lam * (D @ res.raw_w - 1), 0.0, atol=1e-6)
    assert np.all(D @ res.raw_w >= 1 - 1e-7)


def test_svm_and_epigraph_forms_agree(rng) -> None:
    mu_E = rng.random(6)
    mus = mu_E - rng.random((4, 6)) * 0.5 - 0.05  # the expert leads in every feature: separable
    svm = max_margin_weights(mu_E, mus, form="svm")
    epi = max_margin_weights(mu_E, mus, form="epigraph")
    assert epi.solver == "CLARABEL"
    np.testing.assert_allclose(svm.w, epi.w, atol=1e-5)
    assert svm.margin == pytest.approx(epi.margin, rel=1e-5)
    # The margin is attained: min_j w'(mu_E - mu_j) = t.
    assert float(np.min((mu_E - mus) @ svm.w)) == pytest.approx(svm.margin, rel=1e-6)


def test_expert_inside_the_hull_reports_infeasible_with_zero_margin() -> None:
    mus = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    res = max_margin_weights(np.array([0.5, 0.5]), mus)
    assert res.status == "infeasible" and res.margin == 0.0
    assert max_margin_weights(np.array([0.5, 0.5]), mus, form="epigraph").margin == 0.0
    lam, dist, _ = closest_mixture(np.array([0.5, 0.5]), mus)
    assert dist < 1e-6 and lam.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(mus.T @ lam, [0.5, 0.5], atol=1e-6)


def test_qp_bad_input() -> None:
    with pytest.raises(ValueError, match="feature dimension mismatch: mu_E has 3 features"):
        max_margin_weights(np.zeros(3), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="must be finite"):
        max_margin_weights(np.array([np.nan, 0.0]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="OSQP \\(a QP solver\\) cannot take"):
        max_margin_weights(np.ones(2), np.zeros((1, 2)), form="epigraph", solver="OSQP")


# --- tabular MDP solvers -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_world():
    w = GridWorld(size=16, macro=4, weights=sparse_random_weights(16, np.random.default_rng(3)))
    return w, TabularMDP.from_gridworld(w, 0.95)


def test_value_iteration_matches_policy_evaluation_of_its_greedy_policy(small_world) -> None:
    w, m = small_world
    R = m.reward(w.weights)
    vi = value_iteration(m, R, tol=1e-12)
    np.testing.assert_allclose(policy_evaluation(m, R, vi.policy), vi.V, atol=1e-9)
    pi = policy_iteration(m, R)
    np.testing.assert_allclose(pi.V, vi.V, atol=1e-9)
    # The Bellman optimality equation holds for the policy-iteration value.
    np.testing.assert_allclose(m.q_values(R, pi.V).max(axis=1), pi.V, atol=1e-9)


def test_exact_feature_expectations_match_monte_carlo(small_world, rng) -> None:
    w, m = small_world
    pi = policy_iteration(m, m.reward(w.weights)).policy
    mu = feature_expectations(m, pi)
    assert mu.sum() == pytest.approx(1.0)  # (1 - gamma) scaling of one-hot features
    # mu' w = (1 - gamma) E[V(s_0)]: the value and the feature expectations agree.
    V = policy_evaluation(m, m.reward(w.weights), pi)
    assert mu @ w.weights == pytest.approx((1 - m.gamma) * m.D0 @ V)
    data = sample_trajectories(m, pi, 4000, 300, rng)  # gamma^300 ~ 2e-7: truncation is negligible
    mc = mc_feature_expectations(data, m.phi, m.gamma)
    assert np.all(np.abs(mc.mean - mu) < 4 * mc.stderr + 1e-12)


def test_mdp_bad_input(small_world) -> None:
    _, m = small_world
    with pytest.raises(ValueError, match=r"reward weights have shape \(3,\), expected \(16,\)"):
        m.reward(np.zeros(3))
    with pytest.raises(ValueError, match="empty dataset"):
        mc_feature_expectations(Dataset(()), m.phi, 0.9)
    with pytest.raises(ValueError, match="rows must sum to 1"):
        import scipy.sparse as sp

        TabularMDP((sp.csr_matrix(np.eye(2) * 0.5),), np.eye(2), np.array([0.5, 0.5]), 0.9)


@pytest.mark.parametrize("method", ["max_margin", "projection"])
def test_apprenticeship_recovers_expert_performance(small_world, method: str) -> None:
    w, m = small_world
    R_true = m.reward(w.weights)
    expert = policy_iteration(m, R_true)
    mu_E = feature_expectations(m, expert.policy)
    pi0 = np.zeros(m.n_states, dtype=np.int64)
    res = apprenticeship(mu_E, tabular_planner(m), ApprenticeshipConfig(method=method, epsilon=1e-3,
                                                                         max_iterations=100),
                         initial=(pi0, feature_expectations(m, pi0)))
    assert res.converged and res.history[-1].t <= 1e-3
    values = np.array([m.D0 @ policy_evaluation(m, R_true, p) for p in res.policies])
    # The episode-level mixture's value is sum_j lambda_j V(pi_j) = w*' (sum_j lambda_j mu_j) / (1 - gamma).
    assert res.mixture @ values >= 0.99 * (m.D0 @ expert.V)
    # Abbeel & Ng's guarantee: |w*'(mu_mix - mu_E)| <= ||w*||_2 ||mu_mix - mu_E||.
    gap = abs(w.weights @ (res.mus.T @ res.mixture - mu_E))
    assert gap <= np.linalg.norm(w.weights) * res.mixture_distance + 1e-9
