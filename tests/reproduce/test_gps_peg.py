"""`psuite reproduce gps-peg`: the quick run (slow, and failing today: from scratch and from the
contact-free plan the policy does not insert), a fast twin of its table and checks on one start,
the imitation rows' expert and step counts, and bad settings refused before anything runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from reproduce.cli import app

SMALL = ["--set", "train_holes=4", "--set", "val_holes=4"]
"""The mechanics tests' split: 4 training and 4 validation holes (the defaults, 9 and 16, in the
fast twin), to keep the default test run short."""


@pytest.mark.slow
def test_gps_peg_quick_passes(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    out = json.loads((tmp_path / "results.json").read_text())
    assert out["passed"] is True, [c for c in out["checks"] if not c["passed"]]


def test_gps_peg_from_the_over_the_hole_plan_fast_twin(tmp_path: Path) -> None:
    """One iteration of both variants from the over-the-hole plan: the policy goes in on at least
    90 % of the test episodes, steps to 80 % are counted from the first fit, and the run records
    what the checks read; the two other starts' checks fail, their metrics missing from a run
    that did not include them."""
    res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", "--set", "iterations=1", "--set",
                                   "starts=over-plan", "--set", "test_starts=1", "--out", str(tmp_path)])
    out = json.loads((tmp_path / "results.json").read_text())
    assert res.exit_code == 1 and out["passed"] is False
    m = out["metrics"]
    assert m["over_plan_mdgps_test_success"] >= 0.9 and m["over_plan_trajectory_kl_test_success"] >= 0.9
    assert m["over_plan_mdgps_steps"] == 2 * 9 * 5 * 60  # the first fit's samples and one iteration's
    assert m["over_plan_mdgps_steps_to_80_test"] == 2 * 9 * 5 * 60
    # each GPS policy also on the 16 validation holes (what a tuning sweep selects on), marked as such
    assert m["over_plan_mdgps_val_success"] >= 0.9
    assert out["metric_roles"]["over_plan_mdgps_val_success"] == "validation"
    # and each hole's success, in the split's order, averaging to the split's
    for split, holes in (("train", 9), ("val", 16), ("test", 8)):
        per_hole = m[f"over_plan_mdgps_{split}_success_by_hole"]
        assert len(per_hole) == holes and np.mean(per_hole) == pytest.approx(m[f"over_plan_mdgps_{split}_success"])
    assert out["metric_roles"]["over_plan_mdgps_test_success_by_hole"] == "test"
    # how each of those episodes ended (arm.peg.OUTCOMES): "in" exactly where it succeeded
    for split, holes in (("train", 9), ("val", 16), ("test", 8)):
        ends = m[f"over_plan_mdgps_{split}_outcomes_by_hole"]
        assert [len(e) for e in ends] == [1] * holes  # test_starts=1
        assert [e.count("in") for e in ends] == m[f"over_plan_mdgps_{split}_success_by_hole"]
    assert out["metric_roles"]["over_plan_mdgps_test_outcomes_by_hole"] == "test"
    # the imitation rows too (their learning rates' choices select on these), BC's and DAgger's over the plans run
    assert out["metric_roles"]["over_plan_dagger_val_success"] == "validation"
    assert m["dagger_val_success"] == m["over_plan_dagger_val_success"]
    assert m["bc_val_success"] == m["over_plan_bc_val_success"]
    # the local controllers' means on their own training holes (a diagnostic, its episodes not counted)
    assert m["over_plan_mdgps_controller_train_success"] == m["over_plan_mdgps_controller_train_best"] == 1.0
    assert "over_plan_dagger_controller_train_success" not in m
    checks = {c["metric"]: c for c in out["checks"]}
    assert checks["over_plan_mdgps_test_success"]["passed"]
    assert checks["over_plan_mdgps_minus_trajectory_kl_test"]["passed"]
    assert not checks["scratch_mdgps_test_success"]["passed"] and checks["scratch_mdgps_test_success"]["value"] is None
    assert (tmp_path / "gps_peg_curves.png").exists()
    # the imitation rows of the same plan: as many simulator steps as MDGPS's, one curve point per DAgger round
    assert m["over_plan_bc_steps"] == m["over_plan_dagger_steps"] == 2 * 9 * 5 * 60
    assert [p[0] for p in m["over_plan_dagger_test_curve"]] == [9 * 5 * 60, 2 * 9 * 5 * 60]
    assert m["over_plan_plan_tracking_test_success"] >= 0.9  # the planner's over-the-hole path goes in
    assert "over_plan_plan_tracking_steps" not in m  # nothing learned, nothing counted
    variants = [r["variant"] for r in out["tables"]["test success"]]
    assert variants == ["MDGPS", "GPS (KL to the previous controller)", "plan + tracking", "BC", "DAgger"]
    # each GPS run with its own settings chosen on validation (`TUNED`), the others with none
    assert [r["std; cost weights; C-step"] for r in out["tables"]["test success"]] == [
        "0.02; 1:1:1; LQR; accept", "0.02; 2:2:1; LQR; accept", "", "", ""]
    assert [r["controllers' training-hole success (last; best)"] for r in out["tables"]["test success"]] == [
        "1.00; 1.00", "1.00; 1.00", "", "", ""]
    first = out["tables"]["test success"][0]["test episodes' ends"]
    assert first.startswith(f"in {m['over_plan_mdgps_test_success_by_hole'].count(1.0)}")
    # `psuite peg-holes` on this run: each test hole's success as recorded, the holes drawn again from its config
    from reproduce.gps_peg_holes import hole_reports

    (rep,) = hole_reports(tmp_path, "test")
    assert list(rep.success) == ["over_plan_mdgps", "over_plan_trajectory_kl"] and rep.seeds == (0,)
    assert [e["iqm"] for e in rep.success["over_plan_mdgps"]] == m["over_plan_mdgps_test_success_by_hole"]
    res = CliRunner().invoke(app, ["peg-holes", str(tmp_path), "--split", "val", "--run", "over_plan_mdgps"])
    assert res.exit_code == 0, res.output
    assert "success per val hole" in res.output and (tmp_path / "peg_holes_val.png").stat().st_size > 0
    assert "how the val episodes ended" in res.output
    (rep,) = hole_reports(tmp_path, "val")
    assert rep.ends["over_plan_mdgps"]["in"] == round(16 * m["over_plan_mdgps_val_success"])
    assert sum(rep.ends["over_plan_mdgps"].values()) == 16


def test_gps_peg_reinforce_counts_bc_steps_and_its_own(tmp_path: Path) -> None:
    """REINFORCE starts from the straight plan's BC policy: its steps are BC's demos' plus 5
    episodes per training hole per iteration; the straight plan tracked in MuJoCo lands on the
    block on every training hole (test_peg.py shows why), and its imitators can do no better there."""
    res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", *SMALL, "--set", "iterations=1", "--set",
                                   "starts=straight-plan", "--set", "variants=mdgps", "--set", "test_starts=1",
                                   "--set", "reinforce_iterations=2", "--out", str(tmp_path)])
    assert res.exit_code == 1, res.output
    m = json.loads((tmp_path / "results.json").read_text())["metrics"]
    assert m["straight_plan_reinforce_steps"] == m["straight_plan_bc_steps"] + 2 * 4 * 5 * 60
    assert [p[0] for p in m["straight_plan_reinforce_test_curve"]] == [2400, 3600, 4800]
    assert m["straight_plan_reinforce_test_curve"][0][1] == m["straight_plan_bc_test_success"]
    assert m["straight_plan_plan_tracking_train_success"] == 0.0
    assert m["straight_plan_bc_train_success"] == m["straight_plan_dagger_train_success"] == 0.0


def test_gps_peg_runs_the_imitation_rows_alone(tmp_path: Path, monkeypatch) -> None:
    """No GPS variant and BC alone (what the BC learning-rate choice's sweep runs): the plan's
    tracking row and BC's, nothing else; REINFORCE brings BC's row, its start; the three are
    kept as one row, which a GPS run's setting does not make stale."""
    res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", *SMALL, "--set", "iterations=1",
                                   "--set", "variants=()", "--set", "starts=over-plan", "--set", "imitators=bc",
                                   "--set", "test_starts=1", "--set", "bc_lr=0.01", "--out", str(tmp_path)])
    assert res.exit_code == 1, res.output  # the GPS checks have nothing to read
    out = json.loads((tmp_path / "results.json").read_text())
    assert [r["variant"] for r in out["tables"]["test success"]] == ["plan + tracking", "BC"]
    assert out["settings"]["bc_lr"] == "0.01" and out["settings"]["variants"] == "()"
    assert out["metric_roles"]["bc_val_success"] == "validation"
    assert not any(k.startswith("over_plan_mdgps") or "dagger" in k for k in out["metrics"])
    res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", *SMALL, "--set", "iterations=1",
                                   "--set", "variants=()", "--set", "starts=straight-plan", "--set",
                                   "imitators=reinforce", "--set", "test_starts=1", "--set", "reinforce_iterations=1",
                                   "--out", str(tmp_path / "r")])
    assert res.exit_code == 1, res.output
    out = json.loads((tmp_path / "r" / "results.json").read_text())
    assert [r["variant"] for r in out["tables"]["test success"]] == ["plan + tracking", "BC", "REINFORCE (from BC)"]
    assert out["metric_roles"]["straight_plan_reinforce_val_success"] == "validation"
    # the plan's imitation rows and REINFORCE are kept as one: run again with a GPS run's setting
    # changed, none of them is computed, and the metrics are the same
    import reproduce.gps_peg as gp

    called: list[str] = []
    original = gp._imitation
    monkeypatch.setattr(gp, "_imitation", lambda *a, **kw: called.append(a[6]) or original(*a, **kw))
    again = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", *SMALL, "--set", "iterations=1",
                                     "--set", "variants=()", "--set", "starts=straight-plan", "--set",
                                     "imitators=reinforce", "--set", "test_starts=1", "--set",
                                     "reinforce_iterations=1", "--set", "straight_plan_mdgps.std=0.05",
                                     "--out", str(tmp_path / "r")])
    assert again.exit_code == 1, again.output
    assert called == [] and sorted(p.name for p in (tmp_path / "r" / "rows").iterdir()) == [
        "imitation_straight_plan.row.json"]
    assert json.loads((tmp_path / "r" / "results.json").read_text())["metrics"] == out["metrics"]


def test_plan_expert_reads_the_hole_off_the_state_and_labels_with_its_plan() -> None:
    import numpy as np

    from policysearch.arm.peg import PegInsertionEnv
    from policysearch.gps.fitted import sample_peg
    from reproduce.gps_peg import PlanExpert

    env = PegInsertionEnv("train")
    holes = env.task.hole_positions("train")
    expert = PlanExpert(env, holes, "over-plan")
    s = sample_peg(env, holes, expert.act, 1, np.random.default_rng(0))
    for i in range(len(holes)):
        assert [expert.condition(x) for x in s.X[i, 0, ::10]] == [i] * 7
        t = np.arange(0, 60, 7)
        obs = np.concatenate([s.X[i, 0, t], ((60 - t) / 60)[:, None]], axis=1)
        c = expert.controllers[i]
        want = np.clip([c.K[k] @ s.X[i, 0, k] + c.k[k] for k in t], -1, 1)
        np.testing.assert_array_equal(expert.label(obs, t), want)
        np.testing.assert_array_equal(s.A[i, 0, t], want)  # the episodes are the expert's own
    other = sample_peg(env, env.task.hole_positions("test")[:1], PlanExpert(env, env.task.hole_positions("test")[:1],
                                                                             "over-plan").act, 1,
                       np.random.default_rng(0))
    with pytest.raises(ValueError, match="the expert has no plan"):
        expert.condition(other.X[0, 0, 5])
    with pytest.raises(ValueError, match="the expert follows a plan"):
        PlanExpert(env, holes, "scratch")


def test_gps_peg_settings_reject_bad_values(tmp_path: Path) -> None:
    for setting, message in (("iterations=0", "iterations must be >= 1"),
                             ("starts=sideways", "starts must be a non-empty subset"),
                             ("cost.axis_weights=2:2", "axis_weights must be three finite positive"),
                             ("scratch_mdgps.axis_weights=2:2", "axis_weights must be three finite positive"),
                             ("over_plan_trajectory_kl.std=0", "std must be finite and positive"),
                             ("scratch_mdgps.bounded=maybe", "is a bool (true/false)"),
                             ("gps.init_std=0.1", "sets gps.init_std per start and variant"),
                             ("gps.bounded=true", "e.g. scratch_mdgps.bounded (not gps.bounded)"),
                             ("dagger_lr=0", "learning rates must be finite and positive"),
                             ("imitators=bc:dart", "imitators must be a subset of"),
                             ("train_holes=5", "training split is a k x k grid"),
                             ("train_inset=0.1:0", "inset (x, y) must lie in [0, 0.1) x [0, 0.15)"),
                             ("val_holes=8", "val_holes=8: a validation hole lies 0.79 cm from a training hole"),
                             ("val_holes=12", "val_holes=12: a validation hole lies 0.62 cm from a test hole"),
                             ("val_holes=0", "positive number of hole positions"),
                             ("horizon=0", "horizon must be >= 1"),
                             ("scratch_mdgps.weight_decay=-0.01", "weight_decay must be finite and non-negative")):
        res = CliRunner().invoke(app, ["reproduce", "gps-peg", "--quick", "--set", setting, "--out", str(tmp_path)])
        assert res.exit_code != 0
        assert isinstance(res.exception, ValueError) and message in str(res.exception), res.output
        assert not (tmp_path / "results.json").exists()
    from reproduce.gps_peg import GPSPegConfig

    with pytest.raises(ValueError, match="nothing to run: no GPS variants and no imitation rows"):
        GPSPegConfig(variants=(), starts=("scratch",))


def test_the_horizon_setting_reaches_a_gps_runs_env_and_its_plan() -> None:
    """`horizon` sets the episode length of a GPS run's env, and the plan starts are built for it
    (a plan of the scene's 60 steps would be refused by the loop)."""
    from policysearch.gps.fitted import start_controllers
    from reproduce.gps_peg import GPSPegConfig, run_setup

    for horizon, expected in ((None, 60), (80, 80)):
        env, _, _ = run_setup(GPSPegConfig(horizon=horizon), "over-plan", "mdgps", 1)
        assert env.horizon == expected
        cs = start_controllers(env, env.holes[:1], "over-plan", 0.02)
        assert cs is not None and cs[0].T == expected


def test_the_s_step_decay_is_each_runs_own() -> None:
    """MDGPS from scratch's S-step decays its weights by its validation choice and the five other
    runs, not tuned on it, by none; `--set <run>.weight_decay` reaches that run's policy alone."""
    from reproduce.gps_peg import S_STEP_WEIGHT_DECAY, GPSPegConfig, RunTuning, policy_setup

    runs = [(s, v) for s in ("scratch", "straight-plan", "over-plan") for v in ("mdgps", "trajectory_kl")]
    got = {r: policy_setup(GPSPegConfig(), *r).s_step_weight_decay for r in runs}
    assert S_STEP_WEIGHT_DECAY == 1e-3
    assert got == {r: (S_STEP_WEIGHT_DECAY if r == ("scratch", "mdgps") else 0.0) for r in runs}
    cfg = GPSPegConfig(over_plan_trajectory_kl=RunTuning(std=0.02, weight_decay=0.01))
    assert policy_setup(cfg, "over-plan", "trajectory_kl").s_step_weight_decay == 0.01
    assert policy_setup(cfg, "over-plan", "mdgps").s_step_weight_decay == 0.0
    assert policy_setup(cfg, "over-plan", "trajectory_kl").std == 0.02


@pytest.mark.parametrize(("setting", "text", "field", "value", "cell", "bad", "message"), [
    ("warm_epochs", "100", "s_step_epochs_warm", 100, "; warm epochs 100", 0,
     "warm_epochs must be an integer >= 1, got 0"),
    ("hidden", "32:32", "hidden", (32, 32), "; hidden 32:32", (0, 32),
     "hidden must be one or more positive integer widths, got (0, 32)"),
    ("s_step_lr", "0.01", "s_step_lr", 0.01, "; S-step lr 0.01", -1.0, "s_step_lr must be finite and positive"),
])
def test_a_runs_s_step_settings_are_its_own(setting: str, text: str, field: str, value: object, cell: str,
                                            bad: object, message: str) -> None:
    """`--set <run>.<setting>` reaches that run's policy alone (the others keep the policy
    config's default); a run's table cell names the setting only where it is not the default; a
    bad value is refused, naming the field."""
    from reproduce.gps_peg import GPSPegConfig, RunTuning, policy_setup
    from reproduce.settings import apply_settings

    cfg = apply_settings(GPSPegConfig(), {f"scratch_mdgps.{setting}": text})
    runs = [(s, v) for s in ("scratch", "straight-plan", "over-plan") for v in ("mdgps", "trajectory_kl")]
    got = {r: getattr(policy_setup(cfg, *r), field) for r in runs}
    default = {r: getattr(policy_setup(GPSPegConfig(), *r), field) for r in runs}
    assert value not in default.values()
    assert got == {r: (value if r == ("scratch", "mdgps") else default[r]) for r in runs}
    assert policy_setup(cfg, "scratch", "mdgps").s_step_weight_decay == GPSPegConfig().scratch_mdgps.weight_decay
    assert cell in cfg.scratch_mdgps.text()
    assert cell not in GPSPegConfig().scratch_mdgps.text()
    with pytest.raises(ValueError, match=re.escape(message)):
        RunTuning(**{setting: bad})


def test_the_scratch_runs_take_their_chosen_s_step_lr() -> None:
    """Both scratch runs' S-steps take the step chosen on their validation holes, a third of the
    policy config's; the four runs from a plan, not tuned on it, keep the policy config's."""
    from policysearch.gps.fitted import PegPolicyConfig
    from reproduce.gps_peg import SCRATCH_S_STEP_LR, GPSPegConfig, policy_setup

    assert (SCRATCH_S_STEP_LR, PegPolicyConfig.s_step_lr) == (1e-3, 3e-3)
    runs = [(s, v) for s in ("scratch", "straight-plan", "over-plan") for v in ("mdgps", "trajectory_kl")]
    got = {r: policy_setup(GPSPegConfig(), *r).s_step_lr for r in runs}
    assert got == {r: (SCRATCH_S_STEP_LR if r[0] == "scratch" else 3e-3) for r in runs}


def test_fewer_steps_never_turns_a_budget_into_a_ratio() -> None:
    from reproduce.gps_peg import fewer_steps

    inf = float("inf")
    assert fewer_steps(1000, [{"steps_to_threshold": 10_000, "steps": 50_000}])
    assert not fewer_steps(1000, [{"steps_to_threshold": 9_999, "steps": 50_000}])
    assert fewer_steps(1000, [{"steps_to_threshold": inf, "steps": 10_000}])  # not reached within >= 10 S
    assert not fewer_steps(1000, [{"steps_to_threshold": inf, "steps": 9_000}])  # budget too small to tell
    assert not fewer_steps(inf, [{"steps_to_threshold": inf, "steps": 10**9}])  # MDGPS did not reach it
    assert not fewer_steps(1000, [{"steps_to_threshold": 20_000, "steps": 50_000},
                                  {"steps_to_threshold": 5_000, "steps": 50_000}])


def test_gps_peg_baselines_run_and_are_tested_on_the_test_holes(tmp_path: Path, monkeypatch) -> None:
    """The SAC and PPO rows' mechanics on tiny budgets (not their results): they train on the
    peg env, their curves are read on the test holes, steps are SB3's timesteps, and the
    10x claim is recorded as a boolean. Each GPS run and baseline is kept in the seed's rows/ with
    the settings it reads: run again with the GPS run's std changed, the seed computes only that
    run, and its metrics equal those of the same settings run afresh."""
    import reproduce.gps_peg as gp

    args = ["reproduce", "gps-peg", "--quick", *SMALL, "--set", "iterations=1", "--set", "starts=over-plan", "--set",
            "variants=mdgps", "--set", "test_starts=1", "--set", "baselines=true", "--set", "sac_steps=296", "--set",
            "ppo_steps=600", "--set", "eval_every=200", "--set", "imitation=false"]
    computed: list[str] = []
    for name in ("_one", "_sb3"):
        original = getattr(gp, name)

        def spy(*a, original=original, name=name, **kw):
            computed.append(a[0] if name == "_sb3" else a[5])  # the baseline, or the GPS run's start
            return original(*a, **kw)

        monkeypatch.setattr(gp, name, spy)

    def run(out: Path, *more: str) -> dict:
        res = CliRunner().invoke(app, [*args, *more, "--out", str(out)])
        assert res.exception is None or isinstance(res.exception, SystemExit), res.output
        return json.loads((out / "results.json").read_text())["metrics"]

    m = run(tmp_path / "a")
    assert m["sac_steps"] == 296 and m["ppo_steps"] == 1024  # whole rollouts: SAC 8 steps, PPO n_steps = 512
    assert [p[0] for p in m["sac_test_curve"]] == [200, 296]
    assert 0.0 <= m["sac_test_success"] <= 1.0 and 0.0 <= m["ppo_test_success"] <= 1.0
    assert isinstance(m["over_plan_mdgps_10x_fewer_steps_than_model_free"], bool)
    assert computed == ["over-plan", "sac", "ppo"]
    assert sorted(p.name for p in (tmp_path / "a" / "rows").iterdir()) == [
        "over_plan_mdgps.row.json", "ppo.row.json", "sac.row.json"]
    other = ("--set", "over_plan_mdgps.std=0.05")
    again = run(tmp_path / "a", *other)
    assert computed == ["over-plan", "sac", "ppo", "over-plan"]  # the baselines do not read the GPS run's std
    assert again == run(tmp_path / "b", *other) and again["over_plan_mdgps_steps"] == m["over_plan_mdgps_steps"]
    assert computed[4:] == ["over-plan", "sac", "ppo"]


def test_each_row_reads_its_own_settings_and_the_shared_ones() -> None:
    from reproduce.gps_peg import GPSPegConfig, row_reads
    from reproduce.settings import resolved_settings

    config = resolved_settings(GPSPegConfig, {})
    assert config is not None
    gps, sac = row_reads(config, "scratch_mdgps"), row_reads(config, "sac")
    shared = {"cost.w_u", "cost.axis_weights", "horizon", "train_holes", "val_holes", "train_inset", "test_starts"}
    assert shared <= set(gps) and shared <= set(sac)
    assert {"gps.kl_step", "iterations", "s_step_renormalize", "scratch_mdgps.std"} <= set(gps)
    assert not {"sac_steps", "eval_every", "baselines", "bc_lr", "starts", "variants", "scratch_trajectory_kl.std",
                "over_plan_mdgps.std"} & set(gps)
    assert {"sac_steps", "eval_every"} <= set(sac)
    assert not {"ppo_steps", "gps.kl_step", "iterations", "scratch_mdgps.std", "dagger_lr"} & set(sac)
    imitation = row_reads(config, "imitation_straight_plan")
    assert shared | {"bc_lr", "imitators", "reinforce_iterations", "iterations", "gps.samples_per_condition"} <= set(
        imitation)
    assert not {"scratch_mdgps.std", "straight_plan_mdgps.std", "sac_steps", "baselines", "starts"} & set(imitation)
    with pytest.raises(ValueError, match="no gps-peg row 'bc'"):
        row_reads(config, "bc")


def test_psuite_peg_gps_prints_one_row_per_iteration() -> None:
    res = CliRunner().invoke(app, ["peg-gps", "--start", "over-plan", "--iterations", "2", "--starts", "2"])
    assert res.exit_code == 0, res.output
    rows = [line for line in res.output.splitlines() if line.startswith("iteration")]
    assert len(rows) == 2 and "steps     300" in rows[0] and "success 1.00" in rows[0]
    assert rows[0].endswith("ends: in 1.00  (at the bottom earlier, not at the end: 0.00)")  # every sample in
    assert "holes (cm from the region's centre): 4: +0, +0" in res.output  # the grid's centre by default
    # the plan against MuJoCo, as planned and with the last 2 steps at step 57's gains: both in from 2 starts
    assert "their last 2 steps at step 57's gains" in res.output
    assert res.output.count("fitted model") == 2 and res.output.count("MuJoCo (mean of 2)") == 2
    assert res.output.count("in 2") == 2
    res = CliRunner().invoke(app, ["peg-gps", "--start", "sideways"])
    assert res.exit_code != 0 and "start must be one of" in str(res.exception)
    res = CliRunner().invoke(app, ["peg-gps", "--hole", "9"])
    assert res.exit_code != 0 and "--hole must be a training hole's index, 0 to 8" in str(res.exception)
