"""Rollout overhead on the LQR env: `policysearch.rollout` with a torch LinearGaussianPolicy vs a
hand-written loop of `env.step` with the same gain applied in numpy (the baseline), same run."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from policysearch.envs.lqr import default_problem
from policysearch.policies import LinearGaussianPolicy
from policysearch.rollout import rollout


def main() -> list[dict]:
    p = default_problem(T=50)
    K = 0.8 * p.dare_gain()
    env = gym.make("psuite/LQR-v0", problem=p)
    n_eps = 400
    rng = np.random.default_rng(0)

    t0 = time.perf_counter()
    for ep in range(n_eps):
        x, _ = env.reset(seed=ep)
        done = False
        while not done:
            x, _, term, trunc, _ = env.step(K @ x + 0.5 * rng.standard_normal(1))
            done = term or trunc
    raw = n_eps * p.T / (time.perf_counter() - t0)

    pol = LinearGaussianPolicy(2, 1, init_std=0.5, init_gain=K)
    t0 = time.perf_counter()
    rollout(env, pol, n_episodes=n_eps, seed=0)
    ours = n_eps * p.T / (time.perf_counter() - t0)
    return [{"what": "LQR env steps/s", "raw env.step loop": raw, "policysearch.rollout": ours,
             "ratio (ours / raw)": ours / raw}]
