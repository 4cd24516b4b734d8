"""Minari exchange against the real minari: a round trip with a working `recover_environment()`,
and BC learning from an import."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from irl.bc import BCConfig, train_bc
from policysearch.data import Dataset, Trajectory
from policysearch.policies import MLPGaussianPolicy

HAS_MINARI = importlib.util.find_spec("minari") is not None


needs_minari = pytest.mark.skipif(not HAS_MINARI, reason="minari not installed (pip install -e '.[minari]')")


@needs_minari
def test_minari_round_trip_and_recovered_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, arm_dataset,
                                             same_data) -> None:
    from policysearch.data.minari import export_minari, import_minari, recover_environment

    data = arm_dataset()
    path = export_minari(data, "psuite/planar2-test-v0", root=tmp_path)
    same_data(data, import_minari(path))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    import minari

    ds = minari.load_dataset("psuite/planar2-test-v0")
    assert ds.total_episodes == len(data) and ds.total_steps == data.n_steps
    for ep, tr in zip(ds.iterate_episodes(), data, strict=True):
        np.testing.assert_array_equal(ep.observations, tr.obs)
        np.testing.assert_array_equal(ep.actions, tr.acts)
        assert bool(ep.terminations[-1]) == tr.terminated and bool(ep.truncations[-1]) != tr.terminated
    env = ds.recover_environment()
    assert env.unwrapped.robot.spec.name == "planar2"
    # without the sidecar: the arrays and the env spec still come through
    (path / "psuite.npz").unlink()
    back = import_minari("psuite/planar2-test-v0")
    assert all(np.array_equal(a.obs, b.obs) and np.array_equal(a.infos["K"], b.infos["K"])
               for a, b in zip(data, back, strict=True))
    assert back.meta.env_id == "psuite/ArmReach-v0" and back.meta.dt == pytest.approx(data.meta.dt)
    assert recover_environment(back).unwrapped.robot.spec.name == "planar2"
    with pytest.raises(FileExistsError):
        export_minari(data, "psuite/planar2-test-v0", root=tmp_path)
    with pytest.raises(FileNotFoundError, match="no local Minari dataset 'psuite/absent-v0'"):
        import_minari("psuite/absent-v0")


@needs_minari
def test_bc_learns_from_imported_minari(tmp_path: Path, linear_expert_dataset, bc_error) -> None:
    from policysearch.data.minari import export_minari, import_minari

    data, W = linear_expert_dataset(np.random.default_rng(2))
    path = export_minari(data, "psuite/linear-v0", root=tmp_path)
    (path / "psuite.npz").unlink()
    assert bc_error(import_minari(path), W) < 1e-3
    pol = MLPGaussianPolicy(8, 2, hidden=(16,), seed=0)
    train_bc(pol, import_minari(path), BCConfig(epochs=5, seed=0))  # the MLP path runs on it too


@needs_minari
def test_relabelled_rewards_and_terminations_in_the_hdf5_file_win(tmp_path: Path, arm_dataset) -> None:
    """Edit rewards and terminations inside main_data.hdf5 after an export: the import returns
    the file's values and records the disagreement; strict refuses."""
    import h5py

    from policysearch.data.minari import export_minari, import_minari
    from policysearch.data.sidecar import SidecarMismatch

    data = arm_dataset()  # episode 1 terminated, 0 and 2 cut
    path = export_minari(data, "psuite/relabel-v0", root=tmp_path)
    with h5py.File(path / "data" / "main_data.hdf5", "r+") as f:
        f["episode_0/rewards"][...] = 3.0
        term = f["episode_1/terminations"][...]
        term[-1] = False
        f["episode_1/terminations"][...] = term
    with pytest.warns(UserWarning, match="differ from their sidecar"):
        back = import_minari(path)
    np.testing.assert_array_equal(back[0].rews, np.full(len(data[0]), 3.0))
    np.testing.assert_array_equal(back[2].rews, data[2].rews)
    assert [tr.terminated for tr in back] == [False, False, False]
    report = back.meta.provenance["imported_from"]["sidecar"]
    assert report["disagreements"] == 2
    with pytest.raises(SidecarMismatch):
        import_minari(path, strict=True)


@needs_minari
@pytest.mark.parametrize("bad", ["psuite/no-version", "../escape-v0", "psuite/../x-v0", "a b-v0", ""])
def test_bad_dataset_ids_are_refused_before_anything_is_written(tmp_path: Path, bad: str, arm_dataset) -> None:
    from policysearch.data.minari import MinariFormatError, export_minari, import_minari

    with pytest.raises(MinariFormatError, match="is not a Minari dataset id"):
        export_minari(arm_dataset(), bad, root=tmp_path / "root")
    assert not (tmp_path / "root").exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(MinariFormatError, match="is not a Minari dataset id"):
        import_minari(bad)


@needs_minari
def test_minari_refuses_episodes_without_steps_and_malformed_files(tmp_path: Path, arm_dataset) -> None:
    from policysearch.data.minari import MinariFormatError, export_minari, import_minari

    empty = Trajectory(obs=np.zeros((1, 9)), acts=np.zeros((0, 2)), rews=np.zeros(0))
    data = arm_dataset()
    with pytest.raises(ValueError, match=r"episodes without steps: episode\(s\) \[0\]"):
        export_minari(Dataset((empty,), data.meta), "psuite/empty-v0", root=tmp_path)
    path = export_minari(data, "psuite/broken-v0", root=tmp_path)
    (path / "data" / "main_data.hdf5").write_bytes(b"not hdf5")
    with pytest.raises(MinariFormatError, match=r"main_data\.hdf5|not a readable Minari dataset"):
        import_minari(path)
