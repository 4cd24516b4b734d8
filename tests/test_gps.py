"""Guided policy search, the trajectory-optimiser oracles and the flagship pipeline (fast twins;
the `psuite reproduce gps-arm --quick` run is in the slow tier)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from policysearch.envs.arm import ArmReachEnv, ReachTask
from policysearch.gps import GPS, GPSConfig, bounded_step
from policysearch.lgc import LinearGaussianController, LinearGaussianDynamics, QuadraticCost, kl_constrained_step
from policysearch.robots import load_robot
from reproduce.gps_arm import PipelineConfig, _noisy_collect, run_pipeline, steps_to, write_outputs
from trajopt.demos import DemoConfig, ReplanOracle, generate_demos
from trajopt.lqr import PlanOracle
from trajopt.ocp import ReachWeights

WEIGHTS = ReachWeights(smoothness=0.0)


@pytest.fixture(scope="module")
def demos():
    return generate_demos(DemoConfig(n_episodes=4, seed=3, n_workers=1, weights=WEIGHTS))


def test_time_feature_observation() -> None:
    env = ArmReachEnv("planar2", time_feature=True, horizon=20)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (ReachTask(env.robot.spec).obs_dim + 1,) and obs[-1] == 1.0
    for _ in range(5):
        obs, *_ = env.step(np.zeros(2))
    assert obs[-1] == pytest.approx(15 / 20)
    with pytest.raises(ValueError, match="pass the step t"):
        ReachTask(env.robot.spec, time_feature=True).observe(np.zeros(2), np.zeros(2), np.zeros(3), np.zeros(3))


def test_plan_oracle_is_the_tracking_law(demos) -> None:
    robot = load_robot("planar2")
    oracle = PlanOracle.from_demos(robot, demos)
    tau = robot.spec.tau_max
    for tr in demos:
        T = len(tr)
        # On the plan the deviation is zero: the label is the planned torque.
        task = ReachTask(robot.spec)
        x = tr.infos["x_ref"]
        obs = task.observe(x[:, :2], x[:, 2:], _ee(robot, x[:, :2]), np.repeat(tr.episode_info["target"][None], T, 0))
        np.testing.assert_allclose(oracle.label(obs, np.arange(T)), np.clip(tr.infos["u_ref"] / tau, -1, 1), atol=1e-12)
        # Off the plan: u* + K dx.
        dx = np.array([0.01, -0.02, 0.0, 0.05])
        obs2 = obs.copy()
        obs2[:, :4] += dx
        want = np.clip(tr.infos["u_ref"] + tr.infos["K"] @ dx, -tau, tau) / tau
        np.testing.assert_allclose(oracle.label(obs2, np.arange(T)), want, atol=1e-12)
    wrong = obs.copy()
    wrong[:, -1] += 0.3  # names a target no plan reaches
    with pytest.raises(ValueError, match="no plan reaches"):
        oracle.label(wrong, np.arange(T))


def test_plan_oracle_takes_over_outside_its_tube(demos) -> None:
    """With a tube the oracle drives exactly where a joint is farther than the tube from the
    plan, and DAgger's mixture (beta = 0) hands it the controls there and only there."""
    from irl.dagger import MixtureActor

    robot = load_robot("planar2")
    oracle = PlanOracle.from_demos(robot, demos, tube=0.1)
    tr = demos[0]
    T = len(tr)
    x = tr.infos["x_ref"]
    obs = ReachTask(robot.spec).observe(x[:, :2], x[:, 2:], _ee(robot, x[:, :2]),
                                        np.repeat(tr.episode_info["target"][None], T, 0))
    shift = np.where(np.arange(T) % 2 == 0, 0.15, 0.05)  # even steps leave the tube, odd stay in
    obs[:, 1] += shift
    want = shift > 0.1
    np.testing.assert_array_equal(oracle.takes_over(obs, np.arange(T)), want)
    assert (oracle.asked, oracle.took_over) == (T, int(want.sum()))
    learner_action = np.full((T, 2), 0.123)
    mix = MixtureActor(oracle, lambda o, t: learner_action, 0.0, np.random.default_rng(0))
    got = mix(obs, np.arange(T))
    np.testing.assert_allclose(got[want], oracle.label(obs, np.arange(T))[want])
    np.testing.assert_allclose(got[~want], learner_action[~want])
    assert not PlanOracle.from_demos(robot, demos).takes_over(obs, np.arange(T)).any()
    with pytest.raises(ValueError, match="tube must be a positive"):
        PlanOracle.from_demos(robot, demos, tube=0.0)


def _ee(robot, q: np.ndarray) -> np.ndarray:
    from policysearch.envs.arm import ArmBatch

    return ArmBatch(robot).ee_positions(q)


def test_replan_oracle_on_the_plan_reproduces_it(demos) -> None:
    """Re-planned from the expert's own executed states, iLQR returns (nearly) the same actions."""
    robot = load_robot("planar2")
    oracle = ReplanOracle(PlanOracle.from_demos(robot, demos), every=25, weights=WEIGHTS)
    tr = demos[0]
    labels = oracle.label_episode(tr.obs)
    assert labels.shape == tr.acts.shape and oracle.solves == 2 and oracle.failures == 0
    np.testing.assert_allclose(labels, tr.acts, atol=0.05)


def test_gps_fast_twin(demos) -> None:
    """Two MDGPS iterations on 4 conditions: sample counts exact, the C-step within its KL bound,
    the first fit to the optimiser's controllers reaching the training targets."""
    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=2, samples_per_condition=2, kl_step=0.2, weights=WEIGHTS)
    gps = GPS.from_demos(robot, demos, cfg, seed=0)
    res = gps.train()
    M, n, T = len(demos), 2, robot.spec.horizon
    assert [h.env_steps for h in res.history] == [2 * M * n * T, M * n * T]
    assert res.env_steps == 3 * M * n * T
    for h in res.history:
        assert h.kl <= 1.01 * cfg.kl_step * T  # each condition's step meets the bound or is not taken
    assert res.history[0].extras["train_final_distance"] < 0.05  # vs ~0.3 m at the start
    d = gps.evaluate(gps.q0s, gps.targets)
    assert d.shape == (M,) and np.all(np.isfinite(d))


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
    with pytest.raises(ValueError, match="one target per initial state"):
        GPS(robot, np.zeros((3, 2)), np.zeros((2, 3)), GPSConfig(), seed=0)
    xs = np.zeros((4, 50, 4))
    with pytest.raises(ValueError, match="plans for 4 conditions"):
        GPS(robot, np.zeros((4, 2)), np.zeros((4, 3)), GPSConfig(), seed=0, plans=(xs, np.zeros((4, 49, 2)), xs))


def test_pipeline_fast_twin(tmp_path: Path) -> None:
    cfg = PipelineConfig(n_conditions=4, n_heldout=10, rounds=2, workers=1,
                         gps=GPSConfig(n_iterations=1, samples_per_condition=2, kl_step=0.5),
                         reinforce_iterations=1, reinforce_episodes=8)
    res = run_pipeline(cfg)
    T = 50
    names = [m.method for m in res.methods]
    assert names == ["expert (trajopt)", "BC", "DART", "DAgger", "MDGPS", "REINFORCE"]
    expert, bc, dart, dag, gps, rf = res.methods
    assert expert.success == 1.0 and expert.sim_steps == 4 * T
    # BC: one noise-free pass (the demos again); DART and DAgger: equal expert labels.
    # Simulator steps = demo execution + the rollouts.
    assert bc.expert_labels == 4 * T and bc.sim_steps == 2 * 4 * T and len(bc.curve) == 1
    assert dart.expert_labels == dag.expert_labels == 2 * 4 * T
    assert dart.sim_steps == dag.sim_steps == 4 * T + 2 * 4 * T
    assert gps.sim_steps == 4 * T + 2 * 4 * 2 * T
    assert rf.sim_steps == dart.sim_steps + 8 * T
    for m in res.methods[1:]:
        assert 0.0 <= m.success <= 1.0 and m.curve and m.curve[-1][1] == m.success
    files = write_outputs(res, tmp_path)
    assert files[0].exists() and files[0].stat().st_size > 10_000 and len(files) == 6
    assert {f.name for f in files[1:]} == {f"planar2_{m}.pt" for m in ("bc", "dart", "dagger", "mdgps", "reinforce")}
    assert steps_to([(10, 0.5), (20, 0.95)], 0.9) == 20 and steps_to([(10, 0.5)], 0.9) is None


def test_noise_free_expert_rollouts_repeat_the_demos(demos) -> None:
    """Why BC gets one pass: more noise-free expert rollouts from the same starts add no labels."""
    robot = load_robot("planar2")
    task = ReachTask(robot.spec, time_feature=True)
    collect = _noisy_collect(robot, task, demos, 0.0)
    again = collect(PlanOracle.from_demos(robot, demos).label, 2 * len(demos), 5)
    n = 2 * robot.spec.nq
    for k, tr in enumerate(again):
        d = demos[k % len(demos)]
        np.testing.assert_allclose(tr.obs[:, :n], d.obs[:, :n], atol=1e-9)
        np.testing.assert_allclose(tr.acts, d.acts, atol=1e-9)
    noisy = _noisy_collect(robot, task, demos, 0.05)(PlanOracle.from_demos(robot, demos).label, len(demos), 5)
    assert np.abs(noisy[0].acts - demos[0].acts).max() > 0.01


def test_pipeline_takes_the_robots_kl_step_unless_given() -> None:
    assert PipelineConfig().gps.kl_step == 0.05 and PipelineConfig(robot="panda").gps.kl_step == 0.5
    assert PipelineConfig(robot="planar3").gps.kl_step == 0.5
    assert PipelineConfig().gps.n_iterations == 12
    given = GPSConfig(kl_step=0.3)
    assert PipelineConfig(robot="panda", gps=given).gps is given


def test_gym_env_with_time_feature_registers() -> None:
    import policysearch.envs  # noqa: F401

    env = gym.make("psuite/ArmReach-v0", robot="planar2", time_feature=True)
    assert env.observation_space.shape == (ReachTask(load_robot("planar2").spec).obs_dim + 1,)


@pytest.mark.slow
def test_gps_arm_quick_reproduction_passes(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from reproduce.cli import app

    res = CliRunner().invoke(app, ["reproduce", "gps-arm", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(("variant", "dynamics"), [("trajectory_kl", "model"), ("mdgps", "fitted")])
def test_gps_variants_run_and_respect_the_bound(demos, variant: str, dynamics: str) -> None:
    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=1, samples_per_condition=3, kl_step=0.2, variant=variant, dynamics=dynamics,
                    weights=WEIGHTS)
    res = GPS.from_demos(robot, demos, cfg, seed=0).train()
    h = res.history[0]
    assert np.isfinite(h.s_step_loss) and np.isfinite(h.sample_distance)
    assert h.kl <= 1.01 * cfg.kl_step * robot.spec.horizon


def test_quadratic_cost_is_exact_at_its_expansion_point(demos) -> None:
    """The absolute-form expansion carries its constants: at the trajectory it was expanded about,
    its expected cost under zero covariance is the task cost itself (so expansions about different
    trajectories compare), and off it the quadratic model's error is second order."""
    from policysearch.lgc import Marginals, expected_cost

    robot = load_robot("planar2")
    gps = GPS.from_demos(robot, demos, GPSConfig(n_iterations=1, weights=WEIGHTS), seed=0)
    T, nx, nu = gps.T, gps.nx, gps.nu
    tr = demos[1]
    xbar = np.vstack([tr.infos["x_ref"], tr.obs[-1:, :nx]])
    abar = np.clip(tr.infos["u_ref"] / robot.spec.tau_max, -1, 1)
    cost = gps.quadratic_cost(1, xbar, abar)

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
    from policysearch.gps import step_multiplier

    assert step_multiplier(2.0, 1.0) == pytest.approx(1.0)
    assert step_multiplier(2.0, 1.5) == pytest.approx(2.0)
    assert step_multiplier(2.0, 2.0) == 5.0
    assert step_multiplier(2.0, 0.0) == pytest.approx(0.5)
    assert step_multiplier(2.0, -100.0) == 0.1


def test_gps_step_adaptation_applies_the_rule(demos) -> None:
    """With step adaptation the second iteration's KL step is the first's times the rule's factor
    of the recorded improvements (clipped to the bounds), and the C-step keeps within it."""
    from policysearch.gps import step_multiplier

    robot = load_robot("planar2")
    cfg = GPSConfig(n_iterations=2, samples_per_condition=2, kl_step=0.2, step_adaptation=True, weights=WEIGHTS)
    res = GPS.from_demos(robot, demos, cfg, seed=0).train()
    first, second = res.history
    assert first.extras["step_mult"] == 1.0 and "predicted_improvement" not in first.extras
    e = second.extras
    want = float(np.clip(step_multiplier(e["predicted_improvement"], e["actual_improvement"]), *cfg.step_bounds))
    assert e["step_mult"] == pytest.approx(want)
    assert second.kl <= 1.01 * cfg.kl_step * e["step_mult"] * robot.spec.horizon or second.eta <= 1.0001e-8
