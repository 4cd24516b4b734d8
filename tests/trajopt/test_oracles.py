"""The trajectory optimiser as a DAgger oracle: the plans' tracking law, the tube, re-planning."""

from __future__ import annotations

import numpy as np
import pytest

from policysearch.arm.model import load_robot
from policysearch.arm.task import ReachTask
from trajopt.oracles import PlanOracle, ReplanOracle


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
    from policysearch.arm.sim import ArmSim

    return ArmSim(robot).ee_positions(q)


def test_replan_oracle_on_the_plan_reproduces_it(demos, reach_weights) -> None:
    """Re-planned from the expert's own executed states, iLQR returns (nearly) the same actions."""
    robot = load_robot("planar2")
    oracle = ReplanOracle(PlanOracle.from_demos(robot, demos), every=25, weights=reach_weights)
    tr = demos[0]
    labels = oracle.label_episode(tr.obs)
    assert labels.shape == tr.acts.shape and oracle.solves == 2 and oracle.failures == 0
    np.testing.assert_allclose(labels, tr.acts, atol=0.05)
