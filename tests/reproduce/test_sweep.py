"""`psuite sweep`: seeds and grids parsed, runs on Ray resumed seed by seed, failures kept apart,
and summaries whose statistics are those of the per-seed results files."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reproduce.heldout import metric_role
from reproduce.settings import ADDED_LATER
from reproduce.statistics import improvement_probability, interval_estimates, iqm, probability_of_improvement
from reproduce.sweep import (
    SweepSpec,
    config_label,
    configurations,
    lost_task,
    parse_grid,
    parse_seeds,
    run_sweep,
    selection,
    summarize,
)


def test_seed_and_grid_syntax() -> None:
    assert parse_seeds("0-3") == (0, 1, 2, 3) and parse_seeds("5,2,2,7-8") == (5, 2, 7, 8)
    for bad in ("", "a-b", "3-1", "-2"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    grid = parse_grid(["b=1,2", "a=x"])
    assert configurations(grid) == [{"a": "x", "b": "1"}, {"a": "x", "b": "2"}] and configurations({}) == [{}]
    assert config_label({"gps.kl_step": "0.1", "a": "x"}) == "a=x,gps.kl_step=0.1" and config_label({}) == "default"
    with pytest.raises(ValueError, match="key=value"):
        parse_grid(["novalue"])


def test_intervals_against_direct_computations() -> None:
    x = np.arange(12.0)
    s = interval_estimates([*x.tolist(), None, float("nan")])
    assert (s["n"], s["missing"]) == (12, 2) and s["mean"] == pytest.approx(5.5)
    assert s["iqm"] == pytest.approx(np.mean(x[3:9]))  # the middle half of 12 sorted values
    assert s["ci_low"] <= s["iqm"] <= s["ci_high"] and s["mean_ci_low"] <= s["mean"] <= s["mean_ci_high"]
    assert interval_estimates([2.0, 2.0, 2.0])["ci_low"] == interval_estimates([2.0, 2.0, 2.0])["ci_high"] == 2.0
    poi = probability_of_improvement([1, 2, 3], [0, 0, 0])
    assert poi["p"] == 1.0 and poi["ci_low"] == 1.0
    assert probability_of_improvement([1.0, 2.0], [1.0, 2.0])["p"] == pytest.approx(0.5)  # ties count half
    # a threshold never reached is +inf steps, as results.json writes it ("inf"), and loses to any count;
    # both never reaching it is a tie; a missing score drops its seed from both sides
    never = probability_of_improvement(["inf", "inf", "inf", None], [30.0, 40.0, "inf", 50.0])
    assert never["n"] == 3 and never["p"] == pytest.approx((1 + 1 + 0.5) / 3)
    assert probability_of_improvement(["nan", "x"], [1.0, 2.0])["n"] == 0


def test_iqm_and_improvement_probability_are_rliables() -> None:
    """The summary's own IQM and probability of improvement (rliable's, without scipy's per-call
    overhead) equal rliable's on shapes whose quarter cuts round differently, and on ties."""
    from rliable import metrics

    rng = np.random.default_rng(5)
    for shape in [(1, 1), (2, 1), (3, 1), (5, 1), (7, 3), (10, 1), (21, 2)]:
        for scores in (rng.normal(size=shape), rng.integers(0, 3, size=shape).astype(float)):
            assert iqm(scores) == pytest.approx(float(metrics.aggregate_iqm(scores)), rel=1e-14, abs=1e-15)
    # and its probability of improvement rliable's, ties, identical samples and infinities included
    for x, y in [(rng.normal(size=(6, 2)), rng.normal(size=(4, 2))), (np.ones((3, 1)), np.ones((3, 1))),
                 (rng.integers(0, 3, size=(7, 1)).astype(float), rng.integers(0, 3, size=(5, 1)).astype(float)),
                 (np.array([[np.inf], [3.0], [np.inf]]), np.array([[np.inf], [1.0], [5.0]]))]:
        assert improvement_probability(x, y) == pytest.approx(float(metrics.probability_of_improvement(x, y)),
                                                               rel=1e-14)


def test_intervals_are_reproducible_whatever_the_global_generator() -> None:
    """rliable resamples with numpy's global generator: the seeded bootstrap fixes it and restores it."""
    x, y = np.random.default_rng(0).normal(size=7), np.random.default_rng(1).normal(size=7)
    first = (interval_estimates(x, reps=500), probability_of_improvement(x, y, reps=500))
    np.random.seed(123)  # noqa: NPY002  (the legacy global generator is the one rliable uses)
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    second = (interval_estimates(x, reps=500), probability_of_improvement(x, y, reps=500))
    assert first == second
    np.testing.assert_array_equal(np.random.get_state()[1], before)  # noqa: NPY002  (the caller's, untouched)
    assert interval_estimates(x, reps=500, seed=1)["ci_low"] != first[0]["ci_low"]  # the seed matters


def test_a_sweep_resumes_and_summarises_its_seeds(tmp_path: Path) -> None:
    """Seeds 0-1, then 0-2 in the same directory: the second run computes seed 2 only; the
    summary's means are the means of the per-seed results, each interval contains its statistic,
    and a configuration that fails is reported with its traceback without stopping the others."""
    small = {"return_episodes": "300", "gradient_rollouts": "2000"}
    spec = SweepSpec("lqr-exact", (0, 1), True, tmp_path, grid={"sigma": ("0.5", "-1")} | {k: (v,) for k, v in
                                                                                          small.items()})
    first = run_sweep(spec)
    assert sorted((r["seed"], r["ok"]) for r in first.ran) == [(0, False), (0, True), (1, False), (1, True)]
    good = config_label({"sigma": "0.5", **small})
    again = run_sweep(SweepSpec("lqr-exact", (0, 1, 2), True, tmp_path, grid=spec.grid))
    assert sorted((r["seed"], r["settings"]["sigma"]) for r in again.ran) == [(0, "-1"), (1, "-1"), (2, "-1"),
                                                                              (2, "0.5")]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["engine"] == "ray" and summary["seeds"] == [0, 1, 2] and summary["address"] is None
    assert {(f["config"], f["seed"]) for f in summary["failures"]} == {(config_label({"sigma": "-1", **small}), k)
                                                                        for k in range(3)}
    assert "sigma must be positive" in (tmp_path / config_label({"sigma": "-1", **small}) / "seed-0" /
                                        "error.txt").read_text()
    assert summary["passed"] is False  # a failed seed is a failed sweep
    rows = [c for c in summary["checks"] if c["config"] == good]
    assert rows and all(c["n"] == 3 for c in rows)
    for c in rows:
        values = [json.loads((tmp_path / good / f"seed-{k}" / "results.json").read_text())["metrics"][c["metric"]]
                  for k in range(3)]
        assert c["mean"] == pytest.approx(np.mean(values), rel=1e-12)
        assert c["ci_low"] <= c["iqm"] <= c["ci_high"]
    walls = [json.loads((tmp_path / good / f"seed-{k}" / "results.json").read_text())["wall_time"] for k in range(3)]
    cost = summary["compute"]
    assert cost["per_config"] == {good: {"n": 3, "min": min(walls), "max": max(walls), "total": sum(walls)}}
    assert cost["seed_wall_total"] == sum(walls)  # the failed configuration's seeds left no results file
    r = json.loads((tmp_path / good / "seed-2" / "results.json").read_text())
    assert r["settings"] == {"sigma": "0.5", **small} and r["environment"]["torch_threads"] == 1
    assert r["command"].startswith("psuite reproduce lqr-exact --quick --seed 2")
    assert r["config"] == {"sigma": "0.5", **small}  # every setting the run used (lqr-exact has these three)
    # A file made under another default (as if the code's default sigma had since changed), and one
    # that does not record its settings (an older file): both run again, the third seed does not.
    for k, edit in ((0, lambda c: {**c, "config": {**c["config"], "sigma": "0.7"}}),
                    (1, lambda c: {key: v for key, v in c.items() if key != "config"})):
        p = tmp_path / good / f"seed-{k}" / "results.json"
        p.write_text(json.dumps(edit(json.loads(p.read_text()))))
    third = run_sweep(SweepSpec("lqr-exact", (0, 1, 2), True, tmp_path, grid=spec.grid))
    assert sorted(r["seed"] for r in third.ran if r["settings"]["sigma"] == "0.5") == [0, 1]
    # a task that returned nothing (its worker, or Ray, died under it) is listed as failed as well
    lost = lost_task(tmp_path / good / "seed-3", 3, {"sigma": "0.5", **small}, RuntimeError("raylet died"))
    assert lost["ok"] is False and lost["error"] == "RuntimeError: raylet died"
    after = summarize(SweepSpec("lqr-exact", (0, 1, 2, 3), True, tmp_path, grid=spec.grid), configurations(spec.grid))
    assert {"config": good, "seed": 3, "error": "RuntimeError: raylet died"} in after["failures"]
    assert after["passed"] is False


def test_a_seed_complete_beside_under_other_settings_that_make_the_same_run_is_copied(tmp_path: Path) -> None:
    """A sweep whose configuration resolves to a run complete in another configuration's
    directory of the same --out (here sigma pinned at its default) copies that seed whole and runs
    nothing; a configuration that resolves otherwise finds nothing to copy."""
    from reproduce import REGISTRY
    from reproduce.settings import resolved_settings
    from reproduce.sweep import same_run_beside

    small = {"return_episodes": "300", "gradient_rollouts": "2000"}
    pinned = {"sigma": "0.5", **small}
    first = run_sweep(SweepSpec("lqr-exact", (0,), True, tmp_path, grid={k: (v,) for k, v in pinned.items()}))
    assert [r["ok"] for r in first.ran] == [True]
    at_default = SweepSpec("lqr-exact", (0,), True, tmp_path, grid={k: (v,) for k, v in small.items()})
    again = run_sweep(at_default)
    assert again.ran == [] and again.reused == [(config_label(small), 0, config_label(pinned))]
    copied, source = (tmp_path / config_label(c) / "seed-0" for c in (small, pinned))
    assert sorted(p.name for p in copied.iterdir()) == sorted(p.name for p in source.iterdir())
    assert (copied / "results.json").read_bytes() == (source / "results.json").read_bytes()
    assert again.summary["this_run"]["reused"] == 1 and again.summary["checks"]
    other = {"sigma": "0.7", **small}
    expected = resolved_settings(REGISTRY["lqr-exact"].settings_type(), other)
    assert same_run_beside(at_default, other, 0, expected) is None


def test_a_sweep_joins_a_running_ray_by_its_address(tmp_path: Path) -> None:
    """With an address the sweep runs as a job of that Ray (here a head on this machine, as
    `--address` joins a cluster), records the address, leaves the cluster running, and its seed's
    results equal the same seed's on an embedded Ray."""
    import logging
    import os

    import ray

    from reproduce.sweep import local_head

    grid = {"return_episodes": ("300",), "gradient_rollouts": ("2000",)}
    with local_head(2) as address:
        joined = run_sweep(SweepSpec("lqr-exact", (0,), True, tmp_path / "joined", grid=grid, address=address))
        assert not ray.is_initialized()  # the sweep disconnected; the head runs on
        ray.init(address=address, logging_level=logging.ERROR, log_to_driver=False)
        try:
            jobs = ray._private.state.jobs()
        finally:
            ray.shutdown()
    assert any(j["DriverPid"] == os.getpid() and j["IsDead"] for j in jobs)  # the sweep's job, on the head
    assert joined.summary["address"] == address and joined.summary["passed"] is True
    embedded = run_sweep(SweepSpec("lqr-exact", (0,), True, tmp_path / "embedded", grid=grid))
    label = config_label({k: v[0] for k, v in grid.items()})
    a, b = (json.loads((tmp_path / d / label / "seed-0" / "results.json").read_text())["metrics"]
            for d in ("joined", "embedded"))
    assert embedded.summary["address"] is None and a == b


def test_a_sweeps_least_wall_time_is_its_longest_seed_or_its_total_over_the_parallel_tasks() -> None:
    from reproduce.sweep import compute, describe_compute

    walls = {"a": [3.0, 1.0], "b": [2.0]}
    assert compute(walls, cpus=2)["least_sweep_wall"] == 3.0  # 6 s over 2 tasks; the longest seed also 3 s
    assert compute(walls, cpus=4)["least_sweep_wall"] == 3.0  # the longest seed bounds it
    assert compute(walls, cpus=1)["least_sweep_wall"] == 6.0
    assert compute(walls, cpus_per_task=2, cpus=3)["parallel_tasks"] == 1
    assert compute({"a": [3.0, 1.0], "b": [2.0, 2.0]}, cpus=2)["least_sweep_wall"] == 4.0
    assert compute(walls, cpus=2)["per_config"]["a"] == {"n": 2, "min": 1.0, "max": 3.0, "total": 4.0}
    assert compute({"a": []})["seed_wall_total"] == 0.0 and compute({"a": []})["per_config"] == {}
    # the one line the CLI and the Results page print
    assert describe_compute(compute({"a": [100.0, 6000.0]}, cpus=2)) == (
        "each seed 2 min to 1.7 h (its run's wall time), 1.7 h in all; on 2 parallel task(s) the sweep takes at "
        "least 1.7 h")
    assert describe_compute(compute({"a": []})) == ""


def test_a_tuning_sweep_selects_on_validation_and_refuses_the_test_set(tmp_path: Path) -> None:
    """`--select` picks the configuration with the highest IQM of a validation metric, as the
    per-seed results files give it; a test metric is refused before any work."""
    from reproduce.heldout import TestSetInTuning

    grid = {"robots": ("planar2",), "planar2.methods": ("bc",), "planar2.n_conditions": ("4",),
            "planar2.n_validation": ("10",), "planar2.n_test": ("10",), "planar2.workers": ("1",),
            "planar2.bc_lr": ("0.0003", "0.003")}
    with pytest.raises(TestSetInTuning, match="only reported"):
        run_sweep(SweepSpec("gps-arm", (0,), True, tmp_path / "refused", grid=grid, select="planar2_bc_test_success"))
    assert not (tmp_path / "refused").exists()
    run = run_sweep(SweepSpec("gps-arm", (0, 1), True, tmp_path, grid=grid, select="planar2_bc_val_success"))
    sel = run.summary["selection"]
    iqm = {}
    for cfg in configurations(grid):
        values = [json.loads((tmp_path / config_label(cfg) / f"seed-{s}" / "results.json").read_text())
                  for s in (0, 1)]
        assert all(v["metric_roles"]["planar2_bc_val_success"] == "validation" for v in values)
        iqm[config_label(cfg)] = interval_estimates([v["metrics"]["planar2_bc_val_success"] for v in values])["iqm"]
    assert sel["by_config"] == {k: {**{s: v for s, v in sel["by_config"][k].items()}, "iqm": iqm[k]} for k in iqm}
    assert sel["best"] == max(iqm, key=iqm.__getitem__) and sel["settings"]["planar2.bc_lr"] in ("0.0003", "0.003")
    # the tuner sees no test number: the summary leaves them out and names them; the seeds keep them
    shown = {c["metric"] for c in run.summary["checks"]} | {m for c in run.summary["comparisons"]
                                                            for m in (c["better"], c["worse"])}
    assert "planar2_mdgps_sim_steps" in shown and not [m for m in shown if metric_role(m) == "test"]
    assert "planar2_bc_test_success" in run.summary["withheld"] and run.summary["figures"] == []
    assert all(metric_role(m) == "test" for m in run.summary["withheld"])
    assert "planar2_bc_test_success" in values[0]["metrics"]
    # a grid point short of a seed (its run failed, or Ray died under it) is no choice lost: none is made
    gone = configurations(grid)[1]
    (tmp_path / config_label(gone) / "seed-1" / "results.json").unlink()
    short = selection(SweepSpec("gps-arm", (0, 1), True, tmp_path, grid=grid, select="planar2_bc_val_success"),
                      configurations(grid))
    assert short["best"] is None and short["settings"] is None and short["incomplete"] == {config_label(gone): 1}
    assert sel["incomplete"] == {}


def test_sweep_demo_is_the_demo_pipeline_over_seeds(tmp_path: Path) -> None:
    """`psuite sweep demo` runs gps-arm with exactly `psuite demo`'s pipeline (planar2, its methods)."""
    from reproduce.gps_arm import DEMO_SETTINGS, GpsArmConfig, PipelineConfig
    from reproduce.settings import apply_settings

    assert apply_settings(GpsArmConfig(), DEMO_SETTINGS).pipelines() == [PipelineConfig(robot="planar2")]
    res = subprocess.run([sys.executable, "-m", "reproduce.cli", "sweep", "demo", "--set", "planar2.no_such=1",
                          "--out", str(tmp_path / "s")], capture_output=True, text=True)
    assert res.returncode == 2 and "unknown setting(s) ['planar2.no_such'] for gps-arm" in res.stderr, res.stderr


def test_the_sweep_command_prints_what_its_seeds_cost(tmp_path: Path) -> None:
    """`psuite sweep` prints the summary's compute line after its table, from the seeds' own walls."""
    from typer.testing import CliRunner

    from reproduce.cli import app

    res = CliRunner().invoke(app, ["sweep", "lqr-exact", "--quick", "--seeds", "0", "--set", "return_episodes=300",
                                   "--set", "gradient_rollouts=2000", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    wall = json.loads(next(tmp_path.glob("*/seed-0/results.json")).read_text())["wall_time"]
    line = next(x for x in res.output.splitlines() if x.startswith("compute:"))
    assert line.startswith(f"compute: each seed {wall:.0f} s to {wall:.0f} s (its run's wall time), {wall:.0f} s in "
                           "all; on ")


def test_a_runs_settings_are_recorded_with_every_default() -> None:
    """What a results file records as its config: the default instance with the settings
    applied, every key (nested ones dotted), as `--set` text; None without settings."""
    from reproduce.gps_peg import GPSPegConfig
    from reproduce.settings import resolved_settings, setting_keys

    got = resolved_settings(GPSPegConfig, {"scratch_mdgps.std": "0.05", "variants": "()"})
    assert got is not None and set(got) == set(setting_keys(GPSPegConfig))
    assert got["scratch_mdgps.std"] == "0.05" and got["variants"] == "()"
    assert (got["train_holes"], got["val_holes"], got["scratch_mdgps.axis_weights"], got["baselines"]) == (
        "9", "16", "2:2:1", "none")
    assert resolved_settings(None, {}) is None


def test_a_results_file_from_before_a_setting_was_added_matches_only_at_its_earlier_value(tmp_path: Path) -> None:
    """A setting marked `ADDED_LATER` may be absent from an older results file's config: that file
    is complete for a run at the value the runs before it used, not for one that sets another
    (whatever today's default); a missing key not so marked makes the file match nothing."""
    from reproduce.gps_peg import GPSPegConfig
    from reproduce.settings import added_later_keys, recorded_config, resolved_settings
    from reproduce.sweep import complete_results

    later = added_later_keys(GPSPegConfig)
    assert "gps.accept" in later and "scratch_mdgps.accept" in later and "scratch_mdgps.std" not in later
    assert {v for k, v in later.items() if k.endswith(".accept")} == {"false"}  # runs before it took every step
    assert {v for k, v in later.items() if k.endswith(".weight_decay")} == {"0.0"}  # and had no S-step decay
    others = {"gps.final_hold": "0", "s_step_renormalize": "false", "horizon": "none"}
    assert {k: later[k] for k in others} == others  # held no gains, the first fit's normaliser, 60 steps
    assert {v for k, v in later.items() if k.endswith(".warm_epochs")} == {"30"}  # the policy config's epochs,
    assert {v for k, v in later.items() if k.endswith(".hidden")} == {"64:64"}  # widths
    assert {v for k, v in later.items() if k.endswith(".s_step_lr")} == {"0.003"}  # and S-step
    per_run = (".accept", ".weight_decay", ".warm_epochs", ".hidden", ".s_step_lr")
    assert all(k.endswith(per_run) for k in later if k not in others)
    for field_name in per_run[1:]:  # each GPS run's
        assert sum(k.endswith(field_name) for k in later) == 6
    settings = {"baselines": "false", "scratch_mdgps.accept": "false"}
    expected = resolved_settings(GPSPegConfig, {**settings, **later})
    assert expected is not None
    old = {k: v for k, v in expected.items() if k not in later}
    assert recorded_config(GPSPegConfig, old) == expected
    path = tmp_path / "results.json"

    def write(config: dict[str, str]) -> None:
        path.write_text(json.dumps({"name": "gps-peg", "seed": 3, "quick": False, "settings": settings,
                                    "passed": False, "metrics": {}, "config": config}))

    write(old)
    assert complete_results(path, "gps-peg", 3, False, settings, expected) is not None
    # made without the setting, so at its earlier value: not what a run that turns it on uses
    on = resolved_settings(GPSPegConfig, {**settings, **later, "scratch_mdgps.accept": "true"})
    assert complete_results(path, "gps-peg", 3, False, settings, on) is None
    write({k: v for k, v in old.items() if k != "train_holes"})
    assert complete_results(path, "gps-peg", 3, False, settings, expected) is None


def test_a_setting_of_a_gps_run_the_sweep_does_not_make_leaves_its_results_complete(tmp_path: Path) -> None:
    """A results file of a run that makes only MDGPS from scratch stays complete when a default of
    a run it does not make differs from the file's (the earlier GPS's S-step, another start's
    std), and stops being complete when one of its own run or a shared one differs; a full run
    reads every run's settings."""
    from reproduce.gps_peg import GPSPegConfig
    from reproduce.settings import resolved_settings
    from reproduce.sweep import complete_results

    path = tmp_path / "results.json"

    def complete(settings: dict[str, str], **changed: str) -> bool:
        config = resolved_settings(GPSPegConfig, settings)
        assert config is not None and set(changed) <= set(config)
        path.write_text(json.dumps({"name": "gps-peg", "seed": 0, "quick": False, "settings": settings,
                                    "passed": True, "metrics": {}, "config": {**config, **changed}}))
        return complete_results(path, "gps-peg", 0, False, settings, config) is not None

    scratch = {"starts": "scratch", "variants": "mdgps"}
    assert complete(scratch)
    assert complete(scratch, **{"scratch_trajectory_kl.s_step_lr": "0.003", "over_plan_mdgps.std": "0.5"})
    assert not complete(scratch, **{"scratch_mdgps.s_step_lr": "0.003"})
    assert not complete(scratch, **{"gps.kl_step": "2.0"})
    assert not complete({}, **{"scratch_trajectory_kl.s_step_lr": "0.003"})
    assert not complete({"starts": "scratch"}, **{"scratch_trajectory_kl.s_step_lr": "0.003"})


def test_a_results_file_launched_with_other_settings_that_make_the_same_run_is_complete(tmp_path: Path) -> None:
    """Completeness is the run, not its `--set`: a file launched pinning a setting at its default
    (as a tuning command pins the value an earlier default had) is a complete file of the run at
    the defaults and of another grid's point at that value, and not of a point at another value."""
    from reproduce.gps_peg import GPSPegConfig
    from reproduce.settings import resolved_settings
    from reproduce.sweep import complete_results

    scratch = {"starts": "scratch", "variants": "mdgps"}
    pinned = {**scratch, "scratch_mdgps.s_step_lr": "0.001"}
    config = resolved_settings(GPSPegConfig, pinned)
    assert config == resolved_settings(GPSPegConfig, scratch)
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"name": "gps-peg", "seed": 0, "quick": False, "settings": pinned,
                                "passed": True, "metrics": {}, "config": config}))
    for settings, same in ((scratch, True), ({**scratch, "scratch_mdgps.warm_epochs": "30"}, True),
                           ({**scratch, "scratch_mdgps.warm_epochs": "100"}, False)):
        expected = resolved_settings(GPSPegConfig, settings)
        assert (complete_results(path, "gps-peg", 0, False, settings, expected) is not None) == same, settings
    assert complete_results(path, "gps-peg", 1, False, scratch, config) is None  # another seed's file


def test_a_setting_of_a_robot_the_sweep_does_not_run_leaves_its_results_complete(tmp_path: Path) -> None:
    """gps-arm the same way: a planar2-only run's file stays complete when a Panda default differs."""
    from reproduce.gps_arm import GpsArmConfig
    from reproduce.settings import resolved_settings
    from reproduce.sweep import complete_results

    path = tmp_path / "results.json"
    for settings, key, kept in (({"robots": "planar2"}, "panda.gps.kl_step", True),
                                ({"robots": "planar2"}, "planar2.gps.kl_step", False),
                                ({}, "panda.gps.kl_step", False)):
        config = resolved_settings(GpsArmConfig, settings)
        assert config is not None and key in config
        path.write_text(json.dumps({"name": "gps-arm", "seed": 0, "quick": False, "settings": settings,
                                    "passed": True, "metrics": {}, "config": {**config, key: "9.0"}}))
        assert (complete_results(path, "gps-arm", 0, False, settings, config) is not None) == kept, (settings, key)


@dataclasses.dataclass(frozen=True)
class _Inner:
    on: bool = dataclasses.field(default=True, metadata={ADDED_LATER: False})


@dataclasses.dataclass(frozen=True)
class _Later:
    n: int = 1
    inner: _Inner = dataclasses.field(default_factory=_Inner)


def test_an_added_setting_whose_default_changed_reads_older_files_at_its_earlier_value() -> None:
    """An older file lacking an `ADDED_LATER` key ran at the value the field records (here false),
    not at today's default (true): it matches a run that sets the earlier value, not one at the
    default."""
    from reproduce.settings import added_later_keys, recorded_config, resolved_settings

    assert dict(added_later_keys(_Later)) == {"inner.on": "false"}
    old = recorded_config(_Later, {"n": "1"})
    assert old == {"n": "1", "inner.on": "false"}
    assert old != resolved_settings(_Later, {})
    assert old == resolved_settings(_Later, {"inner.on": "false"})
    # a recorded value is never overwritten by the earlier one
    assert recorded_config(_Later, {"n": "1", "inner.on": "true"}) == resolved_settings(_Later, {})
