"""`psuite peg-holes`: each hole's success over seeds against where it lies (`reproduce.gps_peg_holes`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from reproduce.gps_peg import GPSPegConfig, hole_splits
from reproduce.gps_peg_holes import hole_reports
from reproduce.settings import resolved_settings


def test_hole_splits_are_the_holes_a_run_draws() -> None:
    from policysearch.arm.peg import TRAIN_INSET, PegInsertionEnv, PegTask

    task = PegTask.load()
    earlier = {"train_holes": "4", "val_holes": "4", "train_inset": "0.04:0.05"}
    for settings, n_train, n_val, inset in (({}, 9, 16, (0.0, 0.0)), (earlier, 4, 4, TRAIN_INSET)):
        got = hole_splits(settings)
        env = PegInsertionEnv("train", n_holes=n_train, train_inset=inset)
        np.testing.assert_array_equal(got["train"], env.holes)
        np.testing.assert_array_equal(got["val"], task.hole_positions("validation", n_val))
        np.testing.assert_array_equal(got["test"], task.hole_positions("test"))
    with pytest.raises(ValueError, match=r"a validation hole lies 0\.55 cm from a training hole"):
        hole_splits({"train_holes": "16", "train_inset": "0.04:0.05"})


def _seed(root: Path, seed: int, per_hole: list[float], *, config: dict | None = None,
          settings: dict | None = None) -> None:
    d = root / "starts=scratch" / f"seed-{seed}"
    d.mkdir(parents=True)
    r = {"name": "gps-peg", "seed": seed, "settings": settings or {"starts": "scratch"},
         "config": resolved_settings(GPSPegConfig, {"starts": "scratch"}) if config is None else config,
         "metrics": {"scratch_mdgps_test_success_by_hole": per_hole,
                     "scratch_mdgps_val_success_by_hole": [0.5] * 16}}
    (d / "results.json").write_text(json.dumps(r))


def test_each_hole_over_the_seeds(tmp_path: Path) -> None:
    """Six seeds, each hole's values known: the IQM (rliable's, the middle four of six) and an
    interval containing it per hole; the rows nearest the region's centre first, with each hole's
    distance to the nearest training hole."""
    base = np.linspace(0.0, 1.0, 8)
    sixth = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0])
    for seed in range(5):
        _seed(tmp_path, seed, base.tolist())
    _seed(tmp_path, 9, sixth.tolist())
    (rep,) = hole_reports(tmp_path, "test")
    assert rep.seeds == (0, 1, 2, 3, 4, 9) and list(rep.success) == ["scratch_mdgps"]
    got = np.array([e["iqm"] for e in rep.success["scratch_mdgps"]])
    want = [float(np.mean(np.sort([b] * 5 + [x])[1:5])) for b, x in zip(base, sixth, strict=True)]
    np.testing.assert_allclose(got, want, atol=1e-12)
    for e in rep.success["scratch_mdgps"]:
        assert e["ci_low"] <= e["iqm"] <= e["ci_high"] and e["n"] == 6
    rows = rep.rows()
    centre = [r["from the centre (cm)"] for r in rows]
    assert centre == sorted(centre) and sorted(r["hole"] for r in rows) == list(range(8))
    for r in rows:
        near = min(np.hypot(*(rep.holes[r["hole"]] - t)) for t in rep.train)
        assert r["to a training hole (cm)"] == round(100 * near, 1)
    # gps-peg's training grid spans the hole region: every test hole inside it
    assert rep.rectangle == pytest.approx(rep.region) and rep.inside.all()
    assert (hole_reports(tmp_path, "val")[0].holes.shape == (16, 2))
    assert rep.ends == {}  # these results record no episode ends


def test_how_the_episodes_ended_over_holes_and_seeds(tmp_path: Path) -> None:
    """Counted over every hole and seed; a run some of whose seeds lack them is left out."""
    for seed, (a, b) in enumerate((("in", "edge"), ("short", "edge"))):
        _seed(tmp_path, seed, [0.5] * 8)
        p = tmp_path / "starts=scratch" / f"seed-{seed}" / "results.json"
        r = json.loads(p.read_text())
        r["metrics"]["scratch_mdgps_test_outcomes_by_hole"] = [[a, b]] * 8
        p.write_text(json.dumps(r))
    (rep,) = hole_reports(tmp_path, "test")
    assert rep.ends == {"scratch_mdgps": {"in": 8, "short": 8, "mouth": 0, "top": 0, "edge": 16, "air": 0}}
    (row,) = rep.end_rows()
    assert row["episodes"] == 32 and row["edge"] == "16 (0.50)" and row["in"] == "8 (0.25)"
    _seed(tmp_path, 2, [0.5] * 8)  # no ends recorded
    assert hole_reports(tmp_path, "test")[0].ends == {}


def test_bad_input_is_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--split must be one of train, val, test"):
        hole_reports(tmp_path, "validation")
    with pytest.raises(ValueError, match="does not exist"):
        hole_reports(tmp_path / "none")
    with pytest.raises(ValueError, match=r"no gps-peg results\.json"):
        hole_reports(tmp_path)
    _seed(tmp_path / "a", 0, [1.0] * 8)
    with pytest.raises(ValueError, match=r"--run straight_plan_mdgps: not in 'starts=scratch'"):
        hole_reports(tmp_path / "a", "test", ("straight_plan_mdgps",))
    _seed(tmp_path / "b", 0, [1.0] * 5)
    with pytest.raises(ValueError, match="has 5 holes, its settings place 8"):
        hole_reports(tmp_path / "b")
    _seed(tmp_path / "c", 0, [1.0] * 8, config={})
    _seed(tmp_path / "c", 1, [1.0] * 8, config={"train_holes": "4"})
    with pytest.raises(ValueError, match="ran with different settings"):
        hole_reports(tmp_path / "c")
    d = tmp_path / "d"
    _seed(d, 0, [1.0] * 8)
    r = json.loads((p := d / "starts=scratch" / "seed-0" / "results.json").read_text())
    p.write_text(json.dumps({k: v for k, v in r.items() if k != "config"}))
    with pytest.raises(ValueError, match="does not record the settings it ran with"):
        hole_reports(d)
    # a tuning sweep's test holes are withheld; its validation holes are what it chose on
    e = tmp_path / "e"
    _seed(e, 0, [1.0] * 8)
    (e / "summary.json").write_text(json.dumps({"selection": {"metric": "scratch_mdgps_val_success"}}))
    with pytest.raises(ValueError, match="its test holes are withheld"):
        hole_reports(e, "test")
    assert hole_reports(e, "val")[0].success["scratch_mdgps"][0]["iqm"] == 0.5
