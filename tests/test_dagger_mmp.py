from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from typer.testing import CliRunner

from irl.bc import BCConfig, train_bc
from irl.dagger import DAggerConfig, LinearExpert, MixtureActor, dagger
from irl.mmp import GridMap, MMPConfig, cell_costs, cosine, mmp, path_loss, random_feature_maps
from policysearch.envs.lqr import default_problem
from policysearch.policies import LinearGaussianPolicy
from policysearch.rollout import rollout
from reproduce.cli import app


def test_dagger_with_a_linear_expert_recovers_its_gain() -> None:
    """Linear expert, linear learner, exact labels: the aggregate least-squares fit is the expert."""
    p = default_problem(T=15)
    K = p.dare_gain()
    env = gym.make("psuite/LQR-v0", problem=p)
    learner = LinearGaussianPolicy(2, 1, init_std=0.3)

    def fit(data):
        train_bc(learner, data, BCConfig(epochs=400, lr=0.05, batch_size=10_000, val_fraction=0.0,
                                         normalize_obs=False))
        sampler = learner.numpy_sampler(np.random.default_rng(0))
        return lambda obs, t: sampler(obs)

    def collect(actor, n, seed):
        return rollout(env, actor, n_episodes=n, seed=seed)

    seen = []
    res = dagger(LinearExpert(K), fit, collect, DAggerConfig(n_rounds=3, episodes_per_round=20), seed=0,
                 callback=seen.append)
    assert [r.beta for r in seen] == [1.0, 0.0, 0.0]
    assert [r.n_labels for r in seen] == [300, 600, 900]
    np.testing.assert_allclose(learner.gain(), K, rtol=1e-3)
    # The aggregate holds the expert's labels, not the executed actions.
    tr = res.aggregate[-1]
    np.testing.assert_allclose(tr.acts, tr.obs[:-1] @ K.T, rtol=1e-12)


def test_beta_schedules_and_mixture() -> None:
    assert [DAggerConfig(schedule="exponential", p=0.5).beta(i) for i in (1, 2, 3)] == [1.0, 0.5, 0.25]
    assert [DAggerConfig().beta(i) for i in (1, 2)] == [1.0, 0.0]
    expert = LinearExpert(np.array([[1.0]]))
    mix = MixtureActor(expert, lambda o, t: np.zeros((len(o), 1)), 0.3, np.random.default_rng(0))
    a = mix(np.ones((20_000, 1)), np.zeros(20_000))
    share = float(np.mean(a == 1.0))
    assert abs(share - 0.3) < 4 * np.sqrt(0.3 * 0.7 / 20_000)
    with pytest.raises(ValueError, match="needs a learner"):
        MixtureActor(expert, None, 0.5, np.random.default_rng(0))


def test_mmp_recovers_the_cost_direction() -> None:
    rng = np.random.default_rng(0)
    w_star = np.array([4.0, 0.0, 8.0, 1.0, 0.5])
    maps = random_feature_maps(4, (24, 24), 4, rng)
    paths = [m.plan(cell_costs(m, w_star, 1e-3)) for m in maps]
    res = mmp(maps, paths, MMPConfig(regularizer=1e-3, step_size=20.0, n_iterations=80))
    assert cosine(res.w, w_star) > 0.9
    assert res.train_loss[-1] < res.train_loss[0]


def test_planner_finds_the_cheap_corridor_and_path_features() -> None:
    f = np.ones((5, 5, 1))
    f[1:4, 2, 0] = 0.01  # a cheap column from (1, 2) to (3, 2)
    m = GridMap(f, (0, 2), (4, 2))
    path = m.plan(cell_costs(m, np.array([1.0]), 1e-3))
    np.testing.assert_array_equal(path, [2, 7, 12, 17, 22])
    assert m.path_features(path)[0] == pytest.approx(0.03 + 1.0)
    assert path_loss(path, path) == 0.0
    with pytest.raises(ValueError, match="non-negative"):
        GridMap(-f, (0, 0), (1, 1))
    with pytest.raises(ValueError, match="one example path per map"):
        mmp([m], [], MMPConfig())


@pytest.mark.parametrize("name", ["ross-2011-dagger", "ratliff-2006-mmp"])
def test_fast_irl_reproductions_pass(tmp_path, name: str) -> None:
    res = CliRunner().invoke(app, ["reproduce", name, "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "results.json").read_text())["passed"] is True


@pytest.mark.slow
def test_abbeel_ng_quick_passes(tmp_path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "abbeel-ng-2004", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output


def test_abbeel_ng_fast_twin() -> None:
    """A 32 x 32 world (64 macrocells of 4 x 4): max-margin reaches epsilon = 0.01; the projection
    method's distance never increases (its projections only move closer to mu_E) and falls below
    0.02 within 80 iterations (it converges like Frank-Wolfe, much more slowly on this small world);
    apprenticeship from 100 expert trajectories reaches 95 % of the expert's value."""
    from irl.maxmargin import ApprenticeshipConfig, apprenticeship
    from irl.mdp import (
        TabularMDP,
        feature_expectations,
        mc_feature_expectations,
        policy_evaluation,
        policy_iteration,
        sample_trajectories,
        tabular_planner,
    )
    from policysearch.envs.gridworld import GridWorld, sparse_random_weights

    rng = np.random.default_rng(0)
    w_star = sparse_random_weights(64, rng)
    world = GridWorld(size=32, macro=8, weights=w_star)
    mdp = TabularMDP.from_gridworld(world, 0.99)
    R = mdp.reward(w_star)
    expert = policy_iteration(mdp, R)
    pi0 = rng.integers(0, 4, mdp.n_states)
    init = (pi0, feature_expectations(mdp, pi0))
    mu_E = feature_expectations(mdp, expert.policy)
    res = apprenticeship(mu_E, tabular_planner(mdp), ApprenticeshipConfig(method="max_margin", epsilon=0.01,
                                                                           max_iterations=80), initial=init)
    assert res.converged
    res = apprenticeship(mu_E, tabular_planner(mdp), ApprenticeshipConfig(method="projection", epsilon=0.01,
                                                                           max_iterations=80), initial=init)
    t = np.array([h.t for h in res.history])
    assert np.all(np.diff(t) <= 1e-12) and t[-1] < 0.02
    data = sample_trajectories(mdp, expert.policy, 100, 500, np.random.default_rng(1))
    mu_hat = mc_feature_expectations(data, mdp.phi, 0.99).mean
    res = apprenticeship(mu_hat, tabular_planner(mdp), ApprenticeshipConfig(method="projection", epsilon=0.01,
                                                                             max_iterations=20), initial=init)
    values = np.array([mdp.D0 @ policy_evaluation(mdp, R, p) for p in res.policies])
    assert res.mixture @ values >= 0.95 * (mdp.D0 @ expert.V)
