"""gps-arm-planar3: the pipeline on the redundant arm through the reproduction framework (a fast
twin at toy scale), bad settings refused before any work, and the quick run (about 20 s)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reproduce import REGISTRY
from reproduce.cli import app
from reproduce.framework import run_reproduction

TOY = {"n_conditions": "4", "n_validation": "5", "n_test": "5", "rounds": "2", "workers": "1",
       "methods": "dart:mdgps", "gps.n_iterations": "2", "gps.samples_per_condition": "2"}


def test_planar3_fast_twin_checks_the_full_runs_targets(tmp_path: Path) -> None:
    res = run_reproduction("gps-arm-planar3", REGISTRY["gps-arm-planar3"].load(), seed=3, quick=False,
                           out=tmp_path, settings=TOY)
    m = res.metrics
    assert [(c.metric, c.reference) for c in res.checks] == [("planar3_mdgps_test_success", 0.9),
                                                              ("planar3_mdgps_gain_test", 0.0)]
    history = m["planar3_mdgps_history"]
    assert len(history) == 2 and all(h["iteration"] == i for i, h in enumerate(history))
    rows = {r["method"]: r for r in m["planar3_methods"]}
    curve = rows["MDGPS"]["curve"]
    assert len(curve) == 3 and m["planar3_mdgps_gain_test"] == pytest.approx(curve[-1][1] - curve[0][1])
    assert {"DART", "MDGPS"} <= set(rows) and "BC" not in rows
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["seed"] == 3 and saved["settings"] == TOY
    assert (tmp_path / "planar3_success_vs_steps.png").stat().st_size > 0


@pytest.mark.parametrize(("setting", "message"), [
    ("robot=planar2", "gps-arm-planar3 runs the planar3 arm, got robot='planar2'"),
    ("gps.kl_step=-1", "bad GPSConfig"),
    ("n_conditions=1", "bad PipelineConfig: n_conditions=1"),
])
def test_bad_settings_are_refused_before_any_work(tmp_path: Path, setting: str, message: str) -> None:
    res = CliRunner().invoke(app, ["reproduce", "gps-arm-planar3", "--set", setting, "--out", str(tmp_path / "r")])
    assert res.exit_code != 0
    assert re.search(message, res.output + str(res.exception)), res.output
    assert not (tmp_path / "r" / "results.json").exists()


def test_gps_arm_planar3_quick_reproduction_passes(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "gps-arm-planar3", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "results.json").read_text())["passed"] is True
