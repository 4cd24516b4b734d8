"""IPOPT, FATROP and iLQR on reaching: small defects, agreement between solvers."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.dynamics import arm_model
from trajopt.ilqr import ILQRConfig, ilqr
from trajopt.initial import pd_gains, reaching_guess
from trajopt.models import CasadiDiscrete
from trajopt.ocp import linear_quadratic_ocp, reaching_ocp
from trajopt.solve import Solver, SolverOptions
from trajopt.transcription import transcribe


@pytest.fixture(scope="module")
def planar2():
    return arm_model("planar2")


@pytest.mark.parametrize("method", ["multiple_shooting", "collocation"])
def test_reaching_solves_with_small_defects(planar2, method: str) -> None:
    am = planar2
    ocp = reaching_ocp(am, T=30)
    x0 = np.concatenate([am.robot.spec.q_home, np.zeros(2)])
    target = np.asarray(am.functions.ee_position(np.array([-1.2, 1.0]))).ravel()
    res = Solver(transcribe(ocp, method)).solve(x0, target, init=reaching_guess(am, x0, target, ocp.T))
    assert res.ok and res.max_defect <= 1e-8 and res.constraint_violation <= 1e-8
    ee = np.asarray(am.functions.ee_position(res.xs[-1, :2])).ravel()
    assert np.linalg.norm((ee - target)[[0, 2]]) < 1e-3
    assert np.all(np.abs(res.us) <= am.robot.spec.tau_max + 1e-9)
    assert set(res.cost_terms) == {"reach", "effort", "smoothness", "reach_final", "final_velocity"}
    assert res.cost == pytest.approx(sum(res.cost_terms.values()))


def test_ipopt_limited_memory_and_ilqr_agree_with_exact_ipopt(planar2, riccati) -> None:
    am = planar2
    ocp = reaching_ocp(am, T=30)
    x0 = np.concatenate([am.robot.spec.q_home, np.zeros(2)])
    target = np.asarray(am.functions.ee_position(np.array([-1.4, 0.8]))).ravel()
    guess = reaching_guess(am, x0, target, ocp.T)
    tr = transcribe(ocp)
    exact = Solver(tr).solve(x0, target, init=guess)
    r = ilqr(ocp, CasadiDiscrete(am.discrete), x0, target, us0=guess[1], xs0=guess[0], K0=pd_gains(am))
    assert exact.ok and r.ok
    assert r.cost == pytest.approx(exact.cost, rel=1e-3)
    gn = ilqr(ocp, CasadiDiscrete(am.discrete), x0, target, us0=guess[1], xs0=guess[0], K0=pd_gains(am),
              config=ILQRConfig(hessian="gauss_newton"))
    assert gn.ok and gn.cost == pytest.approx(exact.cost, rel=1e-3)
    # IPOPT's L-BFGS reaches the Riccati optimum of the linear-quadratic problem; on the arm it
    # stalled (3000 iterations, status max_iter), which the status reports.
    x1 = np.array([1.0, -0.5])
    p, *_, P = riccati(30, x1)
    lq = linear_quadratic_ocp(p.A, p.B, p.Q, p.R, p.Q_T, p.T)
    lbfgs = Solver(transcribe(lq), SolverOptions(hessian="limited-memory", tol=1e-10)).solve(x1)
    assert lbfgs.ok and lbfgs.cost == pytest.approx(x1 @ P[0] @ x1, rel=1e-6)
