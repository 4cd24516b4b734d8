"""Datasets the format tests share: random episodes with every kind of info (the native format's
tests), arm-shaped ones (the LeRobot and Minari exchanges), and the equality an import must meet."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from irl.bc import BCConfig, train_bc
from policysearch.arm.model import load_robot
from policysearch.arm.task import ReachTask
from policysearch.data import Dataset, DatasetMeta, Trajectory, dataset_from_trajectories
from policysearch.policies import LinearGaussianPolicy


def _random_trajectory(rng: np.random.Generator, T: int, *, terminated: bool = False,
                       dtype: type = np.float64) -> Trajectory:
    """T steps of 3-d observations (`dtype`), float32 actions, per-step and per-episode infos."""
    return Trajectory(
        obs=rng.standard_normal((T + 1, 3)).astype(dtype),
        acts=rng.standard_normal((T, 2)).astype(np.float32),
        rews=rng.standard_normal(T),
        terminated=terminated,
        infos={"gain": rng.standard_normal((T, 2, 3)), "success": rng.random(T) > 0.5},
        episode_info={"iterations": np.int64(rng.integers(100)), "cost": np.float64(rng.random())},
    )


def _random_dataset(rng: np.random.Generator) -> Dataset:
    """Three episodes of 5, 1 (terminated) and 7 steps, with nested provenance."""
    return dataset_from_trajectories(
        [_random_trajectory(rng, 5), _random_trajectory(rng, 1, terminated=True), _random_trajectory(rng, 7)],
        env_id="psuite/LQR-v0", robot=None, dt=0.05, source="test",
        provenance={"seed": 3, "nested": {"a": [1, 2]}},
    )


def _arm_dataset(n: int = 3, T: int = 6, seed: int = 0) -> Dataset:
    """Arm-shaped episodes (planar2 observations) with per-step and per-episode infos; episode i is
    terminated when i is odd, cut otherwise."""
    rng = np.random.default_rng(seed)
    spec = load_robot("planar2").spec
    od = ReachTask(spec).obs_dim
    trajs = tuple(
        Trajectory(obs=rng.standard_normal((T + 1, od)) * 0.3, acts=rng.uniform(-1, 1, (T, 2)),
                   rews=rng.standard_normal(T), terminated=bool(i % 2), infos={"K": rng.standard_normal((T, 2, 4))},
                   episode_info={"target": rng.standard_normal(3), "solver_status": np.int64(i)})
        for i in range(n))
    return Dataset(trajs, DatasetMeta(env_id="psuite/ArmReach-v0", robot="planar2", dt=spec.dt, source="trajopt",
                                      provenance={"seed": seed}))


def _same_data(a: Dataset, b: Dataset) -> None:
    """b, imported, holds a's episodes exactly and a's metadata, its provenance plus `imported_from`."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.equals(y)
    ma, mb = a.meta.to_dict(), b.meta.to_dict()
    assert "imported_from" in mb["provenance"]
    mb["provenance"].pop("imported_from")
    assert ma == mb


def _linear_expert_dataset(rng: np.random.Generator) -> tuple[Dataset, np.ndarray]:
    """20 episodes whose actions are a = W obs exactly, so BC's least-squares answer is W: (data, W)."""
    W = rng.uniform(-0.5, 0.5, (2, 8))
    trajs = []
    for _ in range(20):
        obs = rng.standard_normal((11, 8))
        trajs.append(Trajectory(obs=obs, acts=obs[:-1] @ W.T, rews=np.zeros(10)))
    return Dataset(tuple(trajs), DatasetMeta(env_id="psuite/ArmReach-v0", robot="planar2", dt=0.05)), W


def _bc_error(data: Dataset, W: np.ndarray) -> float:
    """The largest entry of |K - W| after BC fits a linear policy's gain K to `data`."""
    pol = LinearGaussianPolicy(8, 2, init_std=0.1)
    train_bc(pol, data, BCConfig(epochs=300, lr=3e-2, normalize_obs=False, val_fraction=0.0, seed=0))
    return float(np.max(np.abs(pol.K.detach().numpy() - W)))


@pytest.fixture(scope="session")
def random_trajectory() -> Callable[..., Trajectory]:
    return _random_trajectory


@pytest.fixture(scope="session")
def random_dataset() -> Callable[[np.random.Generator], Dataset]:
    return _random_dataset


@pytest.fixture(scope="session")
def arm_dataset() -> Callable[..., Dataset]:
    return _arm_dataset


@pytest.fixture(scope="session")
def same_data() -> Callable[[Dataset, Dataset], None]:
    return _same_data


@pytest.fixture(scope="session")
def linear_expert_dataset() -> Callable[[np.random.Generator], tuple[Dataset, np.ndarray]]:
    return _linear_expert_dataset


@pytest.fixture(scope="session")
def bc_error() -> Callable[[Dataset, np.ndarray], float]:
    return _bc_error
