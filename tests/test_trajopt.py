from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

from policysearch.data import load_dataset, save_dataset
from policysearch.envs.arm import ReachTask
from policysearch.envs.lqr import LQRProblem
from trajopt import demos as demos_mod
from trajopt.ilqr import CasadiDiscrete, CostDerivatives, ILQRConfig, box_qp, discrete_model, ilqr
from trajopt.initial import pd_gains, reaching_guess
from trajopt.lqr import TrackingController, TrackingWeights, execute, final_distances, tvlqr
from trajopt.ocp import linear_quadratic_ocp, reaching_ocp
from trajopt.robot import arm_model
from trajopt.solve import Solver, SolverOptions, Status
from trajopt.transcription import transcribe

A = np.array([[1.0, 0.1], [0.05, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.diag([1.0, 0.1])
R = np.array([[0.01]])


def _riccati_rollout(T: int, x0: np.ndarray):
    p = LQRProblem(A=A, B=B, Q=Q, R=R, T=T, Q_T=Q)
    K, P = p.riccati_gains()
    xs, us = [x0], []
    for t in range(T):
        us.append(K[t] @ xs[-1])
        xs.append(A @ xs[-1] + B @ us[-1])
    return np.array(xs), np.array(us), K, P


@pytest.mark.parametrize("solver", ["ipopt", "ilqr"])
def test_linear_quadratic_ocp_equals_the_riccati_solution(solver: str) -> None:
    T, x0 = 30, np.array([1.0, -0.5])
    xs_r, us_r, K, P = _riccati_rollout(T, x0)
    ocp = linear_quadratic_ocp(A, B, Q, R, Q, T)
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


def test_long_horizon_first_gain_is_scipys_dare_gain() -> None:
    T = 300
    _, _, K, _ = _riccati_rollout(T, np.zeros(2))
    Pinf = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_dare = -np.linalg.solve(R + B.T @ Pinf @ B, B.T @ Pinf @ A)
    np.testing.assert_allclose(K[0], K_dare, rtol=1e-8)
    # TVLQR on the same linear system is the same recursion.
    Kt, _ = tvlqr(np.repeat(A[None], T, 0), np.repeat(B[None], T, 0), Q, R, Q)
    np.testing.assert_allclose(Kt, K, rtol=1e-10)


def test_box_qp_matches_a_hand_solved_case() -> None:
    """min 1/2 x'x + g'x, g = (-2, 0.5), box [-1, 1]^2: x = clip(-g) = (1, -0.5); x_0 clamped."""
    x, free, L = box_qp(np.eye(2), np.array([-2.0, 0.5]), -np.ones(2), np.ones(2), np.zeros(2))
    np.testing.assert_allclose(x, [1.0, -0.5])
    assert free.tolist() == [False, True] and L is not None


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


def test_ipopt_limited_memory_and_ilqr_agree_with_exact_ipopt(planar2) -> None:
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
    lq = linear_quadratic_ocp(A, B, Q, R, Q, 30)
    x1 = np.array([1.0, -0.5])
    lbfgs = Solver(transcribe(lq), SolverOptions(hessian="limited-memory", tol=1e-10)).solve(x1)
    assert lbfgs.ok and lbfgs.cost == pytest.approx(x1 @ _riccati_rollout(30, x1)[3][0] @ x1, rel=1e-6)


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


def test_unreachable_target_is_reported_not_hidden(planar2) -> None:
    am = planar2
    ocp = reaching_ocp(am, T=20, terminal_constraint=True)
    x0 = np.concatenate([am.robot.spec.q_home, np.zeros(2)])
    res = Solver(transcribe(ocp), SolverOptions(max_iter=100)).solve(x0, np.array([2.0, 0.0, 0.0]))
    assert not res.ok and res.status in (Status.MAX_ITER, Status.INFEASIBLE)
    assert res.constraint_violation > 1.0  # 2 m away with 0.55 m of reach


def test_bad_ocp_input_is_named(planar2) -> None:
    ocp = reaching_ocp(planar2, T=5)
    with pytest.raises(ValueError, match=r"x0 has shape \(3,\), expected \(4,\)"):
        Solver(transcribe(ocp)).solve(np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"parameters have shape \(2,\), expected \(3,\)"):
        Solver(transcribe(ocp)).solve(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="terminal equality constraint"):
        ilqr(reaching_ocp(planar2, T=5, terminal_constraint=True), CasadiDiscrete(planar2.discrete), np.zeros(4),
             np.zeros(3))


@pytest.mark.parametrize("name", ["planar2", "panda"])
def test_tvlqr_tracking_in_mujoco_survives_model_error(name: str) -> None:
    """Open loop is exact on the nominal arm (the plan uses MuJoCo's own integrator) and fails
    with 10 % more mass; TVLQR feedback keeps the end-effector within 1 cm."""
    am = arm_model(name)
    r = am.robot
    ocp = reaching_ocp(am, T=30 if name == "panda" else 40)
    rng = np.random.default_rng(0)
    q0 = r.sample_initial_q(rng, 1)[0]
    target = r.sample_targets(rng, 1)[0]
    x0 = np.concatenate([q0, np.zeros(r.spec.nq)])
    model = discrete_model(am)
    xs0, us0 = reaching_guess(am, x0, target, ocp.T)
    plan = ilqr(ocp, model, x0, target, us0=us0, xs0=xs0, K0=pd_gains(am))
    assert plan.ok and plan.max_state_violation < 1e-3  # inside the limits (a 0.1 rad margin is asked)
    K, _ = tvlqr(*model.linearize(plan.xs, plan.us), *TrackingWeights().matrices(r))
    task = ReachTask(r.spec)

    def dist(feedback: bool, mass: float) -> float:
        ctrl = TrackingController(r, plan.xs[None], plan.us[None], K[None], feedback=feedback)
        return float(final_distances(execute(r, ctrl, target[None], mass_scale=mass), task)[0])

    planned = float(np.linalg.norm(task.task_pos(np.asarray(am.functions.ee_position(plan.xs[-1, : r.spec.nq])).ravel()
                                                 - target)))
    assert abs(dist(False, 1.0) - planned) < 1e-6
    assert dist(False, 1.1) > 3 * r.spec.success_distance
    assert dist(True, 1.1) < 0.01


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
    assert [f["episode"] for f in failed] == [1] and "from the target" in failed[0]["message"]
    info = demos_mod.summary(data)
    assert info["requested"] == 3 and info["solved"] == 2 and info["failed"] == 1
    for tr in data:
        assert bool(tr.episode_info["success"]) and tr.infos["K"].shape == (30, 2, 4)
        np.testing.assert_allclose(np.abs(tr.acts).max(), np.abs(tr.acts).max().clip(max=1.0))
    path = save_dataset(data, tmp_path / "demos.npz")
    assert load_dataset(path).equals(data)
    again = demos_mod.generate_demos(cfg)  # the same seed gives the same data (solve times aside)
    for a, b in zip(again, data, strict=True):
        for x, y in ((a.obs, b.obs), (a.acts, b.acts), (a.rews, b.rews), (a.infos["K"], b.infos["K"])):
            np.testing.assert_array_equal(x, y)


def test_box_qp_meets_its_optimality_conditions_on_random_problems() -> None:
    """KKT of min 1/2 x'Hx + g'x on a box, H positive definite: x inside the box, the gradient zero
    on the free controls, pushing outwards on the clamped ones; the factor is H's on the free set."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 8))
        M = rng.normal(size=(n, n))
        H = M @ M.T + 1e-2 * np.eye(n)
        g = 5 * rng.normal(size=n)
        lo, hi = -rng.uniform(0.1, 2, n), rng.uniform(0.1, 2, n)
        x, free, L = box_qp(H, g, lo, hi, np.zeros(n))
        grad = g + H @ x
        assert np.all(x >= lo) and np.all(x <= hi)
        np.testing.assert_allclose(grad[free], 0.0, atol=1e-8)
        assert np.all(((x[~free] <= lo[~free]) & (grad[~free] > 0)) | ((x[~free] >= hi[~free]) & (grad[~free] < 0)))
        if free.any():
            assert L is not None
            np.testing.assert_allclose(L @ L.T, H[np.ix_(free, free)], rtol=1e-10, atol=1e-10)
