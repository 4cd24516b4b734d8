"""The fast numeric paths of iLQR give the numbers the plain CasADi calls and the step-by-step
loops give: compiled C against CasADi's virtual machine, buffer calls against DM calls, compiled
closed-loop rollouts against one step at a time, batched Pinocchio Jacobians against one point."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from trajopt import compiled as compiled_mod
from trajopt.compiled import NumericFunction, compiled
from trajopt.ilqr import CasadiDiscrete, FeedbackLaw, PinocchioDiscrete, discrete_model, rollout_by_steps
from trajopt.robot import PinocchioRK4, arm_model


def _sparse_hessian_function() -> ca.Function:
    x, p = ca.SX.sym("x", 3), ca.SX.sym("p", 2)
    f = p[0] * ca.sin(x[0]) * x[1] + p[1] * x[2] ** 2  # Hessian with structural zeros
    H, g = ca.hessian(f, x)
    return ca.Function("h_test", [x, p], [f, g, H])


def test_numeric_function_matches_casadi_with_sparse_outputs() -> None:
    f = _sparse_hessian_function()
    assert not f.sparsity_out(2).is_dense()
    fm = f.map(7)
    rng = np.random.default_rng(0)
    X, P = rng.normal(size=(3, 7)), rng.normal(size=(2, 7))
    for compile_ in (False, True):
        outs = NumericFunction(fm, compile=compile_)(X, P)
        for got, ref in zip(outs, fm(X, P), strict=True):
            np.testing.assert_allclose(got, np.asarray(ref), rtol=1e-13, atol=1e-13)


def test_numeric_function_names_a_wrong_argument() -> None:
    nf = NumericFunction(_sparse_hessian_function(), compile=False)
    with pytest.raises(ValueError, match=r"argument 1 has 3 values, expected a \(2, 1\) matrix"):
        nf(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="takes 2 arguments"):
        nf(np.zeros(3))


def test_compiled_is_cached_and_can_be_switched_off(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("PSUITE_CACHE", str(tmp_path))
    f = _sparse_hessian_function()
    ext = compiled(f)
    libs = list((tmp_path / "casadi").glob("h_test_*.so"))
    assert len(libs) == 1 and ext.is_a("External")
    assert not list((tmp_path / "casadi").glob(".*tmp"))  # nothing half-written left behind
    compiled_mod._loaded.clear()
    assert compiled(f).is_a("External") and list((tmp_path / "casadi").glob("h_test_*.so")) == libs  # reused
    monkeypatch.setenv("PSUITE_COMPILE", "0")
    assert compiled(f) is f


def _law(T: int, nx: int, nu: int, lo: np.ndarray, hi: np.ndarray, seed: int = 0) -> FeedbackLaw:
    rng = np.random.default_rng(seed)
    return FeedbackLaw(u_bar=rng.uniform(lo, hi, size=(T, nu)), x_bar=0.1 * rng.normal(size=(T + 1, nx)),
                       k=rng.normal(size=(T, nu)), K=-rng.uniform(0, 20, size=(T, nu, nx)),
                       K_prev=0.3 * rng.normal(size=(T, nu, nu)), lo=lo, hi=hi)


def test_compiled_rollouts_equal_stepwise_rollouts() -> None:
    am = arm_model("planar2")
    model = CasadiDiscrete(am.discrete)
    s = am.robot.spec
    law = _law(20, am.nx, am.nq, -s.tau_max, s.tau_max)
    x0 = np.concatenate([s.q_home, np.zeros(am.nq)])
    for alpha in (1.0, 0.5, 0.0):
        xs, us = model.rollout(x0, law, alpha)
        xs_ref, us_ref = rollout_by_steps(model.step, x0, law, alpha)
        assert np.any(np.abs(us_ref) >= s.tau_max - 1e-12)  # the limits are active somewhere
        np.testing.assert_allclose(xs, xs_ref, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(us, us_ref, rtol=1e-11, atol=1e-11)


def test_panda_rollouts_through_the_compiled_map_equal_pinocchio_steps() -> None:
    """The Panda's iLQR model: Pinocchio's Jacobians, rollouts in the compiled CasADi map (the
    same discrete map, 4 RK4 substeps with damping); with active torque limits."""
    am = arm_model("panda")
    model = discrete_model(am)
    assert isinstance(model, PinocchioDiscrete) and model.rollouts_from is not None
    s = am.robot.spec
    law = _law(15, am.nx, am.nq, -s.tau_max, s.tau_max, seed=2)
    law = dataclasses.replace(law, K=0.05 * law.K)  # the Panda's links are light: gentler feedback
    x0 = np.concatenate([s.q_home, np.zeros(am.nq)])
    for alpha in (1.0, 0.25):
        xs, us = model.rollout(x0, law, alpha)
        xs_ref, us_ref = rollout_by_steps(model.step, x0, law, alpha)
        assert np.any(np.abs(us_ref) >= s.tau_max - 1e-12) and np.all(np.isfinite(xs_ref))
        np.testing.assert_allclose(xs, xs_ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(us, us_ref, rtol=1e-10, atol=1e-10)


def test_batched_pinocchio_jacobians_equal_pointwise_and_symbolic() -> None:
    am = arm_model("panda")
    s = am.robot.spec
    rk4 = PinocchioRK4(am.robot)
    rng = np.random.default_rng(1)
    X = np.hstack([rng.uniform(s.q_low, s.q_high, size=(4, 7)), rng.normal(size=(4, 7))])
    U = rng.uniform(-s.tau_max, s.tau_max, size=(4, 7))
    Xn, Fx, Fu = rk4.steps_with_jacobians(X, U)
    for i in range(4):
        np.testing.assert_allclose(Xn[i], rk4.step(X[i], U[i]), rtol=1e-12, atol=1e-12)
    x, u = ca.SX.sym("x", 14), ca.SX.sym("u", 7)
    J = ca.Function("J", [x, u], [ca.jacobian(am.discrete(x, u), ca.vertcat(x, u))])
    ref = np.asarray(J(X[0], U[0]))
    np.testing.assert_allclose(np.hstack([Fx[0], Fu[0]]), ref, rtol=1e-8, atol=1e-8)
    Fx1, Fu1 = PinocchioDiscrete(rk4).linearize(np.vstack([X, X[:1]]), U)
    np.testing.assert_allclose(Fx1, Fx, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(Fu1, Fu, rtol=1e-14, atol=1e-14)
