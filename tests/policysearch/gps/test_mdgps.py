"""Mirror-descent guided policy search: each step of the algorithm against an exact answer, and
fast twins of the iteration."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
import torch

from policysearch.arm.env import ArmReachEnv
from policysearch.arm.model import load_robot
from policysearch.gps.linear_gaussian import (
    LinearGaussianController,
    LinearGaussianDynamics,
    Marginals,
    QuadraticCost,
    expected_cost,
    expected_kl,
    fit_dynamics,
    forward,
    kl_constrained_step,
)
from policysearch.gps.mdgps import (
    GPS,
    GPSConfig,
    RegressionData,
    bounded_step,
    controllers_actor,
    linearise_dynamics,
    linearise_policy,
    quadratise_cost,
    s_step,
    s_step_objective,
    sample,
    step_multiplier,
)
from policysearch.policies import LinearGaussianPolicy, MLPGaussianPolicy


def test_gps_fast_twin(demos, reach_weights) -> None:
    """Two MDGPS iterations on 4 conditions: sample counts exact, the C-step within its KL bound,
    the first fit to the optimiser's controllers reaching the training targets."""
    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=2, samples_per_condition=2, kl_step=0.2, weights=reach_weights)
    gps = GPS.from_demos(robot, demos, cfg, seed=0)
    res = gps.train()
    M, n, T = len(demos), 2, robot.spec.horizon
    assert [h.env_steps for h in res.history] == [2 * M * n * T, M * n * T]
    assert res.env_steps == 3 * M * n * T
    for h in res.history:
        # each condition's step meets the bound (the dual's bisection stops within its 1 % rtol) or is not taken
        assert h.kl <= 1.01 * cfg.kl_step * T
    assert res.history[0].extras["train_final_distance"] < 0.05  # vs ~0.3 m at the start
    # The batched evaluation equals the deterministic policy (its float64 copy, as `evaluate`
    # runs it) stepped one episode at a time through the gymnasium env.
    env = ArmReachEnv("planar2", time_feature=True)
    act = gps.policy.numpy_sampler(np.random.default_rng(0), deterministic=True)
    for i in range(M):
        obs, _ = env.reset(seed=0, options={"q": gps.q0s[i], "target": gps.targets[i]})
        for _ in range(T):
            obs, _, _, _, info = env.step(np.clip(act(obs[None])[0], -1.0, 1.0))
        assert gps.evaluate(gps.q0s[i : i + 1], gps.targets[i : i + 1])[0] == pytest.approx(info["distance"], abs=1e-9)


def test_a_c_step_that_cannot_meet_its_bound_is_not_taken() -> None:
    """x' = x + a, |a| <= 1, a reference asking for a = 2 with std 0.1: at any eta the clamped
    controller's KL is at least T (2 - 1)^2 / (2 0.1^2) = 250 nats, beyond epsilon = 1, so the step
    is replaced by the reference; a reference inside the limits gets its step taken."""
    T = 5
    dyn = LinearGaussianDynamics(np.ones((T, 1, 1)), np.ones((T, 1, 1)), np.zeros((T, 1)), np.full((T, 1, 1), 1e-6))
    C = np.zeros((T + 1, 2, 2))
    C[:, 0, 0], C[:T, 1, 1] = 1.0, 0.1
    cost = QuadraticCost(C, np.zeros((T + 1, 2)))
    nominal = (np.zeros((T + 1, 1)), np.zeros((T, 1)))

    def step(k: float):
        ref = LinearGaussianController(np.zeros((T, 1, 1)), np.full((T, 1), k), np.full((T, 1, 1), 0.01))
        return ref, kl_constrained_step(dyn, cost, ref, 1.0, np.zeros(1), np.eye(1) * 1e-4, covariance="reference",
                                        bounds=(-np.ones(1), np.ones(1)), nominal=nominal)

    ref, st = step(2.0)
    assert not st.converged and st.kl >= 250 * 0.999
    ctrl, kl, taken = bounded_step(st, ref, 1.0)
    assert ctrl is ref and kl == 0.0 and not taken
    ctrl, kl, taken = bounded_step(st, ref, 1.0, reject=False)  # the ablation: taken anyway
    assert ctrl is st.controller and kl == st.kl >= 250 * 0.999 and taken
    ref, st = step(0.5)
    ctrl, kl, taken = bounded_step(st, ref, 1.0)
    assert taken and ctrl is st.controller and kl == pytest.approx(1.0, rel=0.011)


def test_gps_rejects_bad_input(demos) -> None:
    robot = load_robot("planar2")
    with pytest.raises(ValueError, match="variant must be one of"):
        GPSConfig(variant="badmm")
    for bad in (-1e-3, float("nan")):
        with pytest.raises(ValueError, match="s_step_weight_decay must be finite and non-negative"):
            GPSConfig(s_step_weight_decay=bad)
    with pytest.raises(ValueError, match="one target per initial state"):
        GPS(robot, np.zeros((3, 2)), np.zeros((2, 3)), GPSConfig(), seed=0)
    xs = np.zeros((4, 50, 4))
    with pytest.raises(ValueError, match="plans for 4 conditions"):
        GPS(robot, np.zeros((4, 2)), np.zeros((4, 3)), GPSConfig(), seed=0, plans=(xs, np.zeros((4, 49, 2)), xs))


@pytest.mark.parametrize(("variant", "dynamics"), [("trajectory_kl", "model"), ("mdgps", "fitted")])
def test_gps_variants_run_and_respect_the_bound(demos, variant: str, dynamics: str, reach_weights) -> None:
    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=1, samples_per_condition=3, kl_step=0.2, variant=variant, dynamics=dynamics,
                    weights=reach_weights)
    gps = GPS.from_demos(robot, demos, cfg, seed=0)
    before = list(gps.controllers)
    h = gps.train().history[0]
    eps = cfg.kl_step * robot.spec.horizon
    assert h.kl <= 1.01 * eps  # the bisection on eta stops within 1 % of the bound
    # The recorded KL is the new controllers' expected KL to their references, recomputed here
    # from the iteration's local models: the previous controllers (trajectory_kl) or the policy's
    # linearisation (mdgps).
    kls = []
    for loc, old in zip(gps.local_models, before, strict=True):
        ref = old if variant == "trajectory_kl" else loc.policy
        kls.append(expected_kl(loc.new, ref, forward(loc.dyn, loc.new, loc.x0, loc.x0_cov)).sum()
                   if loc.new is not ref else 0.0)
    assert h.kl == pytest.approx(float(np.mean(kls)), rel=1e-9)


def test_quadratic_cost_is_exact_at_its_expansion_point(demos, reach_weights) -> None:
    """The absolute-form expansion carries its constants: at the trajectory it was expanded about,
    its expected cost under zero covariance is the task cost itself (so expansions about different
    trajectories compare), and off it the quadratic model's error is second order."""
    robot = load_robot("planar2")
    gps = GPS.from_demos(robot, demos, GPSConfig(n_iterations=1, weights=reach_weights), seed=0)
    T, nx, nu = gps.T, gps.nx, gps.nu
    tr = demos[1]
    xbar = np.vstack([tr.infos["x_ref"], tr.obs[-1:, :nx]])
    abar = np.clip(tr.infos["u_ref"] / robot.spec.tau_max, -1, 1)
    cost = quadratise_cost(gps.costs[1], xbar, abar, robot.spec.tau_max)

    def at(x: np.ndarray, a: np.ndarray) -> float:
        return expected_cost(cost, Marginals(x, np.zeros((T + 1, nx, nx)), a, np.zeros((T, nx + nu, nx + nu))), nx)

    exact = gps.costs[1].total(xbar, abar * robot.spec.tau_max)
    assert at(xbar, abar) == pytest.approx(exact, rel=1e-9)
    dx = 1e-3 * np.random.default_rng(0).standard_normal(xbar.shape)
    err = abs(at(xbar + dx, abar) - gps.costs[1].total(xbar + dx, abar * robot.spec.tau_max))
    assert err < 1e-4 * exact


def test_step_multiplier_rule() -> None:
    """Half the predicted improvement realised keeps the step; more grows it (up to 5x), less or a
    loss shrinks it (down to 0.1x)."""
    assert step_multiplier(2.0, 1.0) == pytest.approx(1.0)
    assert step_multiplier(2.0, 1.5) == pytest.approx(2.0)
    assert step_multiplier(2.0, 2.0) == 5.0
    assert step_multiplier(2.0, 0.0) == pytest.approx(0.5)
    assert step_multiplier(2.0, -100.0) == 0.1


def test_gps_step_adaptation_applies_the_rule(demos, reach_weights) -> None:
    """With step adaptation the second iteration's KL step is the first's times the rule's factor
    of the recorded improvements (clipped to the bounds), and the C-step keeps within it."""
    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=2, samples_per_condition=2, kl_step=0.2, step_adaptation=True, weights=reach_weights)
    res = GPS.from_demos(robot, demos, cfg, seed=0).train()
    first, second = res.history
    assert first.extras["step_mult"] == 1.0 and "predicted_improvement" not in first.extras
    e = second.extras
    want = float(np.clip(step_multiplier(e["predicted_improvement"], e["actual_improvement"]), *cfg.step_bounds))
    assert e["step_mult"] == pytest.approx(want)
    assert second.kl <= 1.01 * cfg.kl_step * e["step_mult"] * robot.spec.horizon


def test_two_iterations_match_the_golden_file(golden) -> None:
    """Two iterations of each GPS variant on 4 planar2 conditions against
    tests/golden/gps_iteration.json (regenerate: python tests/golden/golden.py). The S-step trains
    in float32, hence 1e-6."""
    want = json.loads((golden.HERE / "gps_iteration.json").read_text())
    got = golden.gps_iterations()
    for variant, records in want.items():
        for g, w in zip(got[variant], records, strict=True):
            for key, value in w.items():
                assert g[key] == pytest.approx(value, rel=1e-6, abs=1e-12), (variant, key, golden.differences())


def _samples(demos, weights, n: int, seed: int = 0):
    """n noisy episodes per condition of the optimiser's controllers (std 0.05)."""
    gps = GPS.from_demos(load_robot("planar2"), demos, GPSConfig(weights=weights), seed=seed)
    rng = np.random.default_rng(seed)
    return gps, sample(gps.sim, controllers_actor(gps.controllers, n, rng), gps.q0s, gps.targets, n, gps.T)


def test_model_linearisation_is_the_simulator_steps_derivative(demos, reach_weights) -> None:
    """Step 2 (model): Fx, Fu equal central differences of MuJoCo's own control step at the
    samples' mean (the planning model and the simulator agree to 1e-14, so only the differences'
    O(h^2) error is left), and f makes the linear model exact there."""
    gps, s = _samples(demos, reach_weights, 4)
    X, A = s.X[0], s.A[0]
    dyn = linearise_dynamics(gps.model, X, A, gps.tau)
    xbar, abar = X.mean(axis=0), A.mean(axis=0)
    nq, h = gps.nu, 1e-6

    def mujoco_step(x: np.ndarray, a: np.ndarray) -> np.ndarray:
        q, v, _ = gps.sim.open_loop(x[:, :nq], x[:, nq:], (a * gps.tau)[:, None])
        return np.concatenate([q[:, 1], v[:, 1]], axis=1)

    for t in (0, 17, 49):
        nxt = mujoco_step(xbar[t][None], abar[t][None])[0]
        np.testing.assert_allclose(dyn.Fx[t] @ xbar[t] + dyn.Fu[t] @ abar[t] + dyn.f[t], nxt, atol=1e-12)
        E = h * np.eye(gps.nx + gps.nu)
        z = np.concatenate([xbar[t], abar[t]])
        zs = np.concatenate([z + E, z - E])
        out = mujoco_step(zs[:, : gps.nx], zs[:, gps.nx :])
        J = (out[: len(E)] - out[len(E) :]).T / (2 * h)
        np.testing.assert_allclose(dyn.Fx[t], J[:, : gps.nx], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(dyn.Fu[t], J[:, gps.nx :], rtol=1e-5, atol=1e-6)
    # The noise is the residuals' second moment about the linear model.
    pred = np.einsum("tij,ntj->nti", dyn.Fx, X[:, :-1]) + np.einsum("tij,ntj->nti", dyn.Fu, A) + dyn.f
    res = X[:, 1:] - pred
    np.testing.assert_allclose(dyn.noise, np.einsum("nti,ntj->tij", res, res) / len(X) + 1e-8 * np.eye(gps.nx),
                               rtol=1e-12)


def test_policy_linearisation_matches_autograd_through_the_kinematics(demos, reach_weights) -> None:
    """Step 4: Kbar = d mu / d x by central differences equals the exact Jacobian, autograd of the
    policy's mean with respect to its observation times d obs / d x, whose end-effector rows are
    MuJoCo's site Jacobian (float64 policy, so only the differences' O(h^2) error is left)."""
    robot = load_robot("planar2")
    policy = MLPGaussianPolicy(9, 2, hidden=(16, 16), init_std=0.05, learn_std=False, seed=3, squash=True,
                               dtype=torch.float64)
    with torch.no_grad():
        policy.net[-1].weight.mul_(100.0)  # an output layer that is not near zero
    policy.normalizer.set(np.full(9, 0.1), np.full(9, 0.7))
    gps = GPS.from_demos(robot, demos, GPSConfig(weights=reach_weights), seed=0, policy=policy)
    xbar = np.vstack([demos[2].infos["x_ref"], demos[2].obs[-1:, :4]])
    lin = gps.linearised_policy(2, xbar)
    m, d = robot.mj_model, mujoco.MjData(robot.mj_model)
    jac = np.zeros((3, robot.spec.nq))
    axes = list(robot.spec.task_axes)
    for t in (0, 25, 49):
        obs = gps.task.observe(xbar[t, :2], xbar[t, 2:], gps.sim.ee_positions(xbar[t : t + 1, :2])[0],
                               gps.targets[2], t)
        dmu_dobs = torch.func.jacrev(policy.mean)(torch.as_tensor(obs)[None])[0, :, 0].detach().numpy()  # (nu, obs_dim)
        d.qpos[:] = xbar[t, :2]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jac, None, robot.ee_site_id)
        Jee = jac[axes]
        dobs_dx = np.zeros((9, 4))
        dobs_dx[:4, :4] = np.eye(4)
        dobs_dx[4:6, :2], dobs_dx[6:8, :2] = Jee, -Jee
        np.testing.assert_allclose(lin.K[t], dmu_dobs @ dobs_dx, rtol=1e-6, atol=1e-8)
        assert np.abs(lin.K[t]).max() > 1e-2  # far above the tolerance: not a comparison of zeros
        mean = gps.policy_mean(xbar[t][None], gps.targets[2][None], np.array([t]))[0]
        np.testing.assert_allclose(lin.K[t] @ xbar[t] + lin.k[t], mean, atol=1e-12)
    np.testing.assert_allclose(lin.cov, np.broadcast_to(0.05**2 * np.eye(2), lin.cov.shape), rtol=1e-12)
    with pytest.raises(ValueError):
        linearise_policy(lambda X, t: np.zeros((len(X), 2)), xbar, np.ones(3))


def test_fitted_dynamics_on_simulator_samples_recover_the_local_linear_dynamics(demos, reach_weights) -> None:
    """Step 2 (fitted): from 200 noisy episodes of one condition the per-step fit with a weak pooled
    prior (0.01 samples x dimension) recovers the simulator's local linear dynamics, the model's
    Jacobians at the samples' mean: Fx within 5 % (Frobenius) at steps where the episodes have
    spread (late in the reach), Fu within 2 % (the actions carry independent noise)."""
    gps, s = _samples(demos, reach_weights, 200)
    X, A = s.X[1], s.A[1]
    model = linearise_dynamics(gps.model, X, A, gps.tau)
    fit = fit_dynamics(X, A, prior_strength=0.01)
    for t in (25, 45):
        assert np.linalg.norm(fit.Fx[t] - model.Fx[t]) <= 0.05 * np.linalg.norm(model.Fx[t])
        assert np.linalg.norm(fit.Fu[t] - model.Fu[t]) <= 0.02 * np.linalg.norm(model.Fu[t])


def _wls(data: RegressionData, d_obs: int, nu: int) -> np.ndarray:
    """Closed-form weighted least squares for mu(o) = K o + k: theta = [vec(K) row-major, k]."""
    N = len(data.inputs)
    Z = np.zeros((N, nu, nu * d_obs + nu))
    for a in range(nu):
        Z[:, a, a * d_obs : (a + 1) * d_obs] = data.inputs
        Z[:, a, nu * d_obs + a] = 1.0
    lhs = np.einsum("nai,nab,nbj->ij", Z, data.weights, Z)
    rhs = np.einsum("nai,nab,nb->i", Z, data.weights, data.targets)
    return np.linalg.solve(lhs, rhs)


def test_the_configs_weight_decay_reaches_every_s_step(demos, reach_weights) -> None:
    """`GPSConfig.s_step_weight_decay` is the S-steps' decay (every S-step goes through
    `GPS._s_step`): the same seed's first iteration, the first fit and its own S-step, ends with
    smaller policy weights with a decay than without, and at 0 is the plain fit bit for bit."""
    robot = load_robot("planar2")

    def weights(**kw) -> np.ndarray:
        cfg = GPSConfig(n_iterations=1, samples_per_condition=2, weights=reach_weights, **kw)
        gps = GPS.from_demos(robot, demos, cfg, seed=0)
        gps.train()
        return torch.cat([p.detach().flatten() for n, p in gps.policy.named_parameters()
                          if n != "log_std"]).numpy()

    plain = weights()
    np.testing.assert_array_equal(weights(s_step_weight_decay=0.0), plain)
    assert np.linalg.norm(weights(s_step_weight_decay=0.05)) < 0.9 * np.linalg.norm(plain)


def test_s_step_weight_decay_is_ridge_regression_for_a_linear_policy(rng) -> None:
    """With weight decay lambda, the S-step's Adam stops where grad J + lambda theta = 0, the
    minimiser of J + lambda / 2 |theta|^2 (J the weighted squared error): the closed-form ridge
    solution, not the unpenalised one. The std is not trained (nor decayed); bad decays are refused."""
    d_obs, nu, N, lam = 4, 2, 400, 0.3
    A = rng.standard_normal((N, nu, nu))
    data = RegressionData(rng.standard_normal((N, d_obs)), rng.standard_normal((N, nu)) + 2.0,
                          A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(nu))
    Z = np.zeros((N, nu, nu * d_obs + nu))
    for a in range(nu):
        Z[:, a, a * d_obs : (a + 1) * d_obs] = data.inputs
        Z[:, a, nu * d_obs + a] = 1.0
    lhs = 2.0 / N * np.einsum("nai,nab,nbj->ij", Z, data.weights, Z)
    rhs = 2.0 / N * np.einsum("nai,nab,nb->i", Z, data.weights, data.targets)
    ridge = np.linalg.solve(lhs + lam * np.eye(len(rhs)), rhs)
    policy = LinearGaussianPolicy(d_obs, nu, bias=True, init_std=0.05, learn_std=True)
    std0 = policy.std.detach().clone()
    policy.set_flat(np.concatenate([np.zeros_like(ridge), np.log(std0.numpy())]))
    s_step(policy, data, epochs=1500, lr=0.02, batch_size=N, rng=rng, weight_decay=lam)
    theta = policy.get_flat()[: len(ridge)]
    np.testing.assert_allclose(theta, ridge, atol=2e-3)
    assert np.max(np.abs(ridge - _wls(data, d_obs, nu))) > 0.05  # the decay moved the answer
    torch.testing.assert_close(policy.std.detach(), std0, rtol=0, atol=0)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="weight decay"):
            s_step(policy, data, epochs=1, lr=0.02, batch_size=N, rng=rng, weight_decay=bad)


def test_s_step_is_weighted_least_squares_for_a_linear_policy(rng) -> None:
    """Step 6: for a linear policy the S-step's objective is the precision-weighted squared error
    (equal to its numpy form at any parameters), its minimiser is the closed-form weighted least
    squares solution (the objective's gradient vanishes there), and the S-step's Adam reaches it."""
    d_obs, nu, N = 5, 2, 600
    A = rng.standard_normal((N, nu, nu))
    data = RegressionData(rng.standard_normal((N, d_obs)), rng.standard_normal((N, nu)),
                          A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(nu))
    theta_star = _wls(data, d_obs, nu)
    policy = LinearGaussianPolicy(d_obs, nu, bias=True, init_std=0.05)

    def objective_np(theta: np.ndarray) -> float:
        K, k = theta[: nu * d_obs].reshape(nu, d_obs), theta[nu * d_obs :]
        r = data.inputs @ K.T + k - data.targets
        return float(np.einsum("ni,nij,nj->n", r, data.weights, r).mean())

    theta = rng.standard_normal(nu * d_obs + nu)
    policy.set_flat(theta)
    assert float(s_step_objective(policy, data).detach()) == pytest.approx(objective_np(theta), rel=1e-12)
    policy.set_flat(theta_star)
    grads = torch.autograd.grad(s_step_objective(policy, data), list(policy.parameters()))
    assert max(float(g.abs().max()) for g in grads) < 1e-12
    policy.set_flat(np.zeros_like(theta))
    s_step(policy, data, epochs=400, lr=0.02, batch_size=N, rng=rng)
    assert objective_np(policy.get_flat()) <= objective_np(theta_star) * (1 + 1e-6)
    np.testing.assert_allclose(policy.get_flat(), theta_star, atol=1e-3)
