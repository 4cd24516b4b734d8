"""`psuite reproduce deisenroth-2011-pilco --quick` (slow: three PILCO seeds, minutes each; its fast
twin is `tests/policysearch/modelbased/test_pilco.py::test_pilco_learns_to_balance_in_three_short_trials`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reproduce.cli import app


@pytest.mark.slow
def test_deisenroth_2011_pilco_quick_passes(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "deisenroth-2011-pilco", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    out = json.loads((tmp_path / "results.json").read_text())
    assert out["passed"] is True
    assert out["metrics"]["pilco_interaction_s_iqm"] <= 20.0
    assert (tmp_path / "pilco_cartpole.png").exists()


@pytest.mark.parametrize(("setting", "error"), [("max_trials=0", "max_trials must be >= 1, got 0"),
                                              ("planar2_cost_width=0", "planar2_cost_width must be > 0, got 0.0"),
                                              ("planar2_split=train", "planar2_split must be 'test' or 'validation'")])
def test_pilco_settings_reject_bad_values(tmp_path: Path, setting: str, error: str) -> None:
    res = CliRunner().invoke(app, ["reproduce", "deisenroth-2011-pilco", "--quick", "--set", setting,
                                   "--out", str(tmp_path)])
    assert res.exit_code != 0
    assert isinstance(res.exception, ValueError) and error in str(res.exception)
    assert not (tmp_path / "results.json").exists()
