"""Seeded rollouts of a policy in a gymnasium env or vector env, returned as a `Dataset`.

Determinism: the env is reset with `seed` once (a vector env seeds sub-env i with seed + i, as
gymnasium does), later resets continue the env's own generator, and the policy's exploration
noise comes from a torch.Generator derived from the same seed. The same seed, env and policy
give the same numbers on the same machine.

Vector envs in both gymnasium autoreset modes (NEXT_STEP, the default, and SAME_STEP) are
supported; episodes are returned in the order they finish, and exactly `n_episodes` of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from policysearch.advantages import discounted_returns, reward_to_go
from policysearch.data import Dataset, DatasetMeta, Trajectory
from policysearch.policies import Policy

__all__ = ["Actor", "discounted_returns", "policy_actor", "reward_to_go", "rollout"]


@runtime_checkable
class Actor(Protocol):
    """Anything that maps a batch of observations to a batch of actions.

    Shapes: obs (B, *obs_shape) -> acts (B, *act_shape). `t` is the step index of each row (B,),
    for time-varying controllers such as trajectory-optimised feedback laws.
    """

    def __call__(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray: ...


def policy_actor(policy: Policy, *, seed: int, deterministic: bool = False) -> Actor:
    """A torch policy as an `Actor`: a frozen numpy copy sampling from a generator seeded by `seed`."""
    sampler = policy.numpy_sampler(np.random.default_rng(seed), deterministic=deterministic)
    return lambda obs, t: sampler(obs)


@dataclass
class _Buffer:
    obs: list[np.ndarray] = field(default_factory=list)
    acts: list[np.ndarray] = field(default_factory=list)
    rews: list[float] = field(default_factory=list)
    infos: dict[str, list[Any]] = field(default_factory=dict)

    def to_trajectory(self, final_obs: np.ndarray, terminated: bool, info_keys: Sequence[str]) -> Trajectory:
        return Trajectory(
            obs=np.stack([*self.obs, final_obs]),
            acts=np.stack(self.acts) if self.acts else np.zeros((0,)),
            rews=np.asarray(self.rews, dtype=np.float64),
            terminated=terminated,
            infos={k: np.asarray(self.infos[k]) for k in info_keys if k in self.infos},
        )


def _as_actor(policy: Policy | Actor, seed: int, deterministic: bool) -> Actor:
    if isinstance(policy, Policy):
        return policy_actor(policy, seed=seed, deterministic=deterministic)
    if callable(policy):
        return policy
    raise TypeError(f"policy must be a Policy or an Actor callable, got {type(policy).__name__}")


def rollout(
    env: gym.Env | VectorEnv,
    policy: Policy | Actor,
    *,
    n_episodes: int,
    seed: int,
    deterministic: bool = False,
    max_steps: int | None = None,
    info_keys: Sequence[str] = (),
    meta: DatasetMeta | None = None,
    progress: Callable[[int], None] | None = None,
) -> Dataset:
    """Run `n_episodes` episodes and return them as a `Dataset`.

    Args:
        env: a gymnasium env or vector env. Episodes end when the env says terminated/truncated,
            or after `max_steps` steps (recorded as truncated).
        policy: a `Policy` (sampled with a generator seeded from `seed`, or its mean when
            `deterministic`) or any `Actor` callable.
        info_keys: per-step `info` entries to record into `Trajectory.infos`.
        meta: dataset metadata; defaults to the env's id and source 'rollout'.
        progress: called with the number of finished episodes after each one.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be at least 1, got {n_episodes}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    actor = _as_actor(policy, seed, deterministic)
    if meta is None:
        spec = env.spec if isinstance(env, gym.Env) else getattr(env, "spec", None)
        meta = DatasetMeta(env_id=spec.id if spec is not None else None, source="rollout",
                           provenance={"seed": seed, "deterministic": deterministic})
    if isinstance(env, VectorEnv):
        if max_steps is not None:
            raise ValueError(
                "max_steps cannot cut vector-env episodes (the sub-env would not reset); "
                "wrap each sub-env in gymnasium.wrappers.TimeLimit instead"
            )
        trajs = _rollout_vector(env, actor, n_episodes, seed, info_keys, progress)
    else:
        trajs = _rollout_single(env, actor, n_episodes, seed, max_steps, info_keys, progress)
    return Dataset(tuple(trajs), meta)


def _record_infos(buf: _Buffer, info: dict[str, Any], keys: Sequence[str], index: int | None) -> None:
    for k in keys:
        if k not in info:
            continue
        if index is None:
            value = info[k]
        else:
            mask = info.get(f"_{k}")
            if mask is not None and not mask[index]:
                continue
            value = info[k][index]
        buf.infos.setdefault(k, []).append(np.asarray(value))


def _rollout_single(
    env: gym.Env, actor: Actor, n_episodes: int, seed: int, max_steps: int | None,
    info_keys: Sequence[str], progress: Callable[[int], None] | None,
) -> list[Trajectory]:
    trajs = []
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed if ep == 0 else None)
        buf = _Buffer()
        t = 0
        while True:
            act = actor(np.asarray(obs)[None], np.array([t]))[0]
            next_obs, rew, terminated, truncated, info = env.step(act)
            buf.obs.append(np.asarray(obs))
            buf.acts.append(np.asarray(act))
            buf.rews.append(float(rew))
            _record_infos(buf, info, info_keys, None)
            obs = next_obs
            t += 1
            if terminated or truncated or (max_steps is not None and t >= max_steps):
                trajs.append(buf.to_trajectory(np.asarray(obs), bool(terminated), info_keys))
                break
        if progress is not None:
            progress(ep + 1)
    return trajs


def _rollout_vector(
    env: VectorEnv, actor: Actor, n_episodes: int, seed: int,
    info_keys: Sequence[str], progress: Callable[[int], None] | None,
) -> list[Trajectory]:
    mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode == AutoresetMode.DISABLED:
        raise ValueError("vector envs with autoreset_mode=DISABLED are not supported; use NEXT_STEP or SAME_STEP")
    n = env.num_envs
    obs, _ = env.reset(seed=seed)
    bufs = [_Buffer() for _ in range(n)]
    t = np.zeros(n, dtype=np.int64)
    resetting = np.zeros(n, dtype=bool)  # NEXT_STEP: this step only resets env i
    trajs: list[Trajectory] = []
    while len(trajs) < n_episodes:
        acts = np.asarray(actor(np.asarray(obs), t))
        next_obs, rews, terms, truncs, infos = env.step(acts)
        for i in range(n):
            if resetting[i]:
                resetting[i] = False
                continue
            bufs[i].obs.append(np.asarray(obs[i]))
            bufs[i].acts.append(np.asarray(acts[i]))
            bufs[i].rews.append(float(rews[i]))
            _record_infos(bufs[i], infos, info_keys, i)
            t[i] += 1
            if terms[i] or truncs[i]:
                if mode == AutoresetMode.SAME_STEP:
                    final = np.asarray(infos["final_obs"][i])
                else:
                    final = np.asarray(next_obs[i])
                if len(trajs) < n_episodes:
                    trajs.append(bufs[i].to_trajectory(final, bool(terms[i]), info_keys))
                    if progress is not None:
                        progress(len(trajs))
                bufs[i] = _Buffer()
                t[i] = 0
                resetting[i] = mode == AutoresetMode.NEXT_STEP
        obs = next_obs
    return trajs
