"""Learning tests: policy gradients solve CartPole-v1 and Pendulum-v1 (slow tier), with fast twins
in the default run. Thresholds: CartPole's registered 475 (mean of 100 episodes), Pendulum better
than -200 (no threshold is registered; trained agents reach about -150 to -200)."""

from __future__ import annotations

import gymnasium as gym
import pytest

from policysearch.learners import PGConfig, train
from policysearch.learning import StopRule
from policysearch.policies import LinearGaussianPolicy, MLPGaussianPolicy, SoftmaxPolicy
from policysearch.reinforce import ReinforceConfig
from policysearch.rollout import rollout
from policysearch.value import ValueConfig


def _cartpole(seed: int, rule: StopRule) -> tuple[SoftmaxPolicy, object]:
    env = gym.make_vec("CartPole-v1", num_envs=8, vectorization_mode="vector_entry_point")
    eval_env = gym.make_vec("CartPole-v1", num_envs=10, vectorization_mode="vector_entry_point")
    pol = SoftmaxPolicy(4, 2, hidden=(32,), seed=seed)
    cfg = PGConfig(step="adam", lr=0.01, episodes_per_batch=8, eval_every=2, eval_episodes=10)
    return pol, train(cfg, env, pol, rule, seed=seed, eval_env=eval_env)


def _pendulum(seed: int, rule: StopRule) -> tuple[MLPGaussianPolicy, object]:
    env = gym.make_vec("Pendulum-v1", num_envs=16, vectorization_mode="sync")
    pol = MLPGaussianPolicy(3, 1, hidden=(64, 64), init_std=1.0, seed=seed)
    cfg = PGConfig(estimator=ReinforceConfig(weights="advantage", gamma=0.95, lam=0.95, discount_scores=False,
                                             normalize=True),
                   step="natural", max_kl=0.02, episodes_per_batch=16, eval_every=5, eval_episodes=16,
                   value=ValueConfig(hidden=(64, 64), lr=1e-3, epochs=20))
    return pol, train(cfg, env, pol, rule, seed=seed)


def _held_out_return(env_id: str, pol, n: int = 100) -> float:
    return float(rollout(gym.make(env_id), pol, n_episodes=n, seed=10_000, deterministic=True).returns().mean())


def test_cartpole_fast_twin() -> None:
    """REINFORCE + GAE (Adam) passes 200 on CartPole within 40k steps (random play: ~22)."""
    pol, res = _cartpole(0, StopRule(60, max_env_steps=40_000, target_return=200))
    assert res.stopped == "target", res.curve.to_dict()["eval_return"]
    assert _held_out_return("CartPole-v1", pol, 20) > 150


@pytest.mark.slow
def test_cartpole_reaches_the_registered_threshold() -> None:
    pol, res = _cartpole(0, StopRule(300, max_env_steps=300_000, target_return=490))
    assert res.stopped == "target"
    assert _held_out_return("CartPole-v1", pol) >= 475


def test_pendulum_fast_twin() -> None:
    """The natural fixed-KL step with GAE lifts Pendulum from about -1200 past -700 in 10 iterations."""
    pol, res = _pendulum(0, StopRule(10))
    assert res.curve.records[0].mean_return < -1000
    assert _held_out_return("Pendulum-v1", pol, 20) > -700


@pytest.mark.slow
def test_pendulum_beats_minus_200() -> None:
    pol, res = _pendulum(0, StopRule(150, max_env_steps=500_000, target_return=-170))
    assert res.stopped == "target"
    assert _held_out_return("Pendulum-v1", pol) > -200


def test_lqr_natural_gradient_learner_approaches_the_optimum() -> None:
    """On the LQR env (the Peters & Schaal task: fixed start, exploration in the actions) natural
    gradient ascent with an optimal-baseline GPOMDP estimate gets 95 % of the way from the initial
    to the optimal stationary return within 5 iterations of 20 episodes (exact J evaluates it)."""
    from reproduce.peters_schaal_2008 import SIGMA, make_task

    task = make_task("well scaled", 1.0)
    env = gym.make("psuite/LQR-v0", problem=task.problem)
    pol = LinearGaussianPolicy(2, 1, init_std=SIGMA, init_gain=task.K0)
    cfg = PGConfig(estimator=ReinforceConfig(weights="reward_to_go", baseline="optimal"), step="natural",
                   max_kl=None, lr=30.0, episodes_per_batch=20, value=None)
    train(cfg, env, pol, StopRule(5), seed=0)
    assert task.progress(pol.gain()) > 0.95
