"""Expert demonstrations: seeded, saved, failures listed."""

from __future__ import annotations

import numpy as np
import pytest

from policysearch.data import load_dataset, save_dataset
from trajopt import demos as demos_mod


def test_demos_are_seeded_saved_and_failures_listed(tmp_path, monkeypatch) -> None:
    cfg = demos_mod.DemoConfig(robot="planar2", n_episodes=3, seed=5, horizon=30, n_workers=1)
    original = demos_mod.episode_start

    def with_one_unreachable(robot, seed, episode):
        q0, target = original(robot, seed, episode)
        return (q0, np.array([2.0, 0.0, 0.0])) if episode == 1 else (q0, target)

    monkeypatch.setattr(demos_mod, "episode_start", with_one_unreachable)
    data = demos_mod.generate_demos(cfg)
    assert len(data) == 2
    failed = data.meta.provenance["failed"]
    assert [f["episode"] for f in failed] == [1] and "beyond its reach" in failed[0]["message"]
    assert failed[0]["status"] == "infeasible"
    info = demos_mod.summary(data)
    assert info["requested"] == 3 and info["solved"] == 2 and info["failed"] == 1
    for tr in data:
        assert bool(tr.episode_info["success"]) and tr.infos["K"].shape == (30, 2, 4)
        np.testing.assert_allclose(np.abs(tr.acts).max(), np.abs(tr.acts).max().clip(max=1.0))
    path = save_dataset(data, tmp_path / "demos.npz")
    assert load_dataset(path).equals(data)
    again = demos_mod.generate_demos(cfg)  # the same seed gives the same arrays, bit for bit
    assert all(a.equals(b) for a, b in zip(again, data, strict=True))
    assert len(data.meta.provenance["solve_times"]) == 2  # the wall-clock times, out of the arrays


def test_psuite_demos_twice_gives_identical_arrays(tmp_path) -> None:
    """The CLI with the same seed writes the same trajectories; only the provenance's wall-clock
    times may differ."""
    from policysearch.data import load_dataset
    from reproduce.cli import main

    for name in ("a.npz", "b.npz"):
        with pytest.raises(SystemExit) as ok:
            main(["demos", "--episodes", "3", "--seed", "4", "--workers", "1", "--out", str(tmp_path / name)])
        assert ok.value.code == 0
    a, b = load_dataset(tmp_path / "a.npz"), load_dataset(tmp_path / "b.npz")
    assert len(a) == 3 and all(x.equals(y) for x, y in zip(a, b, strict=True))
    pa, pb = dict(a.meta.provenance), dict(b.meta.provenance)
    pa.pop("solve_times"), pb.pop("solve_times")
    assert pa == pb


def test_plans_gains_and_benchmark_costs_equal_the_golden_file(golden) -> None:
    """The demos' plans, TVLQR gains and executed episodes, iLQR's per-iteration costs and
    regularisers, the costs iLQR reaches on the crocoddyl benchmark's problems, TVLQR and the exact
    LQR gains: equal (1e-12, relative where a value exceeds 1) to tests/golden/plans.npz
    (regenerate: python tests/golden/golden.py)."""
    want = np.load(golden.HERE / "plans.npz")
    got = golden.plans()
    assert set(got) == set(want.files)
    for key in want.files:
        a, b = np.asarray(got[key], dtype=np.float64), np.asarray(want[key], dtype=np.float64)
        assert a.shape == b.shape, (key, golden.differences())
        assert np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b))), (
            key, float(np.max(np.abs(a - b))), golden.differences())
