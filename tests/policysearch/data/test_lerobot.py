"""LeRobot v3.0 exchange against the real lerobot 0.4.4: exact round trips, datasets made by
LeRobot imported exactly, refused inputs, images, and BC learning from an import."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from policysearch.data import Dataset, DatasetMeta, Trajectory, load_dataset, save_dataset
from policysearch.data.lerobot import LeRobotFormatError, export_lerobot, import_lerobot

HAS_LEROBOT = importlib.util.find_spec("lerobot") is not None


needs_lerobot = pytest.mark.skipif(not HAS_LEROBOT, reason="lerobot not installed (make test installs it: "
                                                           "pip install --no-deps lerobot==0.4.4 + .[lerobot-deps])")


def test_lerobot_export_import_is_exact_through_npz(tmp_path: Path, arm_dataset, same_data) -> None:
    data = arm_dataset()
    save_dataset(data, tmp_path / "d.npz")
    export_lerobot(load_dataset(tmp_path / "d.npz"), tmp_path / "lr")
    back = import_lerobot(tmp_path / "lr")
    same_data(data, back)
    prov = back.meta.provenance["imported_from"]
    assert prov["format"] == "lerobot" and prov["codebase_version"] == "v3.0"
    assert prov["path"] == str((tmp_path / "lr").resolve())


def test_lerobot_frames_without_sidecar(tmp_path: Path, arm_dataset) -> None:
    """A foreign dataset (no sidecar): F frames become F - 1 steps, the last action is kept."""
    data = arm_dataset()
    export_lerobot(data, tmp_path / "lr")
    (tmp_path / "lr" / "meta" / "psuite.npz").unlink()
    back = import_lerobot(tmp_path / "lr")
    for x, y in zip(data, back, strict=True):
        np.testing.assert_array_equal(y.obs, x.obs.astype(np.float32))
        np.testing.assert_array_equal(y.acts, x.acts.astype(np.float32))
        np.testing.assert_array_equal(y.rews, x.rews.astype(np.float32))
        np.testing.assert_array_equal(y.episode_info["lerobot/final_action"], x.acts[-1].astype(np.float32))
    assert back.meta.dt == pytest.approx(data.meta.dt) and back.meta.robot == "planar2"
    # and a second round trip through our export reproduces those frames exactly
    export_lerobot(back, tmp_path / "lr2")
    (tmp_path / "lr2" / "meta" / "psuite.npz").unlink()
    again = import_lerobot(tmp_path / "lr2")
    for x, y in zip(back, again, strict=True):
        assert np.array_equal(x.obs, y.obs) and np.array_equal(x.acts, y.acts)
        assert np.array_equal(x.episode_info["lerobot/final_action"], y.episode_info["lerobot/final_action"])


def test_lerobot_rejects_unknown_version_and_missing_keys(tmp_path: Path, arm_dataset) -> None:
    export_lerobot(arm_dataset(), tmp_path / "lr")
    info_path = tmp_path / "lr" / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    with pytest.raises(LeRobotFormatError, match=r"no observation feature 'observation\.image'"):
        import_lerobot(tmp_path / "lr", obs_key="observation.image")
    info["codebase_version"] = "v2.1"
    info_path.write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match=r"'v2.1' is not supported; supported: \['v3.0'\]"):
        import_lerobot(tmp_path / "lr")
    with pytest.raises(LeRobotFormatError, match=r"no meta/info\.json"):
        import_lerobot(tmp_path)


def test_lerobot_export_leaves_nothing_on_failure(tmp_path: Path, arm_dataset) -> None:
    with pytest.raises(ValueError, match="empty dataset"):
        export_lerobot(Dataset((), DatasetMeta(dt=0.05)), tmp_path / "lr")
    export_lerobot(arm_dataset(), tmp_path / "lr")
    with pytest.raises(FileExistsError, match="exists"):
        export_lerobot(arm_dataset(), tmp_path / "lr")
    no_dt = Dataset(arm_dataset().trajectories, DatasetMeta())
    with pytest.raises(ValueError, match="control step dt"):
        export_lerobot(no_dt, tmp_path / "other")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lr"]


def test_lerobot_nan_frames_are_named(tmp_path: Path, arm_dataset) -> None:
    import pyarrow.parquet as pq

    export_lerobot(arm_dataset(), tmp_path / "lr")
    (tmp_path / "lr" / "meta" / "psuite.npz").unlink()
    f = tmp_path / "lr" / "data" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(f)
    rows = t.to_pylist()
    rows[9]["observation.state"][0] = float("nan")  # episode 1 (episodes have 7 frames)
    import pyarrow as pa

    pq.write_table(pa.Table.from_pylist(rows, schema=t.schema), f)
    with pytest.raises(LeRobotFormatError, match=r"episode 1: obs has 1 non-finite value"):
        import_lerobot(tmp_path / "lr")


@pytest.fixture(scope="module")
def lerobot_dataset_cls():
    """LeRobotDataset, imported beside the CPU torch.

    lerobot imports torchvision at module level; the only torchvision wheel for torch 2.13 is
    CUDA-linked and fails to register its operators beside the CPU torch ("operator
    torchvision::nms does not exist"). Declaring the two operator schemas it looks up first
    lets it import; nothing here calls them (no detection ops, no video decoding).
    """
    if not HAS_LEROBOT:
        pytest.skip("lerobot not installed")
    for op in ("nms", "qnms"):
        try:
            torch.library.define(f"torchvision::{op}", "(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
        except RuntimeError:
            pass  # already defined (a real torchvision loaded, or a second call)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset


@needs_lerobot
def test_lerobot_loads_our_export_with_equal_frames(tmp_path: Path, lerobot_dataset_cls, arm_dataset) -> None:
    data = arm_dataset()
    export_lerobot(data, tmp_path / "lr")
    ds = lerobot_dataset_cls("local/psuite", root=tmp_path / "lr")
    assert ds.meta.total_episodes == len(data) and ds.fps == round(1 / data.meta.dt)
    assert len(ds) == data.n_steps + len(data)
    i = 0
    for tr in data:
        for t in range(len(tr) + 1):
            frame = ds[i]
            np.testing.assert_array_equal(frame["observation.state"].numpy(), tr.obs[t].astype(np.float32))
            a = tr.acts[min(t, len(tr) - 1)]
            np.testing.assert_array_equal(frame["action"].numpy(), a.astype(np.float32))
            assert int(frame["frame_index"]) == t and bool(frame["next.done"]) == (t == len(tr))
            i += 1


@needs_lerobot
def test_dataset_made_by_lerobot_is_imported_exactly(tmp_path: Path, lerobot_dataset_cls) -> None:
    rng = np.random.default_rng(0)
    feats = {"observation.state": {"dtype": "float32", "shape": (4,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = lerobot_dataset_cls.create(repo_id="local/made", fps=25, root=tmp_path / "made", features=feats,
                                    robot_type="planar2", use_videos=False)
    lengths = [5, 8]
    for n in lengths:
        for _ in range(n):
            ds.add_frame({"observation.state": rng.standard_normal(4).astype(np.float32),
                          "action": rng.uniform(-1, 1, 2).astype(np.float32), "task": "reach the target"})
        ds.save_episode()
    ds.finalize()
    reloaded = lerobot_dataset_cls("local/made", root=tmp_path / "made")
    ours = import_lerobot(tmp_path / "made")
    assert [len(tr) + 1 for tr in ours] == lengths
    assert ours.meta.dt == pytest.approx(1 / 25) and ours.meta.robot == "planar2"
    assert ours.meta.provenance["tasks"] == ["reach the target"]
    i = 0
    for tr in ours:
        for t in range(len(tr) + 1):
            frame = reloaded[i]
            np.testing.assert_array_equal(tr.obs[t], frame["observation.state"].numpy())
            act = tr.acts[t] if t < len(tr) else tr.episode_info["lerobot/final_action"]
            np.testing.assert_array_equal(act, frame["action"].numpy())
            i += 1


def test_bc_learns_from_imported_lerobot(tmp_path: Path, linear_expert_dataset, bc_error) -> None:
    data, W = linear_expert_dataset(np.random.default_rng(1))
    export_lerobot(data, tmp_path / "lr")
    (tmp_path / "lr" / "meta" / "psuite.npz").unlink()  # learn from the frames alone
    imported = import_lerobot(tmp_path / "lr")
    assert bc_error(imported, W) < 1e-3  # float32 frames, exact linear labels


@needs_lerobot
def test_lerobot_image_features_are_carried_when_asked(tmp_path: Path, lerobot_dataset_cls) -> None:
    rng = np.random.default_rng(3)
    feats = {"observation.state": {"dtype": "float32", "shape": (2,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None},
             "observation.image": {"dtype": "image", "shape": (8, 6, 3), "names": ["height", "width", "channels"]}}
    ds = lerobot_dataset_cls.create(repo_id="local/img", fps=10, root=tmp_path / "img", features=feats,
                                    use_videos=False)
    images = rng.integers(0, 255, (4, 8, 6, 3), dtype=np.uint8)
    for img in images:
        ds.add_frame({"observation.state": rng.standard_normal(2).astype(np.float32),
                      "action": rng.standard_normal(2).astype(np.float32), "observation.image": img, "task": "t"})
    ds.save_episode()
    ds.finalize()
    plain = import_lerobot(tmp_path / "img")
    assert "observation.image" not in plain[0].infos
    ours = import_lerobot(tmp_path / "img", image_keys=["observation.image"])
    np.testing.assert_array_equal(ours[0].infos["observation.image"], images[:-1])  # PNG is lossless
    np.testing.assert_array_equal(ours[0].episode_info["observation.image/final"], images[-1])
    with pytest.raises(LeRobotFormatError, match="not 'image'"):
        import_lerobot(tmp_path / "img", image_keys=["action"])


def _rewrite_data(root: Path, **columns: np.ndarray) -> None:
    """Replace columns of the exported parquet file (as a user relabelling the data would)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = root / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    for name, values in columns.items():
        table = table.set_column(table.column_names.index(name), name, pa.array(values))
    pq.write_table(table, path)


def test_relabelled_rewards_and_dones_in_the_files_win_over_the_sidecar(tmp_path: Path, arm_dataset) -> None:
    """Edit next.reward and next.done in the parquet after an export: the import returns the files'
    values, records where they differ from the sidecar, and with strict refuses them."""
    import pyarrow.parquet as pq

    from policysearch.data.sidecar import SidecarMismatch

    data = arm_dataset(n=3, T=6)  # episode 1 is terminated, episodes 0 and 2 are cut
    root = export_lerobot(data, tmp_path / "lr")
    table = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")
    rewards = np.asarray(table.column("next.reward").to_pylist(), dtype=np.float32).reshape(-1)
    dones = np.asarray(table.column("next.done").to_pylist(), dtype=bool).reshape(-1)
    rewards = rewards * 0 + 7.0  # relabel every reward
    dones[2 * 7 - 1] = False  # episode 1 (frames 7..13) no longer ends in a terminal state
    _rewrite_data(root, **{"next.reward": rewards, "next.done": dones})
    with pytest.warns(UserWarning, match="differ from their sidecar"):
        back = import_lerobot(root)
    for tr in back:
        np.testing.assert_array_equal(tr.rews, np.full(6, 7.0))
        assert tr.rews.dtype == np.float64  # the sidecar's dtype, the files' values
    assert [tr.terminated for tr in back] == [False, False, False]
    for a, b in zip(back, data, strict=True):  # what the files did not change stays exact
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.infos["K"], b.infos["K"])
    report = back.meta.provenance["imported_from"]["sidecar"]
    assert report["used"] and report["disagreements"] == 4  # 3 reward columns + 1 terminal flag
    assert {"episode": 1, "field": "terminated"} in report["where"]
    with pytest.raises(SidecarMismatch, match="disagree with their sidecar in 4 place"):
        import_lerobot(root, strict=True)


def test_an_unreadable_sidecar_does_not_block_valid_frames(tmp_path: Path, arm_dataset) -> None:
    data = arm_dataset()
    root = export_lerobot(data, tmp_path / "lr")
    side = root / "meta" / "psuite.npz"
    side.write_bytes(side.read_bytes()[:200])  # truncated
    with pytest.warns(UserWarning, match="sidecar cannot be read"):
        back = import_lerobot(root)
    assert len(back) == len(data)
    np.testing.assert_allclose(back[0].obs, data[0].obs, rtol=1e-6)  # float32 frames
    assert back.meta.provenance["sidecar"]["used"] is False
    with pytest.raises(ValueError, match="sidecar cannot be read"):
        import_lerobot(root, strict=True)


@pytest.mark.parametrize(("edit", "match"), [
    (lambda root: (root / "meta" / "info.json").write_text("{not json"), "info.json is not valid JSON"),
    (lambda root: (root / "meta" / "info.json").write_text("[1, 2]"), "expected a JSON object"),
    (lambda root: _edit_info(root, fps=0), "'fps' must be a positive number"),
    (lambda root: _edit_info(root, drop_feature="next.reward"), "'next.reward' column that meta/info.json"),
    (lambda root: _edit_info(root, shape=("observation.state", [3])), "column 'observation.state' does not hold"),
    (lambda root: (root / "data" / "chunk-000" / "file-000.parquet").write_bytes(b"PAR1 garbage"),
     "file-000.parquet: not a readable parquet file"),
])
def test_malformed_lerobot_inputs_are_named(tmp_path: Path, edit, match: str, arm_dataset) -> None:
    root = export_lerobot(arm_dataset(), tmp_path / "lr")
    edit(root)
    with pytest.raises(LeRobotFormatError, match=match):
        import_lerobot(root)


def _edit_info(root: Path, *, fps: float | None = None, drop_feature: str | None = None,
               shape: tuple[str, list[int]] | None = None) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    if fps is not None:
        info["fps"] = fps
    if drop_feature is not None:
        info["features"].pop(drop_feature)
    if shape is not None:
        info["features"][shape[0]]["shape"] = shape[1]
    path.write_text(json.dumps(info))


def test_episodes_without_steps_round_trip(tmp_path: Path) -> None:
    """T = 0 (a start state and no step) exports as one frame and imports back exactly."""
    rng = np.random.default_rng(1)
    trajs = (Trajectory(obs=rng.standard_normal((1, 3)), acts=np.zeros((0, 2)), rews=np.zeros(0)),
             Trajectory(obs=rng.standard_normal((4, 3)), acts=rng.standard_normal((3, 2)), rews=rng.standard_normal(3)))
    data = Dataset(trajs, DatasetMeta(dt=0.1, source="test"))
    back = import_lerobot(export_lerobot(data, tmp_path / "lr"))
    assert [len(tr) for tr in back] == [0, 3] and all(a.equals(b) for a, b in zip(back, data, strict=True))
