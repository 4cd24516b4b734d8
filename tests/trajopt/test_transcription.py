"""The transcriptions of a linear-quadratic OCP against the Riccati solution."""

from __future__ import annotations

import numpy as np
import pytest

from trajopt.ilqr import ilqr
from trajopt.models import CasadiDiscrete
from trajopt.ocp import linear_quadratic_ocp
from trajopt.solve import Solver, Status
from trajopt.transcription import transcribe


@pytest.mark.parametrize("solver", ["ipopt", "ilqr"])
def test_linear_quadratic_ocp_equals_the_riccati_solution(solver: str, riccati) -> None:
    T, x0 = 30, np.array([1.0, -0.5])
    p, xs_r, us_r, K, P = riccati(T, x0)
    ocp = linear_quadratic_ocp(p.A, p.B, p.Q, p.R, p.Q_T, T)
    if solver == "ipopt":
        res = Solver(transcribe(ocp)).solve(x0)
        assert res.status is Status.SUCCESS and res.max_defect < 1e-10
        xs, us, cost = res.xs, res.us, res.cost
    else:
        r = ilqr(ocp, CasadiDiscrete(ocp.discrete), x0)
        assert r.status is Status.SUCCESS and r.iterations <= 3
        xs, us, cost = r.xs, r.us, r.cost
        np.testing.assert_allclose(r.K, K, atol=1e-5)  # DDP's feedback is the Riccati gain
    np.testing.assert_allclose(us, us_r, atol=1e-7)
    np.testing.assert_allclose(xs, xs_r, atol=1e-7)
    assert cost == pytest.approx(x0 @ P[0] @ x0, rel=1e-9)
