"""Bad OCP input is named; the reaching cost terms are what they say."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.dynamics import arm_model
from trajopt.ilqr import ilqr
from trajopt.models import CasadiDiscrete
from trajopt.ocp import ReachWeights, reaching_ocp
from trajopt.solve import Solver
from trajopt.transcription import transcribe


@pytest.fixture(scope="module")
def planar2():
    return arm_model("planar2")


def test_bad_ocp_input_is_named(planar2) -> None:
    ocp = reaching_ocp(planar2, T=5)
    with pytest.raises(ValueError, match=r"x0 has shape \(3,\), expected \(4,\)"):
        Solver(transcribe(ocp)).solve(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"parameters have shape \(2,\), expected \(3,\)"):
        Solver(transcribe(ocp)).solve(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="terminal equality constraint"):
        ilqr(reaching_ocp(planar2, T=5, terminal_constraint=True), CasadiDiscrete(planar2.discrete), np.zeros(4),
             np.zeros(3))


def test_posture_term_is_the_stated_sum_and_off_by_default(planar2) -> None:
    rng = np.random.default_rng(0)
    T = 7
    xs, us = rng.normal(size=(T + 1, 4)), rng.normal(size=(T, 2))
    target = planar2.robot.ee_position(np.array([0.3, 0.4]))
    s = planar2.robot.spec
    terms = reaching_ocp(planar2, T=T, weights=ReachWeights(posture=2.5)).cost_terms(xs, us, target)
    expected = 2.5 * s.dt * np.sum((xs[:T, :2] - s.q_home) ** 2)
    assert terms["posture"] == pytest.approx(expected, rel=1e-12)
    assert "posture" not in reaching_ocp(planar2, T=T).cost_terms(xs, us, target)
    with pytest.raises(ValueError, match=r"finite and non-negative, got \{'posture': -1.0\}"):
        ReachWeights(posture=-1.0)
    with pytest.raises(ValueError, match="'effort': nan"):
        ReachWeights(effort=float("nan"))
