"""The flagship pipeline (`reproduce.gps_arm`): a fast twin with exact step and label counts, and
the quick reproduction (slow)."""

from __future__ import annotations

import dataclasses
import importlib.util
import itertools
import shlex
from pathlib import Path

import numpy as np
import pytest

from policysearch.arm.model import load_robot
from policysearch.arm.sim import evaluate_reaching
from policysearch.arm.task import ReachTask
from policysearch.gps.mdgps import GPSConfig
from policysearch.policies import load_policy
from reproduce.gps_arm import (
    CHOICES,
    HELDOUT_SEED,
    GpsArmConfig,
    MethodResult,
    PipelineConfig,
    metrics_of,
    noisy_collect,
    observed,
    require_baselines,
    run_pipeline,
    steps_to,
    success_at,
    write_outputs,
)
from reproduce.heldout import metric_roles
from trajopt.oracles import PlanOracle


def test_pipeline_fast_twin(tmp_path: Path) -> None:
    cfg = PipelineConfig(n_conditions=4, n_validation=10, n_test=12, rounds=2, workers=1,
                         gps=GPSConfig(n_iterations=1, samples_per_condition=2, kl_step=0.5),
                         reinforce_iterations=1, reinforce_episodes=8)
    res = run_pipeline(cfg)
    T = 50
    names = [m.method for m in res.methods]
    assert names == ["expert (trajopt)", "BC", "BC (equal labels)", "DART", "DAgger", "MDGPS", "REINFORCE"]
    expert, bc, bc_eq, dart, dag, gps, rf = res.methods
    assert expert.sim_steps == 4 * T and len(res.demos) == 4
    # Labels: BC the demos; BC at equal labels the demos of R M = 8 conditions, as many as
    # DART's and DAgger's R rounds of M rollouts.
    assert bc.expert_labels == bc.sim_steps == 4 * T and len(bc.curve) == 1
    assert bc_eq.expert_labels == bc_eq.sim_steps == dart.expert_labels == dag.expert_labels == 2 * 4 * T
    # Simulator steps: the demos' tracking rollouts + the rollouts; MDGPS's first fit and one iteration.
    assert dart.sim_steps == dag.sim_steps == 4 * T + 2 * 4 * T
    assert gps.sim_steps == 4 * T + 2 * 4 * 2 * T
    assert rf.sim_steps == dart.sim_steps + 8 * T
    # Planner model evaluations: every method built on the demos carries theirs; BC at equal
    # labels those of its 8 plans; MDGPS adds one linearisation (T steps, T Jacobians) per condition.
    prov = res.demos.meta.provenance
    assert len(prov["model_steps"]) == 4 and expert.model_evals == (sum(prov["model_steps"]),
                                                                     sum(prov["model_derivatives"]))
    assert expert.model_evals[0] > 4 * T and bc.model_evals == dart.model_evals == dag.model_evals == expert.model_evals
    assert bc_eq.model_evals[0] > expert.model_evals[0]
    assert gps.model_evals == (expert.model_evals[0] + 4 * T, expert.model_evals[1] + 4 * T)
    files = write_outputs(res, tmp_path)
    assert files[0].exists() and files[0].stat().st_size > 10_000 and len(files) == 7
    keys = ("bc", "bc_equal", "dart", "dagger", "mdgps", "reinforce")
    assert {f.name for f in files[1:]} == {f"planar2_{m}.pt" for m in keys}
    # Each saved policy, reloaded and run from the test starts (drawn here from HELDOUT_SEED after
    # the validation ones), gives the success and distance the table reports, and the curve ends there.
    robot = load_robot("planar2")
    rng = np.random.default_rng([HELDOUT_SEED, cfg.seed])
    vq, vt = robot.sample_initial_q(rng, cfg.n_validation), robot.sample_targets(rng, cfg.n_validation)
    q0s, targets = robot.sample_initial_q(rng, cfg.n_test), robot.sample_targets(rng, cfg.n_test)
    assert not (targets[:, None] == vt[None]).all(-1).any()  # disjoint sets: no test target is a validation one
    task = ReachTask(robot.spec, time_feature=True)
    for key, m in zip(keys, res.methods[1:], strict=True):
        policy = load_policy(tmp_path / f"planar2_{key}.pt")
        act = policy.numpy_sampler(np.random.default_rng(0), deterministic=True)
        e = evaluate_reaching(robot, lambda o, t, act=act: act(o), q0s, targets, task=task)
        assert (e["success"], e["final_distance"]) == (m.test_success, m.final_distance), m.method
        v = evaluate_reaching(robot, lambda o, t, act=act: act(o), vq, vt, task=task)
        assert v["success"] == m.val_success, m.method
        # training success: from the demos' own starts and targets
        tq = np.stack([tr.episode_info["q0"] for tr in res.demos])
        tt = np.stack([tr.episode_info["target"] for tr in res.demos])
        tr_ = evaluate_reaching(robot, lambda o, t, act=act: act(o), tq, tt, task=task)
        assert tr_["success"] == m.train_success, m.method
        assert m.curve[-1][1] == m.test_success
    metrics = metrics_of(res)
    assert metrics["planar2_dagger_minus_bc_equal_test"] == dag.test_success - bc_eq.test_success
    roles = metric_roles(metrics)
    assert roles["planar2_mdgps_val_success"] == "validation" and roles["planar2_mdgps_test_success"] == "test"
    assert roles["planar2_dagger_minus_bc_equal_test"] == "test" and "planar2_mdgps_sim_steps" not in roles
    assert metrics["planar2_mdgps_train_success"] == gps.train_success and "planar2_mdgps_train_success" not in roles
    # A method's row does not depend on which others run with it (a sweep of one method's row
    # stands for that row of the whole pipeline): MDGPS alone gives the same row, wall time aside.
    alone = run_pipeline(dataclasses.replace(cfg, methods=("mdgps",)))
    assert [m.method for m in alone.methods] == ["expert (trajopt)", "MDGPS"]

    def row(m) -> dict:
        return {k: v for k, v in dataclasses.asdict(m).items() if k not in ("wall_time", "policy")}

    assert row(alone.methods[1]) == row(gps)


def test_steps_to_threshold_and_success_at_a_step_count() -> None:
    curve = [(10, 0.5), (20, 0.95), (40, 0.8)]
    assert steps_to(curve, 0.9) == 20 and steps_to([(10, 0.5)], 0.9) is None
    assert success_at(curve, 30) == 0.95 and success_at(curve, 40) == 0.8
    assert success_at(curve, 41) is None  # the budget ends before: not decided
    assert success_at(curve, 5) is None
    row = MethodResult("x", 0.5, 0.5, 0.1, 40, (0, 0), 0, 1.0, [(10, 0.5), (40, 0.8)]).row()
    assert row["steps to 90%"] == "not reached within 40"


def test_demos_as_observed_with_the_time_feature(demos) -> None:
    robot = load_robot("planar2")
    task = ReachTask(robot.spec, time_feature=True)
    seen = observed(demos, task)
    rollouts = noisy_collect(robot, task, demos, 0.0)(PlanOracle.from_demos(robot, demos).label, len(demos), 5)
    # What the task observes along the demos is what its noise-free expert rollouts record.
    for a, b, d in zip(seen, rollouts, demos, strict=True):
        assert a.obs.shape[1] == d.obs.shape[1] + 1 == task.obs_dim
        np.testing.assert_allclose(a.obs, b.obs, atol=1e-9)
        np.testing.assert_array_equal(a.acts, d.acts)


def test_a_full_run_without_stable_baselines3_is_refused_before_any_work(monkeypatch) -> None:
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "stable_baselines3" else real(name, *a))
    with pytest.raises(RuntimeError, match="make baselines"):
        require_baselines(GpsArmConfig().planar2)
    require_baselines(GpsArmConfig().panda)  # no model-free rows: nothing needed


def test_settings_reach_each_robots_pipeline() -> None:
    from reproduce.settings import apply_settings

    cfg = apply_settings(GpsArmConfig(), {"robots": "panda", "panda.gps.kl_step": "0.2", "panda.methods": "mdgps"})
    assert [c.robot for c in cfg.pipelines()] == ["panda"]
    assert cfg.panda.gps.kl_step == 0.2 and cfg.panda.methods == ("mdgps",)
    with pytest.raises(ValueError, match="reinforce fine-tunes"):
        PipelineConfig(methods=("reinforce",))
    with pytest.raises(ValueError, match="subset"):
        PipelineConfig(methods=("ppo2",))


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                    reason="stable-baselines3 is the baselines extra (`make baselines`; make test installs it)")
def test_model_free_rows_fast_twin() -> None:
    """PPO and SAC with rl-zoo3's settings: every environment step counted, the curve read every
    eval_every steps, and the 10x question undecided when the budget ends before it."""
    cfg = PipelineConfig(n_conditions=4, n_validation=10, n_test=10, rounds=2, workers=1,
                         methods=("mdgps", "ppo", "sac"), ppo_steps=1024, sac_steps=600, eval_every=250,
                         gps=GPSConfig(n_iterations=1, samples_per_condition=2, kl_step=0.5))
    res = run_pipeline(cfg)
    ppo, sac = res.method("PPO (SB3)"), res.method("SAC (SB3)")
    assert ppo.sim_steps == 1024 and sac.sim_steps == 600
    assert [n for n, _ in ppo.curve] == [250, 500, 750, 1000, 1024]
    assert [n for n, _ in sac.curve] == [250, 500, 600]
    assert "Reacher-v2" in ppo.note and "ReacherBulletEnv-v0" in sac.note
    m = metrics_of(res)
    assert m["planar2_ppo_sim_steps"] == 1024 and m["planar2_ppo_test_success_at_10x_mdgps_steps"] is None


def test_ddpg_td3_rows_fast_twin() -> None:
    """The suite's DDPG and TD3 as gps-arm baselines: every environment step counted, the curve read
    every eval_every steps, the zoo's td3 settings named."""
    cfg = PipelineConfig(n_conditions=4, n_validation=10, n_test=10, rounds=2, workers=1,
                         methods=("mdgps", "ddpg", "td3"), ddpg_steps=600, eval_every=250,
                         gps=GPSConfig(n_iterations=1, samples_per_condition=2, kl_step=0.5))
    res = run_pipeline(cfg)
    for name in ("DDPG", "TD3"):
        m = res.method(name)
        assert m.sim_steps == 600
        assert [n for n, _ in m.curve] == [250, 500, 600]
        assert "td3.yml" in m.note
    m = metrics_of(res)
    assert m["planar2_td3_sim_steps"] == 600 and m["planar2_td3_test_success_at_10x_mdgps_steps"] is None


def test_a_resumed_seed_trains_only_the_model_free_rows_not_yet_kept(tmp_path: Path, monkeypatch) -> None:
    """Each model-free row is kept as soon as it is done: a rerun after a kill trains only the rows
    not kept (here TD3), and gives rows equal to the uninterrupted run's; a kept row made with
    other settings, or unreadable, is trained again."""
    import dataclasses

    import reproduce.gps_arm as ga

    cfg = PipelineConfig(n_conditions=4, n_validation=10, n_test=10, rounds=2, workers=1,
                         methods=("ddpg", "td3"), ddpg_steps=300, eval_every=250)

    def rows(res) -> list[dict]:
        return [{k: v for k, v in dataclasses.asdict(m).items() if k not in ("wall_time", "policy")}
                for m in res.methods[1:]]  # the model-free rows (the expert's has NaN successes)

    whole = run_pipeline(cfg, keep=tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.row.json")) == ["planar2_ddpg.row.json", "planar2_td3.row.json"]
    (tmp_path / "planar2_td3.row.json").unlink()  # killed while TD3 trained
    trained: list[str] = []
    original = ga._offpolicy

    def spy(algo, *args, **kwargs):
        trained.append(algo)
        return original(algo, *args, **kwargs)

    monkeypatch.setattr(ga, "_offpolicy", spy)
    resumed = run_pipeline(cfg, keep=tmp_path)
    assert trained == ["td3"] and rows(resumed) == rows(whole)
    (tmp_path / "planar2_td3.row.json").write_text("{")  # unreadable
    run_pipeline(dataclasses.replace(cfg, ddpg_steps=260), keep=tmp_path)  # other settings
    assert trained == ["td3", "ddpg", "td3"]


def test_noise_free_expert_rollouts_repeat_the_demos(demos) -> None:
    """Why BC gets one pass: more noise-free expert rollouts from the same starts add no labels."""
    robot = load_robot("planar2")
    task = ReachTask(robot.spec, time_feature=True)
    collect = noisy_collect(robot, task, demos, 0.0)
    again = collect(PlanOracle.from_demos(robot, demos).label, 2 * len(demos), 5)
    n = 2 * robot.spec.nq
    for k, tr in enumerate(again):
        d = demos[k % len(demos)]
        np.testing.assert_allclose(tr.obs[:, :n], d.obs[:, :n], atol=1e-9)
        np.testing.assert_allclose(tr.acts, d.acts, atol=1e-9)
    noisy = noisy_collect(robot, task, demos, 0.05)(PlanOracle.from_demos(robot, demos).label, len(demos), 5)
    assert np.abs(noisy[0].acts - demos[0].acts).max() > 0.01


def test_pipeline_takes_the_robots_kl_step_unless_given() -> None:
    assert PipelineConfig().gps.kl_step == 0.1 and PipelineConfig(robot="panda").gps.kl_step == 1.0
    assert PipelineConfig(robot="planar3").gps.kl_step == 0.5
    assert PipelineConfig().gps.n_iterations == 20 and PipelineConfig(robot="panda").gps.n_iterations == 12
    # the warm S-step epochs: planar2's choice, GPSConfig's 30 elsewhere
    assert [PipelineConfig(robot=r).gps.s_step_epochs_warm for r in ("planar2", "panda", "planar3")] == [10, 30, 30]
    given = GPSConfig(kl_step=0.3)
    assert PipelineConfig(robot="panda", gps=given).gps is given


@pytest.mark.parametrize("name", ["gps-arm", "gps-arm-planar3", "gps-peg"])
def test_the_defaults_are_the_choices_made_on_validation(name: str) -> None:
    """Each `CHOICES` entry is the reproduction's default, its sweep selects on a validation
    metric, and its command sets what it fixes."""
    from reproduce import gps_arm_planar3, gps_peg
    from reproduce.heldout import metric_role
    from reproduce.settings import setting_text
    from reproduce.sweep import parse_grid, parse_seeds

    cfg, choices = {"gps-arm": (GpsArmConfig(), CHOICES),
                    "gps-arm-planar3": (gps_arm_planar3.PLANAR3, gps_arm_planar3.CHOICES),
                    "gps-peg": (gps_peg.GPSPegConfig(), gps_peg.CHOICES)}[name]
    for c in choices:
        assert c.command().startswith(f"psuite sweep {name} --seeds {c.seeds} ")
        assert min(parse_seeds(c.seeds)) >= 100  # never a reported seed (0-4)
        value: object = cfg
        for part in c.setting.split("."):
            value = getattr(value, part)
        if (name, c.setting) == ("gps-peg", "iterations"):  # None: the full run's count (4 in the quick run)
            assert value is None
            value = gps_peg.FULL_ITERATIONS
        assert value == c.value, c.setting
        assert c.value in c.grid and metric_role(c.metric) == "validation"
        words = shlex.split(c.command())  # as a shell passes it (an empty tuple is quoted: 'variants=()')
        grid = parse_grid([w for flag, w in itertools.pairwise(words) if flag == "--set"])
        assert grid[c.setting] == tuple(map(setting_text, c.grid))
        assert all(grid[k] == (v,) for k, v in c.fixed)


@pytest.mark.slow
def test_gps_arm_quick_reproduction_passes(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from reproduce.cli import app

    res = CliRunner().invoke(app, ["reproduce", "gps-arm", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
