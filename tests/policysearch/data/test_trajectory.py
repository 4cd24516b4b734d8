"""`Trajectory`, `Dataset`, `Transitions`: validation, immutability and flattening."""

from __future__ import annotations

import numpy as np
import pytest

from policysearch.data import (
    Dataset,
    Trajectory,
)


def test_trajectory_validates_shapes() -> None:
    with pytest.raises(ValueError, match=r"obs has 3 rows, expected len\(acts\) \+ 1 = 5"):
        Trajectory(obs=np.zeros((3, 2)), acts=np.zeros((4, 1)), rews=np.zeros(4))
    with pytest.raises(ValueError, match=r"rews has shape \(3,\), expected \(4,\)"):
        Trajectory(obs=np.zeros((5, 2)), acts=np.zeros((4, 1)), rews=np.zeros(3))
    with pytest.raises(ValueError, match=r"infos\['k'\] has shape \(3,\)"):
        Trajectory(obs=np.zeros((5, 2)), acts=np.zeros((4, 1)), rews=np.zeros(4), infos={"k": np.zeros(3)})
    with pytest.raises(ValueError, match="acts has 1 non-finite"):
        Trajectory(obs=np.zeros((3, 2)), acts=np.array([[0.0], [np.nan]]), rews=np.zeros(2))


def test_trajectory_is_frozen_and_copies_its_inputs() -> None:
    obs = np.zeros((3, 2))
    tr = Trajectory(obs=obs, acts=np.zeros((2, 1)), rews=np.zeros(2))
    obs[0, 0] = 1.0
    assert tr.obs[0, 0] == 0.0
    with pytest.raises(ValueError):
        tr.obs[0, 0] = 2.0  # read-only
    with pytest.raises(AttributeError):
        tr.terminated = True  # type: ignore[misc]


def test_dataset_rejects_inconsistent_episodes(rng: np.random.Generator, random_trajectory) -> None:
    a = random_trajectory(rng, 3)
    b = Trajectory(obs=np.zeros((4, 5)), acts=np.zeros((3, 2), np.float32), rews=np.zeros(3))
    with pytest.raises(ValueError, match=r"trajectories\[1\].obs has per-step shape \(5,\)"):
        Dataset((a, b))


def test_transitions_flatten_in_order(rng: np.random.Generator, random_dataset) -> None:
    ds = random_dataset(rng)
    tr = ds.transitions()
    assert len(tr) == ds.n_steps == 13
    np.testing.assert_array_equal(tr.obs[5], ds[1].obs[0])
    np.testing.assert_array_equal(tr.next_obs[4], ds[0].obs[5])
    assert tr.terminated.tolist() == [False] * 5 + [True] + [False] * 7
    assert tr.episode.tolist() == [0] * 5 + [1] + [2] * 7
    np.testing.assert_allclose(ds.returns(), [t.rews.sum() for t in ds])


@pytest.mark.parametrize(("kwargs", "error", "match"), [
    ({"infos": {"K": np.full((3, 2), np.nan)}}, ValueError, r"infos\['K'\] has 6 non-finite"),
    ({"episode_info": {"c": np.array(np.inf)}}, ValueError, r"episode_info\['c'\] has 1 non-finite"),
    ({"acts": np.ones((3, 2), dtype=complex)}, TypeError, "acts must be a numeric"),
    ({"infos": {"name": np.array(["a", "b", "c"])}}, TypeError, r"infos\['name'\] must be a numeric"),
    ({"terminated": "no"}, TypeError, "terminated must be a bool, got str 'no'"),
    ({"terminated": 1}, TypeError, "terminated must be a bool, got int"),
    ({"rews": np.arange(3)}, TypeError, "rews must be floats"),
])
def test_non_finite_complex_string_and_non_bool_values_are_refused(kwargs, error, match: str) -> None:
    base = {"obs": np.zeros((4, 2)), "acts": np.zeros((3, 2)), "rews": np.zeros(3)}
    with pytest.raises(error, match=match):
        Trajectory(**{**base, **kwargs})
