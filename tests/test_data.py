from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from policysearch.data import (
    Dataset,
    DatasetFileError,
    DatasetMeta,
    Trajectory,
    dataset_from_trajectories,
    load_dataset,
    save_dataset,
)
from policysearch.data import io as data_io


def _traj(rng: np.random.Generator, T: int, *, terminated: bool = False, dtype=np.float64) -> Trajectory:
    return Trajectory(
        obs=rng.standard_normal((T + 1, 3)).astype(dtype),
        acts=rng.standard_normal((T, 2)).astype(np.float32),
        rews=rng.standard_normal(T),
        terminated=terminated,
        infos={"gain": rng.standard_normal((T, 2, 3)), "success": rng.random(T) > 0.5},
        episode_info={"iterations": np.int64(rng.integers(100)), "cost": np.float64(rng.random())},
    )


def _dataset(rng: np.random.Generator) -> Dataset:
    return dataset_from_trajectories(
        [_traj(rng, 5), _traj(rng, 1, terminated=True), _traj(rng, 7)],
        env_id="psuite/LQR-v0", robot=None, dt=0.05, source="test",
        provenance={"seed": 3, "nested": {"a": [1, 2]}},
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


def test_dataset_rejects_inconsistent_episodes(rng: np.random.Generator) -> None:
    a = _traj(rng, 3)
    b = Trajectory(obs=np.zeros((4, 5)), acts=np.zeros((3, 2), np.float32), rews=np.zeros(3))
    with pytest.raises(ValueError, match=r"trajectories\[1\].obs has per-step shape \(5,\)"):
        Dataset((a, b))


def test_transitions_flatten_in_order(rng: np.random.Generator) -> None:
    ds = _dataset(rng)
    tr = ds.transitions()
    assert len(tr) == ds.n_steps == 13
    np.testing.assert_array_equal(tr.obs[5], ds[1].obs[0])
    np.testing.assert_array_equal(tr.next_obs[4], ds[0].obs[5])
    assert tr.terminated.tolist() == [False] * 5 + [True] + [False] * 7
    assert tr.episode.tolist() == [0] * 5 + [1] + [2] * 7
    np.testing.assert_allclose(ds.returns(), [t.rews.sum() for t in ds])


def test_save_load_round_trip_is_exact(tmp_path, rng: np.random.Generator) -> None:
    ds = _dataset(rng)
    path = save_dataset(ds, tmp_path / "d.npz")
    back = load_dataset(path)
    assert back.equals(ds)
    assert back[0].acts.dtype == np.float32 and back[0].infos["success"].dtype == bool
    assert back.meta.provenance["nested"] == {"a": [1, 2]}
    # An empty dataset round-trips too.
    empty = Dataset((), DatasetMeta(source="empty"))
    assert load_dataset(save_dataset(empty, tmp_path / "e.npz")).equals(empty)


def test_truncated_file_is_refused(tmp_path, rng: np.random.Generator) -> None:
    path = save_dataset(_dataset(rng), tmp_path / "d.npz")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(DatasetFileError, match=r"truncated, corrupted or not an \.npz"):
        load_dataset(path)


def test_other_schema_version_is_refused(tmp_path, rng: np.random.Generator) -> None:
    arrays = data_io.dataset_arrays(_dataset(rng))
    meta = json.loads(str(arrays["__meta__"]))
    meta["schema_version"] = 99
    arrays["__meta__"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v99.npz", **arrays)
    with pytest.raises(DatasetFileError, match=r"schema_version 99 is not supported .*supported: \[1\]"):
        load_dataset(tmp_path / "v99.npz")


def test_wrong_shape_field_is_refused(tmp_path, rng: np.random.Generator) -> None:
    arrays = data_io.dataset_arrays(_dataset(rng))
    arrays["rews"] = arrays["rews"][:-1]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(DatasetFileError, match="field 'rews' has 12 rows, expected 13"):
        load_dataset(tmp_path / "bad.npz")
    arrays = data_io.dataset_arrays(_dataset(rng))
    arrays["infos/gain"] = arrays["infos/gain"][:-2]
    np.savez(tmp_path / "bad2.npz", **arrays)
    with pytest.raises(DatasetFileError, match="field 'infos/gain' has 11 rows, expected 13"):
        load_dataset(tmp_path / "bad2.npz")
    arrays = data_io.dataset_arrays(_dataset(rng))
    arrays["obs"] = np.concatenate([arrays["obs"][:, :2], arrays["obs"][:, :2]])[: len(arrays["obs"])]
    arrays["obs"][0, 0] = np.nan
    np.savez(tmp_path / "bad3.npz", **arrays)
    with pytest.raises(DatasetFileError, match="episode 0: obs has 1 non-finite"):
        load_dataset(tmp_path / "bad3.npz")
    with zipfile.ZipFile(tmp_path / "bad4.npz", "w") as z:
        z.writestr("hello.txt", "not a dataset")
    with pytest.raises(DatasetFileError, match="missing field '__format__'"):
        load_dataset(tmp_path / "bad4.npz")


def test_interrupted_save_leaves_previous_file_intact(tmp_path, rng: np.random.Generator, monkeypatch) -> None:
    old = _dataset(rng)
    path = save_dataset(old, tmp_path / "d.npz")
    before = path.read_bytes()

    def exploding_savez(f, **arrays):
        f.write(b"PK\x03\x04 partial bytes")
        raise KeyboardInterrupt("simulated interruption in the middle of the write")

    monkeypatch.setattr(data_io.np, "savez", exploding_savez)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(_dataset(rng), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]  # no temporary left behind
    monkeypatch.undo()
    assert load_dataset(path).equals(old)


def test_missing_file_and_bad_metadata(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no dataset file"):
        load_dataset(tmp_path / "nope.npz")
    with pytest.raises(ValueError, match="dt must be a positive"):
        DatasetMeta(dt=-1.0)
    with pytest.raises(ValueError, match="unknown dataset metadata field"):
        DatasetMeta.from_dict({"colour": "red"})
