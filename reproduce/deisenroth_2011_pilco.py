"""deisenroth-2011-pilco: the cart-pole swing-up learned from scratch by PILCO in seconds of
interaction (Deisenroth & Rasmussen 2011, ICML), beside model-free baselines' steps to the same
success.

The system and PILCO's settings are the PILCO toolbox's cart-pole scenario (code read, see
`policysearch.envs.cartpole` and `policysearch.modelbased.pilco.PILCOConfig`), with the
paper's 2.5 s episodes (recalled), and one change: each trial's policy optimisation also runs
once from a fresh start and keeps the lower predicted cost (`policy_restarts` = 1; the toolbox
warm-starts only). It was chosen on tuning seeds 900-904 (7 trials each), on which it balanced
more seeds than the warm start alone; the test seeds (100 onwards) are only reported. The docs'
PILCO page shows the degenerate RBF network the warm start alone ends in on a test seed
(`--set policy_restarts=0`). planar2 runs with the toolbox's optimisation (`planar2_restarts`).

Per test seed: one episode of random forces, then PILCO trials of 2.5 s each until a trial
succeeds (the pole's tip within 0.1 m of upright over the trial's last 0.5 s) or 15 trials
(the toolbox's N; 7 in the quick run, 20 s with the random episode) have passed.
"Interaction" is every second on the real system, the random episode included. The final
policy is then tested on `test_episodes` fresh start states. Per seed the table also says how
many policy optimisations ended in a failed line search (L-BFGS-B's
ABNORMAL_TERMINATION_IN_LNSRCH) and how degenerate the final RBF network is (its closest two
centres in length-scales, its largest weight: `RBFPolicy.conditioning`); the docs' PILCO page
explains the failure these columns show.

Full run only, the baselines on `psuite/CartPoleSwingUp-v0` (the same system, observation
(x, dx, sin th, cos th, dth), reward -cost): stable-baselines3 SAC with rl-zoo3's Pendulum-v1
settings (the zoo's tuned swing-up task: learning rate 1e-3, else SB3's defaults) and the suite's
REINFORCE (GAE, Adam, `PGConfig` defaults, a 64x64 MLP Gaussian policy). Every `eval_every`
training steps each runs one deterministic episode from a fresh start (its steps counted);
steps to success = all steps simulated until the first such episode succeeds.

Full run only, planar2 reaching without demonstrations (`arm_reach_task`): PILCO from scratch on
each of the first `planar2_targets` test targets of gps-arm's planar2 run (seed 0), or of its
validation targets (`planar2_split`), one target per learner (the 2011 method learns one task,
not a target-conditioned policy), starts from the env's distribution, 2.5 s episodes in MuJoCo,
the saturating cost on the end effector's distance to the target (width `planar2_cost_width`,
0.1 m); interaction until the first trial that ends within the env's 2 cm, and the policy's
success from fresh starts. A report, not a check.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from policysearch.envs.cartpole import CartPole
from policysearch.modelbased.pilco import PILCOConfig, arm_reach_task, cartpole_task, train
from reproduce.framework import Outcome, RunContext, save_figure
from reproduce.statistics import TABLE_REPS, interval_estimates


@dataclass(frozen=True)
class PILCOReproConfig:
    runs: int | None = None
    """Test seeds (None: 3 quick, 5 full)."""
    max_trials: int | None = None
    """PILCO trials at most per seed (None: 15, the toolbox's N, in the full run; 7 quick, so that
    a quick seed either solves the task within 20 s of interaction or fails)."""
    policy_iters: int = 150
    """L-BFGS-B iterations per policy optimisation (the toolbox's 150 line searches)."""
    policy_restarts: int = 1
    """Policy optimisations per trial from fresh starts beside the warm start (`PILCOConfig`; the
    toolbox has none): 1, chosen on tuning seeds (module docstring)."""
    test_episodes: int = 20
    """Fresh episodes the final policy is tested on."""
    baselines: bool | None = None
    """Run SAC and REINFORCE (None: in the full run only)."""
    sac_steps: int = 30_000
    """SAC's budget of simulator steps (3,000 s of interaction)."""
    reinforce_steps: int = 200_000
    """REINFORCE's budget of simulator steps."""
    eval_every: int = 1_000
    """Training steps between the baselines' success checks."""
    planar2: bool | None = None
    """Also PILCO on planar2 reaching, one target at a time (None: in the full run only)."""
    planar2_targets: int = 3
    """How many of gps-arm's test targets (its seed-0 test set, in order) PILCO learns, each from scratch."""
    planar2_trials: int = 8
    """PILCO trials at most per target (2.5 s each)."""
    planar2_restarts: int = 0
    """`policy_restarts` on planar2: the toolbox's none (the cart-pole's was chosen on cart-pole
    tuning seeds)."""
    planar2_cost_width: float = 0.1
    """The saturating cost's width on planar2 [m] (`arm_reach_task`)."""
    planar2_split: str = "test"
    """Which of gps-arm's held-out sets the planar2 targets come from: "test" (metrics
    `planar2_pilco_test_...` and untagged) or "validation" (`planar2_pilco_val_...`, their own
    random streams), on which a planar2 setting is chosen."""

    def __post_init__(self) -> None:
        if self.runs is not None and self.runs < 1:
            raise ValueError(f"runs must be >= 1, got {self.runs}")
        for name in ("max_trials", "policy_iters", "test_episodes", "sac_steps", "reinforce_steps", "eval_every",
                     "planar2_targets", "planar2_trials"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.planar2_cost_width > 0:
            raise ValueError(f"planar2_cost_width must be > 0, got {self.planar2_cost_width}")
        if self.planar2_split not in ("test", "validation"):
            raise ValueError(f"planar2_split must be 'test' or 'validation', got {self.planar2_split!r}")


SETTINGS = PILCOReproConfig


def _pilco_seed(cfg: PILCOReproConfig, seed: int, max_trials: int, progress: Any) -> dict[str, Any]:
    task = cartpole_task()
    t0 = time.perf_counter()

    def cb(record: dict[str, Any], _res: Any) -> None:
        progress(f"trial {record['trial']}: cost {record['cost']:.1f}, predicted {record['J_predicted']:.1f}"
                 f"{', balanced' if record['success'] else ''}")

    res = train(task, PILCOConfig(max_trials=max_trials, policy_iters=cfg.policy_iters,
                                   policy_restarts=cfg.policy_restarts),
                rng=np.random.default_rng([seed, 0]), callback=cb)
    test_rng = np.random.default_rng([seed, 1])  # start states PILCO never saw
    ctrl = res.controller(task)
    tests = [task.run(ctrl, test_rng) for _ in range(cfg.test_episodes)]
    return {"seed": seed, "solved_at_s": res.solved_at, "trials": len(res.records),
            "costs": [r["cost"] for r in res.records], "predicted": [r["J_predicted"] for r in res.records],
            "test_success": float(np.mean([ep.success for ep in tests])),
            "test_cost": float(np.mean([ep.costs.sum() for ep in tests])),
            "line_search_failures": sum("ABNORMAL" in r["optimiser"]["message"] for r in res.records),
            "restarts_kept": sum(r["optimiser"]["chosen"] > 0 for r in res.records),
            "min_centre_distance": res.records[-1]["policy"]["min_centre_distance"],
            "max_abs_weight": res.records[-1]["policy"]["max_abs_weight"],
            "example": tests[0], "seconds": time.perf_counter() - t0}


def planar2_targets(n: int, split: str = "test") -> np.ndarray:
    """The first n targets of gps-arm's planar2 held-out draw at seed 0, from its test set or its
    validation set (`split`), (n, 3)."""
    from policysearch.arm.model import load_robot
    from reproduce.gps_arm import HELDOUT_SEED, PipelineConfig
    from reproduce.heldout import draw_reaching_sets

    cfg = PipelineConfig()
    val, test = draw_reaching_sets(load_robot("planar2"), np.random.default_rng([HELDOUT_SEED, 0]), cfg.n_validation,
                                   cfg.n_test)
    return {"test": test, "validation": val}[split].conditions.targets[:n]


def _planar2_target(cfg: PILCOReproConfig, seed: int, i: int, target: np.ndarray, progress: Any) -> dict[str, Any]:
    """PILCO from scratch on reaching one target (`arm_reach_task`), then its policy from fresh
    starts; test targets draw from streams (seed, 2, i) and (seed, 3, i), validation targets from
    (seed, 4, i) and (seed, 5, i)."""
    stream = 2 if cfg.planar2_split == "test" else 4
    task = arm_reach_task(target, cost_width=cfg.planar2_cost_width)
    t0 = time.perf_counter()

    def cb(record: dict[str, Any], _res: Any) -> None:
        progress(f"planar2 target {i + 1}: trial {record['trial']}: cost {record['cost']:.1f}, predicted "
                 f"{record['J_predicted']:.1f}{', reached' if record['success'] else ''}")

    res = train(task, PILCOConfig(max_trials=cfg.planar2_trials, policy_iters=cfg.policy_iters,
                                   policy_restarts=cfg.planar2_restarts),
                rng=np.random.default_rng([seed, stream, i]), callback=cb)
    test_rng = np.random.default_rng([seed, stream + 1, i])
    ctrl = res.controller(task)
    tests = [task.run(ctrl, test_rng) for _ in range(cfg.test_episodes)]
    lay = task.layout
    final = [float(np.linalg.norm(lay.augment(ep.states[-1:])[0] @ lay.cost_map.T + lay.cost_offset - lay.cost_target))
             for ep in tests]
    return {"target": i, "solved_at_s": res.solved_at, "trials": len(res.records), "episode_s": task.horizon * task.dt,
            "costs": [r["cost"] for r in res.records], "test_success": float(np.mean([ep.success for ep in tests])),
            "final_distance_median": float(np.median(final)), "seconds": time.perf_counter() - t0}


def _success_episode(env: Any, act: Any, seed: int) -> tuple[bool, int]:
    """One deterministic episode on `env`: (balanced, steps)."""
    obs, _ = env.reset(seed=seed)
    steps, info = 0, {}
    while True:
        obs, _, term, trunc, info = env.step(act(obs))
        steps += 1
        if term or trunc:
            return bool(info.get("success", False)), steps


def _sac_seed(cfg: PILCOReproConfig, seed: int, progress: Any) -> dict[str, Any]:
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.manual_seed(seed)
    env, eval_env = gym.make("psuite/CartPoleSwingUp-v0"), gym.make("psuite/CartPoleSwingUp-v0")
    model = SAC("MlpPolicy", env, learning_rate=1e-3, seed=seed, verbose=0)
    state: dict[str, int] = {"eval_steps": 0, "solved": -1, "k": 0}

    class Check(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % cfg.eval_every:
                return True
            state["k"] += 1
            ok, n = _success_episode(eval_env, lambda o: model.predict(o, deterministic=True)[0],
                                     seed * 100_003 + state["k"])
            state["eval_steps"] += n
            progress(f"SAC: {self.num_timesteps} steps")
            if ok:
                state["solved"] = self.num_timesteps + state["eval_steps"]
                return False
            return True

    model.learn(total_timesteps=cfg.sac_steps, callback=Check())
    return {"seed": seed, "steps": state["solved"] if state["solved"] >= 0 else float("inf")}


def _reinforce_seed(cfg: PILCOReproConfig, seed: int, progress: Any) -> dict[str, Any]:
    import gymnasium as gym

    from policysearch.pg.train import PGConfig, make_state, update
    from policysearch.policies import MLPGaussianPolicy
    from policysearch.rollout import rollout

    env, eval_env = gym.make("psuite/CartPoleSwingUp-v0"), gym.make("psuite/CartPoleSwingUp-v0")
    pg = PGConfig()
    pol = MLPGaussianPolicy(5, 1, init_std=5.0, seed=seed)
    state = make_state(pg, pol, 5, seed)
    steps, eval_steps, it, next_check = 0, 0, 0, cfg.eval_every
    while steps < cfg.reinforce_steps:
        data = rollout(env, pol, n_episodes=pg.episodes_per_batch, seed=seed * 1_000_003 + it)
        update(pol, data, pg, state, fitted=it > 0)
        steps += sum(len(tr.acts) for tr in data.trajectories)
        it += 1
        if steps >= next_check:
            next_check += cfg.eval_every
            ok, n = _success_episode(eval_env, lambda o: pol.act(o, deterministic=True), seed * 100_003 + it)
            eval_steps += n
            progress(f"REINFORCE: {steps} steps")
            if ok:
                return {"seed": seed, "steps": steps + eval_steps}
    return {"seed": seed, "steps": float("inf")}


def _seed_progress(ctx: RunContext, name: str, i: int, n: int) -> Any:
    return lambda msg: ctx.progress(f"{name} seed {i + 1}/{n}: {msg}", i / n)


def run(ctx: RunContext) -> Outcome:
    cfg = ctx.configure(PILCOReproConfig())
    n = cfg.runs or (3 if ctx.quick else 5)
    max_trials = cfg.max_trials or (7 if ctx.quick else 15)
    baselines = (not ctx.quick) if cfg.baselines is None else cfg.baselines
    seeds = [ctx.seed * 1000 + 100 + i for i in range(n)]  # test seeds, apart from every tuning seed
    system = CartPole()
    runs = []
    for i, s in enumerate(seeds):
        runs.append(_pilco_seed(cfg, s, max_trials, _seed_progress(ctx, "PILCO", i, n)))
    solved = [r["solved_at_s"] for r in runs]
    est = interval_estimates(solved, reps=TABLE_REPS)
    metrics: dict[str, Any] = {
        "n_seeds": n, "episode_s": system.horizon * system.dt, "max_trials": max_trials,
        "pilco_interaction_s": solved,
        "pilco_solved_fraction": float(np.mean(np.isfinite(solved))),
        "pilco_interaction_s_iqm": est["iqm"], "pilco_interaction_s_ci": [est["ci_low"], est["ci_high"]],
        "pilco_interaction_s_ci_high": est["ci_high"],
        "pilco_trials_median": float(np.median([r["trials"] for r in runs])),
        "pilco_test_success_median": float(np.median([r["test_success"] for r in runs])),
        "pilco_test_success": [r["test_success"] for r in runs],
        "pilco_seconds_per_seed_median": float(np.median([r["seconds"] for r in runs])),
        "pilco_line_search_failures": [r["line_search_failures"] for r in runs],
        "pilco_min_centre_distance": [r["min_centre_distance"] for r in runs],
    }
    rows = [{"method": "PILCO", "seed": r["seed"], "interaction to success [s]": r["solved_at_s"],
             "trials": r["trials"], "test success (fresh starts)": r["test_success"],
             "line-search failures": r["line_search_failures"], "trials a restart won": r["restarts_kept"],
             "closest centres [length-scales]": r["min_centre_distance"], "max |beta|": r["max_abs_weight"]}
            for r in runs]
    base: dict[str, list[float]] = {}
    if baselines:
        for name, fn in (("SAC (SB3)", _sac_seed), ("REINFORCE", _reinforce_seed)):
            out = []
            for i, s in enumerate(seeds):
                out.append(fn(cfg, s, _seed_progress(ctx, name, i, n)))
            secs = [o["steps"] * system.dt for o in out]
            base[name] = secs
            key = "sac" if name.startswith("SAC") else "reinforce"
            e = interval_estimates(secs, reps=TABLE_REPS)
            metrics[f"{key}_interaction_s"] = secs
            metrics[f"{key}_solved_fraction"] = float(np.mean(np.isfinite(secs)))
            metrics[f"{key}_interaction_s_iqm"] = e["iqm"]
            metrics[f"{key}_interaction_s_ci"] = [e["ci_low"], e["ci_high"]]
            rows += [{"method": name, "seed": s, "interaction to success [s]": v}
                     for s, v in zip(seeds, secs, strict=True)]
        if metrics.get("sac_interaction_s_iqm") and est["iqm"]:
            metrics["sac_over_pilco_interaction"] = metrics["sac_interaction_s_iqm"] / est["iqm"]

    reach: list[dict[str, Any]] = []
    if (not ctx.quick) if cfg.planar2 is None else cfg.planar2:
        targets = planar2_targets(cfg.planar2_targets, cfg.planar2_split)
        for i, target in enumerate(targets):
            reach.append(_planar2_target(cfg, ctx.seed, i, target,
                                         _seed_progress(ctx, "PILCO planar2", i, len(targets))))
        tag = "test" if cfg.planar2_split == "test" else "val"
        pre = "planar2_pilco_" if tag == "test" else "planar2_pilco_val_"  # the test names predate the split
        metrics |= {f"{pre}interaction_s": [r["solved_at_s"] for r in reach],
                    f"{pre}solved_fraction": float(np.mean([np.isfinite(r["solved_at_s"]) for r in reach])),
                    f"planar2_pilco_{tag}_success": [r["test_success"] for r in reach],
                    f"planar2_pilco_{tag}_final_distance_median": [r["final_distance_median"] for r in reach],
                    f"{pre}trials": [r["trials"] for r in reach]}
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for j, r in enumerate(runs):
        x = system.horizon * system.dt * (1 + np.arange(1, len(r["costs"]) + 1))
        ax.plot(x, r["costs"], "o-", color=f"C{j}", lw=1, label=f"seed {r['seed']}")
        ax.plot(x, r["predicted"], "x--", color=f"C{j}", lw=0.8)
    ax.axvline(20, color="0.5", ls=":", lw=1)
    ax.set_xlabel("interaction so far [s]")
    ax.set_ylabel("episode cost (o real, x predicted)")
    ax.set_title("PILCO trials: real and predicted cost")
    ax.legend(fontsize=7)
    ep = runs[0]["example"]
    t = system.dt * np.arange(len(ep.states))
    axes[1].plot(t, ep.states[:, 2], label="angle [rad]")
    axes[1].plot(t, ep.states[:, 0], label="cart position [m]")
    axes[1].plot(t[1:], ep.actions[:, 0] / system.max_force, label="force / 10 N", lw=0.8)
    axes[1].axhline(np.pi, color="0.6", ls=":", lw=1)
    axes[1].set_xlabel("time [s]")
    axes[1].set_title(f"final policy, a fresh start (seed {runs[0]['seed']})")
    axes[1].legend(fontsize=8)
    ax = axes[2]
    groups = {"PILCO": solved, **base}
    for j, vals in enumerate(groups.values()):
        v = np.array(vals, dtype=float)
        ax.scatter(np.full(len(v), j), np.where(np.isfinite(v), v, np.nan), color=f"C{j}")
        ax.scatter(np.full(int((~np.isfinite(v)).sum()), j), np.full(int((~np.isfinite(v)).sum()), 1e5),
                   marker="^", color=f"C{j}")
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_yscale("log")
    ax.set_ylabel("interaction to success [s] (^ not reached)")
    ax.set_title(f"{n} test seeds")
    fig.tight_layout()
    path = save_figure(fig, ctx.figure_path("pilco_cartpole"))
    plt.close(fig)
    tables = {"interaction to success": rows}
    figures = [path]
    if reach:
        tables["planar2 reaching, one target at a time (PILCO from scratch)"] = [
            {f"target (gps-arm {cfg.planar2_split})": r["target"], "interaction to first reach [s]": r["solved_at_s"],
             "trials": r["trials"], f"{cfg.planar2_split} success (fresh starts)": r["test_success"],
             "median final distance [mm]": 1000 * r["final_distance_median"]} for r in reach]
        fig, ax = plt.subplots(figsize=(6, 4))
        for r in reach:
            x = r["episode_s"] * (1 + np.arange(1, len(r["costs"]) + 1))
            ax.plot(x, r["costs"], "o-", label=f"target {r['target']}")
        ax.set_xlabel("interaction so far [s]")
        ax.set_ylabel("episode cost (50 steps)")
        ax.set_title("PILCO on planar2 reaching, each target from scratch")
        ax.legend(fontsize=8)
        fig.tight_layout()
        figures.append(save_figure(fig, ctx.figure_path("pilco_planar2")))
        plt.close(fig)
    return Outcome(metrics=metrics, figures=figures, tables=tables)
