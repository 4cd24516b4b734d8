"""iLQR on reaching problems: Gauss-Newton Hessians, unreachable targets reported."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from trajopt.costs import CostDerivatives
from trajopt.dynamics import arm_model
from trajopt.ilqr import ILQRConfig, ilqr
from trajopt.initial import pd_gains, reaching_guess
from trajopt.models import discrete_model
from trajopt.ocp import ReachWeights, reaching_ocp
from trajopt.solve import Solver
from trajopt.transcription import transcribe


@pytest.fixture(scope="module")
def planar2():
    return arm_model("planar2")


def test_gauss_newton_hessians_are_psd_and_exact_where_the_residuals_vanish(planar2) -> None:
    """Gauss-Newton drops sum_i r_i d2 r_i: the Hessians are PSD everywhere and equal the exact
    ones where every residual is zero (end-effector on the target, no torque and no change of it,
    no velocity); the
    gradients are the exact ones everywhere; away from the target the two Hessians differ."""
    am = planar2
    ocp = reaching_ocp(am, T=5)
    q = np.array([0.4, -1.1])
    target = np.asarray(am.functions.ee_position(q)).ravel()
    exact, gn = CostDerivatives(ocp, target, 0.0), CostDerivatives(ocp, target, 0.0, gauss_newton=True)
    assert gn.psd and not exact.psd and gn.augmented  # the smoothness term: z = [x; u_prev]
    rng = np.random.default_rng(0)
    for t in (*ocp.running, *ocp.transitions, *ocp.terminal):  # each residual is its term's
        assert t.residual is not None
        args = [rng.normal(size=t.fn.size1_in(i)) for i in range(t.fn.n_in())]
        assert float(t.fn(*args)) == pytest.approx(float(ca.sumsqr(t.residual(*args))), rel=1e-12)
    xs = np.tile(np.concatenate([q, np.zeros(4)]), (6, 1))
    us = np.zeros((5, 2))
    g_e, H_e, gT_e, HT_e = exact.derivatives(xs, us)
    g_n, H_n, gT_n, HT_n = gn.derivatives(xs, us)
    np.testing.assert_allclose(H_n, H_e, atol=1e-10)
    np.testing.assert_allclose(HT_n, HT_e, atol=1e-10)
    xs = xs + 0.5 * rng.normal(size=xs.shape)
    us = rng.uniform(-1, 1, size=us.shape) * am.robot.spec.tau_max
    g_e, H_e, gT_e, HT_e = exact.derivatives(xs, us)
    g_n, H_n, gT_n, HT_n = gn.derivatives(xs, us)
    np.testing.assert_allclose(g_n, g_e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(gT_n, gT_e, rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvalsh(H_n).min() > -1e-10 and np.linalg.eigvalsh(HT_n).min() > -1e-10
    assert np.abs(H_n - H_e).max() > 1e-3 and np.abs(HT_n - HT_e).max() > 1e-3  # a real difference
    with pytest.raises(ValueError, match="hessian must be"):
        ILQRConfig(hessian="newton")


def test_a_target_beyond_reach_is_refused_before_any_solve(planar2) -> None:
    """2 m from planar2's shoulder with 0.55 m of reach: both solvers refuse it up front, naming
    the distance and the reach, instead of returning a converged plan that ends far away."""
    am = planar2
    x0 = np.concatenate([am.robot.spec.q_home, np.zeros(2)])
    far = np.array([2.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"2\.000 m from planar2's reach centre, beyond its reach of 0\.550 m"):
        Solver(transcribe(reaching_ocp(am, T=20, terminal_constraint=True))).solve(x0, far)
    with pytest.raises(ValueError, match="beyond its reach"):
        ilqr(reaching_ocp(am, T=20), discrete_model(am), x0, far)
    with pytest.raises(ValueError, match="finite"):
        ilqr(reaching_ocp(am, T=20), discrete_model(am), x0, np.array([0.3, 0.0, np.nan]))


def test_convergence_and_achievement_are_reported_apart(planar2) -> None:
    """With almost no weight on the final distance iLQR converges to a plan that stops short: the
    result says SUCCESS (the solver converged) and achieved False (the end-effector is farther
    than 20 mm from the target); with the default weights both hold."""
    am = planar2
    rng = np.random.default_rng(3)
    q0, target = am.robot.sample_initial_q(rng, 1)[0], am.robot.sample_targets(rng, 1)[0]
    x0 = np.concatenate([q0, np.zeros(2)])
    lazy = reaching_ocp(am, weights=ReachWeights(reach=0.0, reach_final=1e-3, final_velocity=0.0, effort=1.0,
                                                 smoothness=0.0))
    res = ilqr(lazy, discrete_model(am), x0, target)
    assert res.ok and res.achieved is False and res.goal_error > am.robot.spec.success_distance
    ee = np.asarray(am.functions.ee_position(res.xs[-1, :2])).ravel()
    assert res.goal_error == pytest.approx(np.linalg.norm((ee - target)[[0, 2]]), rel=1e-12)
    good = ilqr(reaching_ocp(am), discrete_model(am), x0, target, us0=reaching_guess(am, x0, target, 50)[1],
                xs0=reaching_guess(am, x0, target, 50)[0], K0=pd_gains(am))
    assert good.ok and good.achieved is True and good.goal_error < am.robot.spec.success_distance


@pytest.mark.parametrize("robot", ["planar2", "panda"])
def test_iteration_log_matches_the_golden_file(golden, robot: str) -> None:
    """iLQR's cost, regulariser and accepted step per iteration on a fixed reach, against
    tests/golden/ilqr_<robot>.json (regenerate: python tests/golden/golden.py)."""
    want = json.loads((golden.HERE / f"ilqr_{robot}.json").read_text())
    got = golden.ilqr_log(robot)
    for hessian, log in want.items():
        steps = [(r["iteration"], r["step"]) for r in got[hessian]]
        assert steps == [(r["iteration"], r["step"]) for r in log], (hessian, golden.differences())
        for g, w in zip(got[hessian], log, strict=True):
            assert g["cost"] == pytest.approx(w["cost"], rel=1e-12), (hessian, golden.differences())
            assert g["regularization"] == pytest.approx(w["regularization"], rel=1e-12), (hessian, golden.differences())
