from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from policysearch.envs.lqr import default_problem, lqr_dataset
from policysearch.learners import PGConfig, make_state, train, update
from policysearch.learning import IterationRecord, StopRule, run_iterations
from policysearch.policies import LinearGaussianPolicy
from policysearch.reinforce import ReinforceConfig, reinforce_gradient
from policysearch.value import ValueConfig, ValueFunction


def test_sgd_update_moves_by_lr_times_the_estimate() -> None:
    p = default_problem(T=10)
    K = 0.5 * p.dare_gain()
    data = lqr_dataset(p, K, 0.5, 200, np.random.default_rng(0))
    est = ReinforceConfig(weights="reward_to_go", baseline="time")
    cfg = PGConfig(estimator=est, step="sgd", lr=0.01, value=None)
    pol = LinearGaussianPolicy(2, 1, init_std=0.5, init_gain=K)
    g = reinforce_gradient(pol, data, est).mean
    state = make_state(cfg, pol, 2, seed=0)
    update(pol, data, cfg, state, fitted=False)
    np.testing.assert_allclose(pol.get_flat(), K.ravel() + 0.01 * g, rtol=1e-10)


def test_natural_update_with_learning_rate_is_lr_times_fisher_inverse_gradient() -> None:
    p = default_problem(T=10)
    K = 0.5 * p.dare_gain()
    data = lqr_dataset(p, K, 0.5, 300, np.random.default_rng(1))
    est = ReinforceConfig(weights="reward_to_go")
    cfg = PGConfig(estimator=est, step="natural", max_kl=None, lr=0.5, damping=0.0, cg_iters=10, value=None)
    pol = LinearGaussianPolicy(2, 1, init_std=0.5, init_gain=K)
    g = reinforce_gradient(pol, data, est).mean
    obs = np.concatenate([tr.obs[:-1] for tr in data])
    F_s = obs.T @ obs / len(obs) / 0.25  # per-state Fisher of a linear-Gaussian policy
    update(pol, data, cfg, make_state(cfg, pol, 2, seed=0), fitted=False)
    np.testing.assert_allclose(pol.get_flat(), K.ravel() + 0.5 * np.linalg.solve(F_s, g), rtol=1e-8)


def test_value_function_fits_a_quadratic() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2000, 3))
    y = -(x**2 @ np.array([1.0, 2.0, 0.5])) + 3.0
    for cfg in (ValueConfig(hidden=(32, 32), optimizer="lbfgs", epochs=20),
                ValueConfig(hidden=(32, 32), optimizer="adam", epochs=60, lr=1e-2)):
        opt = cfg.optimizer
        v = ValueFunction(3, cfg, seed=0)
        v.fit(x, y)
        xt = rng.standard_normal((1000, 3))
        yt = -(xt**2 @ np.array([1.0, 2.0, 0.5])) + 3.0
        r2 = 1 - np.mean((v(xt) - yt) ** 2) / np.var(yt)
        assert r2 > 0.95, (opt, r2)
    with pytest.raises(ValueError, match="must be finite"):
        v.fit(x, np.full(len(x), np.nan))


def test_stop_rules() -> None:
    def step(it: int) -> IterationRecord:
        return IterationRecord(it, env_steps=100, episodes=1, mean_return=float(it))

    assert run_iterations(step, StopRule(10)).stopped == "iterations"
    res = run_iterations(step, StopRule(10, max_env_steps=350))
    assert res.stopped == "env_steps" and res.total_env_steps == 400
    res = run_iterations(step, StopRule(10, target_return=3))
    assert res.stopped == "target" and len(res.curve.records) == 4
    assert res.steps_to_reach(2, use_eval=False) == 300
    with pytest.raises(ValueError, match="n_iterations must be at least 1"):
        StopRule(0)


def test_train_records_curve_and_evaluates_by_steps() -> None:
    env = gym.make_vec("CartPole-v1", num_envs=4, vectorization_mode="vector_entry_point")
    from policysearch.policies import SoftmaxPolicy

    pol = SoftmaxPolicy(4, 2, seed=0)
    cfg = PGConfig(episodes_per_batch=4, eval_every_steps=200, eval_episodes=4, value=ValueConfig(hidden=(8,)))
    seen: list[IterationRecord] = []
    res = train(cfg, env, pol, StopRule(5), seed=0, callback=seen.append)
    assert len(seen) == 5 and res.curve.records == seen
    steps = res.curve.env_steps
    assert np.all(np.diff(steps) > 0)
    evaluated = [r.eval_return is not None for r in seen]
    crossings = np.diff(np.concatenate([[0], steps]) // 200) > 0
    assert evaluated == crossings.tolist()
    # Same seed, same curve.
    pol2 = SoftmaxPolicy(4, 2, seed=0)
    res2 = train(cfg, env, pol2, StopRule(5), seed=0)
    np.testing.assert_array_equal(res2.curve.returns, res.curve.returns)
    np.testing.assert_array_equal(pol2.get_flat(), pol.get_flat())


def test_bad_pg_configs() -> None:
    with pytest.raises(ValueError, match="needs a value function"):
        PGConfig(value=None)
    with pytest.raises(ValueError, match="step must be one of"):
        PGConfig(step="rmsprop")
