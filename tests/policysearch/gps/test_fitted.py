"""GPS under unknown dynamics on the peg task: the cost's expansion, the from-scratch controller,
sampling and its step count, and the trajectory loop improving the peg's cost on fitted dynamics."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pinocchio as pin
import pytest

from policysearch.arm.peg import PegCost, PegInsertionEnv, approach_path
from policysearch.gps.fitted import (
    PegGPS,
    PegGPSConfig,
    PegPolicyConfig,
    PegTrajectoryGPS,
    controller_actor,
    evaluation_samples,
    hold_controller,
    left_the_bottom,
    outcomes,
    plan_controller,
    quadratise_peg_cost,
    sample_peg,
)
from policysearch.gps.linear_gaussian import forward


@pytest.fixture(scope="module")
def env() -> PegInsertionEnv:
    return PegInsertionEnv("train")


def _true_cost(cost: PegCost, x: np.ndarray, a: np.ndarray | None) -> float:
    """The env's cost of the step into state x with action a; a None: the last state (its action
    term is the last step's, expanded at t = T - 1), whose distance terms `final_weight` scales."""
    return float(cost(x[14:20], np.zeros(7) if a is None else a, final=a is None))


@pytest.mark.parametrize(("axis_weights", "final_weight"), [((1.0, 1.0, 1.0), 1.0), ((2.0, 2.0, 1.0), 1.0),
                                                            ((2.0, 2.0, 1.0), 10.0)])
def test_the_cost_expansion_is_exact_at_the_mean_with_the_true_gradient_and_psd_hessians(
        rng, axis_weights, final_weight) -> None:
    cost = PegCost(axis_weights=axis_weights, final_weight=final_weight)
    T, nx, nu = 4, 26, 7
    xbar = rng.normal(0.0, 0.5, (T + 1, nx))
    xbar[:, 14:20] = rng.normal(0.0, 0.03, (T + 1, 6))  # offsets of a few cm
    abar = rng.uniform(-0.5, 0.5, (T, nu))
    q = quadratise_peg_cost(cost, xbar, abar, 7)
    assert q.const is not None
    for t in range(T + 1):
        z = np.concatenate([xbar[t], abar[t] if t < T else np.zeros(nu)])
        model = 0.5 * z @ q.C[t] @ z + q.c[t] @ z + q.const[t]
        a = abar[t] if t < T else None
        assert model == pytest.approx(_true_cost(cost, xbar[t], a), rel=1e-12, abs=1e-12)
        h = 1e-6
        grad = np.empty(nx + nu)
        for j in range(nx + nu):
            e = np.zeros(nx + nu)
            e[j] = h
            zp, zm = z + e, z - e
            grad[j] = (_true_cost(cost, zp[:nx], zp[nx:] if t < T else None)
                       - _true_cost(cost, zm[:nx], zm[nx:] if t < T else None)) / (2 * h)
        np.testing.assert_allclose(q.C[t] @ z + q.c[t], grad, atol=1e-5)
        assert np.linalg.eigvalsh(q.C[t]).min() > -1e-9
        # across the weighted offset S d the log term's curvature is positive and kept:
        # w_l2 + 2 w_log / s along S^-1 v for a unit v orthogonal to S d
        S = np.sqrt(np.tile(axis_weights, 2))
        d = xbar[t, 14:20] * S
        s = d @ d + cost.alpha
        v = rng.standard_normal(6)
        v -= (v @ d) / (d @ d) * d
        v /= np.linalg.norm(v)
        H = q.C[t][14:20, 14:20]
        w = final_weight if t == T else 1.0
        assert (v / S) @ H @ (v / S) == pytest.approx(w * (cost.w_l2 + 2 * cost.w_log / s), rel=1e-9)


def test_the_hold_controller_is_an_inertia_scaled_pd_and_holds_the_start(env: PegInsertionEnv, rng) -> None:
    s = env.task.robot.spec
    c = hold_controller(env, env.horizon, 8.0, 1e-6)
    M = pin.crba(env.task.robot.pin_model, env.task.robot.pin_model.createData(), s.q_home)
    M = np.triu(M) + np.triu(M, 1).T
    x = rng.normal(0.0, 1.0, 26)
    tau = M @ (64.0 * (s.q_home - x[:7]) - 16.0 * x[7:14])
    np.testing.assert_allclose(c.K[7] @ x + c.k[7], tau / s.tau_max, atol=1e-12)
    mean = controller_actor([c], np.random.default_rng(0), deterministic=True)
    np.testing.assert_array_equal(mean(0, x, 7), c.K[7] @ x + c.k[7])  # no noise drawn
    smp = sample_peg(env, env.task.hole_positions("train")[:1], controller_actor([c], rng), 3, rng)
    assert np.all(np.abs(smp.A) < 1.0)  # nothing clipped
    assert np.abs(smp.X[0, :, 0, :7] - s.q_home).max() <= 0.02 + 1e-12  # the env's start spread
    assert np.abs(smp.X[0, :, -1, :7] - s.q_home).max() < 2e-3  # pulled back and held


def test_sampling_counts_every_step_records_the_env_cost_and_is_seeded(env: PegInsertionEnv) -> None:
    holes = env.task.hole_positions("train")[:2]
    c = hold_controller(env, env.horizon, 8.0, 0.05)
    a = sample_peg(env, holes, controller_actor([c, c], np.random.default_rng(1)), 3, np.random.default_rng(2))
    b = sample_peg(env, holes, controller_actor([c, c], np.random.default_rng(1)), 3, np.random.default_rng(2))
    assert a.n_steps == 2 * 3 * env.horizon
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.A, b.A)
    cost = env.task.cost
    for i in range(2):
        for j in range(3):
            total = sum(float(cost(a.X[i, j, t + 1, 14:20], a.A[i, j, t])) for t in range(env.horizon))
            assert a.costs[i, j] == pytest.approx(total, rel=1e-12)
    assert not a.success.any()  # holding the start never reaches a hole
    assert (outcomes(env, a) == "air").all() and not left_the_bottom(env, a).any()
    # the same episodes with the tip put at the bottom mid-episode, and for one also at the end
    X = a.X.copy()
    X[0, 1, 30, 14:17] = [0.0, 0.0, 0.005]
    X[1, 2, 30, 14:17] = X[1, 2, -1, 14:17] = [0.0, 0.0, 0.005]
    success = a.success.copy()
    success[1, 2] = True
    moved = dataclasses.replace(a, X=X, obs=X, success=success)
    assert left_the_bottom(env, moved).tolist() == [[False, True, False], [False, False, False]]
    assert outcomes(env, moved)[1, 2] == "in"


def test_the_trajectory_loop_improves_the_peg_cost_on_fitted_dynamics(env: PegInsertionEnv) -> None:
    """From the PD hold, 6 iterations on one training hole with the GMM prior: the samples' mean
    episode cost falls by more than 100 (fixed seed: -136 in the first, -291 in the sixth),
    the tip ends more than 10 cm closer to the hole's bottom, every C-step meets its KL bound,
    and the prior has more than one mode once the pool has grown."""
    g = PegTrajectoryGPS(env, env.task.hole_positions("train")[:1], PegGPSConfig(n_iterations=6), seed=0)
    hist = g.train()
    assert hist[-1].sample_cost < hist[0].sample_cost - 100
    assert hist[-1].extras["tip_distance"] < hist[0].extras["tip_distance"] - 0.1
    assert all(h.kl <= 1.01 * h.extras["epsilon"] for h in hist)
    assert hist[-1].modes > 1
    assert sum(h.env_steps for h in hist) == 6 * 5 * env.horizon


def test_bad_settings_are_refused(env: PegInsertionEnv) -> None:
    with pytest.raises(ValueError, match="prior must be one of"):
        PegGPSConfig(prior="dirichlet")
    with pytest.raises(ValueError, match="prior_trajectories"):
        PegGPSConfig(prior_trajectories=2)
    with pytest.raises(ValueError, match="outside the task's region"):
        PegTrajectoryGPS(env, np.array([[2.0, 0.0]]), PegGPSConfig(), seed=0)
    with pytest.raises(ValueError, match="variant must be one of"):
        PegPolicyConfig(variant="badmm")
    with pytest.raises(ValueError, match="final_hold must be a step count"):
        PegGPSConfig(final_hold=-1)
    with pytest.raises(ValueError, match="final_hold must be below the horizon 60"):
        PegTrajectoryGPS(env, env.task.hole_positions("train")[:1], PegGPSConfig(final_hold=60), seed=0)


def test_the_final_hold_gives_the_last_steps_the_gains_before_them(env: PegInsertionEnv) -> None:
    """One iteration from the over-the-hole plan on one hole, with `final_hold` 2 and without, on
    the same seed: the same samples and C-step, so the held controller is exactly the other's with
    its last two steps' gains (K, k) those of step 57, its covariances and every earlier gain
    untouched."""
    hole = env.task.hole_positions("train")[:1]
    ctrl = plan_controller(env, approach_path(env.task, hole[0]), PegGPSConfig().init_std)
    free, held = (PegTrajectoryGPS(env, hole, PegGPSConfig(n_iterations=1, final_hold=h), seed=0, controllers=[ctrl])
                  for h in (0, 2))
    free.train()
    held.train()
    a, b = free.controllers[0], held.controllers[0]
    T = env.horizon
    np.testing.assert_array_equal(b.K[:-2], a.K[:-2])
    np.testing.assert_array_equal(b.k[:-2], a.k[:-2])
    np.testing.assert_array_equal(b.K[-2:], np.stack([a.K[T - 3]] * 2))
    np.testing.assert_array_equal(b.k[-2:], np.stack([a.k[T - 3]] * 2))
    np.testing.assert_array_equal(b.cov, a.cov)
    assert not np.array_equal(a.K[-1], a.K[T - 3])  # the hold changed something


@pytest.mark.parametrize("variant", ["mdgps", "trajectory_kl"])
def test_gps_from_the_over_the_hole_plan_keeps_inserting_and_the_policy_generalises(env: PegInsertionEnv,
                                                                                    variant: str) -> None:
    """Started from the over-the-hole plan's law on the four training holes, one iteration of
    either variant: every sample goes in, the global policy (deterministic) goes in on the
    training holes and on at least 7 of the 8 test holes from fresh starts, the local controllers'
    means go in on their own holes, and the steps of the policy's first fit are counted. (Fixed
    seed: 8 of 8 for both. With only the two training holes at x = 0.44, or a first fit of 60
    epochs instead of 100, the policy went in on fewer: 2 of 8, and 3 of 4 training holes for the
    earlier GPS.)"""
    holes = env.task.hole_positions("train")
    cfg = PegGPSConfig(n_iterations=1)
    ctrls = [plan_controller(env, approach_path(env.task, h), cfg.init_std) for h in holes]
    g = PegGPS(env, holes, cfg, PegPolicyConfig(variant=variant), seed=0, controllers=ctrls)
    (rec,) = g.train()
    assert rec.sample_success == 1.0
    assert rec.env_steps == 2 * (4 * 5 * env.horizon)  # the first fit's samples and the iteration's
    assert g.evaluate(holes, 2, seed=1).mean() == 1.0
    local = g.evaluate_controllers(2, seed=3)
    assert local.shape == (4, 2) and local.all()
    assert g.evaluate(env.task.hole_positions("test"), 1, seed=2).sum() >= 7
    assert rec.kl <= 1.01 * rec.extras["epsilon"]


def test_the_acceptance_test_keeps_the_best_iterate_per_hole_and_retries_smaller(env: PegInsertionEnv) -> None:
    """With `accept`, on two training holes from the PD hold with a KL step of 20 nats per step
    (far too large, to provoke a bad step): the accepted iterate's mean cost never rises, a
    rejected iteration keeps it exactly, and a step is rejected (fixed seed: both holes in the
    fifth iteration, whose samples cost -216 against the accepted -356). Off, nothing is recorded."""
    holes = env.task.hole_positions("train")[:2]
    hist = PegTrajectoryGPS(env, holes, PegGPSConfig(n_iterations=5, kl_step=20.0, accept=True), seed=0).train()
    acc = [h.extras["accepted_cost"] for h in hist]
    assert all(b <= a for a, b in itertools.pairwise(acc))
    assert sum(h.extras["reverted"] for h in hist) >= 1
    for prev, h in itertools.pairwise(hist):
        if h.extras["reverted"] == len(holes):
            assert h.extras["accepted_cost"] == prev.extras["accepted_cost"] < h.sample_cost
        if h.extras["reverted"] == 0:
            assert h.extras["accepted_cost"] == pytest.approx(h.sample_cost)
    (off,) = PegTrajectoryGPS(env, holes, PegGPSConfig(n_iterations=1), seed=0).train()
    assert "reverted" not in off.extras and "accepted_cost" not in off.extras


def test_mdgps_acceptance_rejects_the_policy_step_whole_and_restores_the_policy(env: PegInsertionEnv) -> None:
    """MDGPS with `accept` from the over-the-hole plan, KL step 20 nats per step: a step is judged
    on the mean over holes, so every hole is reverted or none; a rejected iteration's samples cost
    more than the accepted iterate's, which stays, and the policy that made the accepted samples
    is unchanged by it (fixed seed: the second iteration's samples -146 against -338)."""
    holes = env.task.hole_positions("train")[:2]
    cfg = PegGPSConfig(n_iterations=3, kl_step=20.0, accept=True)
    ctrls = [plan_controller(env, approach_path(env.task, h), cfg.init_std) for h in holes]
    g = PegGPS(env, holes, cfg, PegPolicyConfig(variant="mdgps"), seed=0, controllers=ctrls)
    prev = g.iteration(0)
    rejected = 0
    for it in (1, 2):
        before = [p.detach().clone() for p in g._accepted_policy.parameters()]
        rec = g.iteration(it)
        assert rec.extras["reverted"] in (0.0, float(len(holes)))
        if rec.extras["reverted"]:
            rejected += 1
            assert rec.extras["accepted_cost"] == prev.extras["accepted_cost"] < rec.sample_cost
            after = list(g._accepted_policy.parameters())
            assert all(bool((a == b).all()) for a, b in zip(before, after, strict=True))
        prev = rec
    assert rejected >= 1


def test_the_plan_check_compares_the_c_steps_model_with_mujoco(env: PegInsertionEnv) -> None:
    """`planned_against_simulated` after two iterations from the over-the-hole plan on one hole:
    refused before any C-step; the planned heights are the new controller's mean forward through
    the last fitted dynamics (the start's exactly the start Gaussian's mean); MuJoCo's episodes
    are the controller's mean from seeded starts, their ends and costs those of the same episodes,
    and the planned cost is the env's, step by step along the planned mean;
    holding the last 2 steps' gains leaves every earlier planned state unchanged and changes the
    last; and where the plan goes in the model agrees with MuJoCo at the end within 1 mm, a tenth
    of the success distance (fixed seed: all three in, the model's final height 0.08 mm from
    MuJoCo's mean)."""
    hole = env.task.hole_positions("train")[:1]
    cfg = PegGPSConfig(n_iterations=2)
    g = PegTrajectoryGPS(env, hole, cfg, seed=0, controllers=[plan_controller(env, approach_path(env.task, hole[0]),
                                                                              cfg.init_std)])
    with pytest.raises(ValueError, match="needs an iteration's C-step first"):
        g.planned_against_simulated(2, seed=1)
    g.train()
    with pytest.raises(ValueError, match="hold must be a step count"):
        g.planned_against_simulated(2, seed=1, hold=env.horizon)
    check = g.planned_against_simulated(3, seed=1)
    loc = g.previous[0]
    T = env.horizon
    assert check.planned_height.shape == (1, T + 1) and check.simulated_height.shape == (1, 3, T + 1)
    m = forward(loc.dyn, loc.new, loc.x0, loc.x0_cov)
    np.testing.assert_allclose(check.planned_height[0], m.x_mean[:, 16], rtol=0, atol=1e-15)
    assert check.planned_height[0, 0] == pytest.approx(loc.x0[16], abs=1e-15)
    # the env's cost along the planned mean, step by step
    cost = sum(float(env.task.cost(m.x_mean[t + 1, 14:20], m.u_mean[t], final=t == T - 1)) for t in range(T))
    assert check.planned_cost[0] == pytest.approx(cost, rel=1e-12)
    s = evaluation_samples(env, hole, controller_actor([loc.new], np.random.default_rng(1), deterministic=True), 3, 1)
    np.testing.assert_array_equal(check.simulated_height, s.X[..., 16])
    np.testing.assert_array_equal(check.ends, outcomes(env, s))
    assert check.simulated_cost[0] == pytest.approx(s.costs.mean())
    assert (check.ends == "in").all()
    assert abs(check.planned_height[0, -1] - check.simulated_height[0, :, -1].mean()) < 0.001
    held = g.planned_against_simulated(3, seed=1, hold=2)
    np.testing.assert_array_equal(held.planned_height[0, :-2], check.planned_height[0, :-2])
    assert held.planned_height[0, -1] != check.planned_height[0, -1]


def test_renormalize_refits_the_policys_normaliser_to_each_s_steps_inputs(env: PegInsertionEnv,
                                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """`PegPolicyConfig.renormalize`: each S-step after the first fit sets the normaliser to that
    S-step's inputs' mean and std (the policy unchanged by it, `MLPGaussianPolicy.renormalize`);
    off, the first fit's statistics stay."""
    import policysearch.gps.fitted as fitted

    holes = env.task.hole_positions("train")[:2]
    seen: list[np.ndarray] = []
    real = fitted.s_step

    def spy(policy, data, **kw):  # records each S-step's inputs, then runs it
        seen.append(data.inputs.copy())
        return real(policy, data, **kw)

    monkeypatch.setattr(fitted, "s_step", spy)
    for renormalize in (False, True):
        seen.clear()
        g = PegGPS(env, holes, PegGPSConfig(n_iterations=2), PegPolicyConfig(variant="mdgps", renormalize=renormalize),
                   seed=0)
        for it in (0, 1):
            g.iteration(it)
            ref = seen[-1] if renormalize else seen[0]  # iteration 0: the first fit, then its own S-step
            np.testing.assert_allclose(g.policy.normalizer.mean.numpy(), ref.mean(axis=0), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(g.policy.normalizer.std.numpy(), ref.std(axis=0), rtol=1e-5, atol=1e-6)
        assert len(seen) == 3
        assert np.max(np.abs(seen[-1].std(axis=0) / seen[0].std(axis=0) - 1.0)) > 0.1  # the inputs did move
