"""The benchmarks' baselines work here, not just import: crocoddyl solves a reaching problem,
stable-baselines3 takes a PPO step. They live in the bench environment (`make bench`); in the
default environment these tests skip with that reason."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest


def _bench_module(name: str):
    path = Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_crocoddyl_solves_the_benchmark_reach() -> None:
    pytest.importorskip("crocoddyl", reason="crocoddyl is a bench baseline: `make bench` installs it in .venv-bench")
    bench = _bench_module("bench_crocoddyl")
    from trajopt.dynamics import arm_model
    from trajopt.initial import reaching_guess

    am = arm_model("panda")
    rng = np.random.default_rng(0)
    q0, target = am.robot.sample_initial_q(rng, 1)[0], am.robot.sample_targets(rng, 1)[0]
    x0 = np.concatenate([q0, np.zeros(am.nq)])
    xs, us, _, _, converged = bench.solve_crocoddyl(am, x0, target, *reaching_guess(am, x0, target, bench.T))
    assert converged
    ee = np.asarray(am.functions.ee_position(xs[-1, : am.nq])).ravel()
    assert np.linalg.norm(ee - target) < am.robot.spec.success_distance
    assert np.all(np.abs(us) <= am.robot.spec.tau_max + 1e-6)


@pytest.mark.parametrize("name", ["planar2", "panda"])
def test_crocoddyl_twin_has_crocoddyls_dynamics(name: str) -> None:
    """The benchmark's premise: our solvers and crocoddyl solve the same discrete problem."""
    pytest.importorskip("crocoddyl", reason="crocoddyl is a bench baseline: `make bench` installs it in .venv-bench")
    from trajopt.dynamics import arm_model

    bench = _bench_module("bench_crocoddyl")
    assert bench.dynamics_mismatch(arm_model(name)) < 1e-9


def test_stable_baselines3_ppo_runs() -> None:
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is a bench baseline: `make bench` installs it")
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64


@pytest.mark.parametrize("algo", ["DQN", "DDPG", "TD3"])
def test_off_policy_bench_runs_both_sides_with_the_zoo_settings(algo: str) -> None:
    """Both sides of bench_offpolicy learn with the task's rl-zoo3 settings (a short budget here);
    a threshold no policy reaches leaves both at "not reached" (inf), not at the budget."""
    pytest.importorskip("stable_baselines3", reason="stable-baselines3 is a bench baseline: `make bench` installs it")
    from dataclasses import replace

    bench = _bench_module("bench_offpolicy")
    task = bench.CARTPOLE if algo == "DQN" else bench.PENDULUM
    task = replace(task, budget=400, eval_every=200, threshold=1e9,
                   zoo={**task.zoo, "learning_starts": 100, "buffer_size": 1000, "net_arch": [16, 16]})
    for side in (bench.ours, bench.sb3):
        assert side(algo, task, 0) == (np.inf, np.inf)
    reachable = replace(task, threshold=-1e9)  # any policy reaches it at the first evaluation
    for side in (bench.ours, bench.sb3):
        steps, wall = side(algo, reachable, 0)
        assert steps == 200 and 0 < wall < 600
    # and two at a time in spawned processes, each job's result in the jobs' order
    jobs = [("ours", algo, task, 0), ("sb3", algo, reachable, 0), ("ours", algo, reachable, 1)]
    assert [r[0] for r in bench.run_jobs(jobs, workers=2)] == [np.inf, 200, 200]
