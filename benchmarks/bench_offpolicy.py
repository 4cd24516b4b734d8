"""The suite's DQN, DDPG and TD3 against stable-baselines3's, side by side with the same settings:
rl-zoo3's tuned hyper-parameters for each task (hyperparams/dqn.yml CartPole-v1, ddpg.yml and
td3.yml Pendulum-v1; psuite/ArmReach-v0 with td3.yml's pybullet defaults, those of
ReacherBulletEnv-v0, the zoo's closest reacher).

Protocol, the same for both sides: every EVAL_EVERY env steps, 10 deterministic episodes through
`policysearch.rollout` (the same code for both); steps to threshold = the env steps at the first
evaluation whose mean return reaches the threshold (CartPole 475, the registered one; Pendulum
-200; ArmReach: success in 90 % of episodes), "not reached" within the zoo's budget otherwise;
wall time up to that point, evaluation included. Medians over BENCH_SEEDS seeds (5; DQN on
CartPole over 20: its steps to 475 vary tenfold across seeds on both sides, so five seeds'
median says little), then ours / SB3 as ratios. Target (issue 19): steps within +-20 %, wall time <= 1.0x.
Both sides run torch with one thread, BENCH_WORKERS runs at a time (default: the cores), each in
its own process, ours and SB3's of one seed side by side so that both see the same load. The
ArmReach rows take hours (3e5-step budgets at one gradient step per env step; about half as
long on 2 cores as one run at a time) and run only with BENCH_ARM=1.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from policysearch.fitting import torch_threads
from policysearch.offpolicy import ddpg, dqn
from policysearch.rollout import rollout

N_SEEDS = int(os.environ.get("BENCH_SEEDS", "5"))
WORKERS = int(os.environ.get("BENCH_WORKERS", str(os.cpu_count() or 1)))
EVAL_EPISODES = 10
HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Task:
    env_id: str
    budget: int
    eval_every: int
    threshold: float
    """Mean return (or success rate, `success=True`) to reach."""
    zoo: dict[str, Any]
    """rl-zoo3's settings, SB3's keyword names."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    success: bool = False
    seeds: int | None = None
    """Seeds 0..seeds-1; None: BENCH_SEEDS (5)."""


CARTPOLE = Task("CartPole-v1", 50_000, 1000, 475.0, {
    "learning_rate": 2.3e-3, "batch_size": 64, "buffer_size": 100_000, "learning_starts": 1000, "gamma": 0.99,
    "target_update_interval": 10, "train_freq": 256, "gradient_steps": 128, "exploration_fraction": 0.16,
    "exploration_final_eps": 0.04, "net_arch": [256, 256]}, seeds=20)
PENDULUM = Task("Pendulum-v1", 20_000, 1000, -200.0, {
    "gamma": 0.98, "buffer_size": 200_000, "learning_starts": 10_000, "noise_std": 0.1, "gradient_steps": 1,
    "train_freq": 1, "learning_rate": 1e-3, "batch_size": 256, "net_arch": [400, 300]})
ARM = Task("psuite/ArmReach-v0", 300_000, 10_000, 0.9, {
    "gamma": 0.98, "buffer_size": 200_000, "learning_starts": 10_000, "noise_std": 0.1, "gradient_steps": 1,
    "train_freq": 1, "learning_rate": 7e-4, "batch_size": 256, "net_arch": [400, 300]},
    env_kwargs={"robot": "planar2"}, success=True)


def score(task: Task, env: gym.Env, actor: Callable[[np.ndarray, np.ndarray], np.ndarray], seed: int) -> float:
    data = rollout(env, actor, n_episodes=EVAL_EPISODES, seed=seed, info_keys=("success",) if task.success else ())
    if task.success:
        return float(np.mean([bool(tr.infos["success"][-1]) for tr in data]))
    return float(np.mean([tr.rews.sum() for tr in data]))


class Clock:
    """Evaluates on schedule and remembers the first step at which the threshold is reached."""

    def __init__(self, task: Task, seed: int) -> None:
        self.task, self.seed, self.t0 = task, seed, time.perf_counter()
        self.env = gym.make(task.env_id, **task.env_kwargs)
        self.reached: tuple[float, float] = (np.inf, np.inf)

    def check(self, step: int, actor: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> bool:
        if score(self.task, self.env, actor, 10_000 + self.seed) >= self.task.threshold:
            self.reached = (float(step), time.perf_counter() - self.t0)
            return True
        return False


def ours(algo: str, task: Task, seed: int) -> tuple[float, float]:
    z = task.zoo
    env = gym.make(task.env_id, **task.env_kwargs)
    clock = Clock(task, seed)
    space = env.observation_space
    if algo == "DQN":
        cfg_q = dqn.DQNConfig(total_steps=task.budget, lr=z["learning_rate"], batch_size=z["batch_size"],
                              buffer_size=z["buffer_size"], learning_starts=z["learning_starts"], gamma=z["gamma"],
                              target_update_interval=z["target_update_interval"], train_freq=z["train_freq"],
                              gradient_steps=z["gradient_steps"],
                              eps_steps=round(z["exploration_fraction"] * task.budget),
                              eps_end=z["exploration_final_eps"], hidden=tuple(z["net_arch"]),
                              log_interval=task.eval_every)
        dqn.train(cfg_q, env, seed=seed, callback=lambda rec, res: clock.check(int(rec["step"]), res.actor(space)))
        return clock.reached
    cfg = ddpg.from_zoo(algo, z, total_steps=task.budget, log_interval=task.eval_every)
    ddpg.train(cfg, env, seed=seed, callback=lambda rec, res: clock.check(int(rec["step"]), res.policy(space)))
    return clock.reached


def sb3(algo: str, task: Task, seed: int) -> tuple[float, float]:
    from stable_baselines3 import DDPG, DQN, TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    z = dict(task.zoo)
    env = gym.make(task.env_id, **task.env_kwargs)
    clock = Clock(task, seed)
    policy_kwargs = {"net_arch": z.pop("net_arch")}
    if algo == "DQN":
        model: Any = DQN("MlpPolicy", env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **z)
    else:
        n = env.action_space.shape[0]  # type: ignore[index]
        noise = NormalActionNoise(np.zeros(n), z.pop("noise_std") * np.ones(n))
        cls = TD3 if algo == "TD3" else DDPG
        model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, action_noise=noise,
                    policy_kwargs=policy_kwargs, **z)

    def actor(obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    class Every(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % task.eval_every == 0:
                return not clock.check(self.num_timesteps, actor)
            return True

    with torch_threads(1):
        model.learn(total_timesteps=task.budget, callback=Every())
    return clock.reached


def _job(side: str, algo: str, task: Task, seed: int) -> tuple[float, float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return (ours if side == "ours" else sb3)(algo, task, seed)


def run_jobs(jobs: Sequence[tuple[str, str, Task, int]], workers: int = WORKERS) -> list[tuple[float, float]]:
    """(steps to threshold, wall) of each (side "ours" | "sb3", algorithm, task, seed), in order,
    `workers` at a time in fresh processes (spawned: a forked child of a process that has run
    torch can hang in its thread pool), one at a time in this process with workers=1."""
    if workers <= 1 or len(jobs) <= 1:
        return [_job(*j) for j in jobs]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    added = str(HERE) not in sys.path
    if added:  # a spawned child starts with this process's sys.path, and imports this module by name
        sys.path.append(str(HERE))
    try:
        with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
            return list(pool.map(_job, *zip(*jobs, strict=True)))
    finally:
        if added:
            sys.path.remove(str(HERE))


def main() -> list[dict]:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return [{"benchmark": "off-policy vs SB3",
                 "note": "stable-baselines3 not installed: pip install -e '.[bench]'"}]
    cases = [("DQN", CARTPOLE), ("DDPG", PENDULUM), ("TD3", PENDULUM)]
    if os.environ.get("BENCH_ARM") == "1":
        cases += [("DDPG", ARM), ("TD3", ARM)]
    jobs = [(side, algo, task, s) for algo, task in cases for s in range(task.seeds or N_SEEDS)
            for side in ("ours", "sb3")]
    results = iter(run_jobs(jobs))  # in the jobs' order: per case, per seed, ours then SB3's
    rows = []
    for algo, task in cases:
        mine, theirs = [], []
        for _ in range(task.seeds or N_SEEDS):
            mine.append(next(results))
            theirs.append(next(results))
        steps_o, wall_o = (float(np.median([r[k] for r in mine])) for k in (0, 1))
        steps_s, wall_s = (float(np.median([r[k] for r in theirs])) for k in (0, 1))
        rows.append({
            "algorithm": algo, "task": task.env_id, "budget": task.budget,
            "reached (ours / SB3)": f"{sum(np.isfinite(r[0]) for r in mine)}/{len(mine)} / "
                                    f"{sum(np.isfinite(r[0]) for r in theirs)}/{len(theirs)}",
            "median steps ours": steps_o, "median steps SB3": steps_s,
            "steps ratio (target 0.8-1.2)": steps_o / steps_s if np.isfinite(steps_s) else float("nan"),
            "wall ratio (target <= 1)": wall_o / wall_s if np.isfinite(wall_s) else float("nan"),
            "steps per seed (ours; SB3)": " ".join(f"{r[0]:.0f}" for r in mine) + "; "
                                          + " ".join(f"{r[0]:.0f}" for r in theirs)})
    if os.environ.get("BENCH_ARM") != "1":
        rows.append({"algorithm": "DDPG, TD3", "task": ARM.env_id, "budget": ARM.budget,
                     "reached (ours / SB3)": "not run: BENCH_ARM=1 runs it (hours)"})
    return rows
