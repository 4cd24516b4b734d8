"""peters-2010-reps: episodic REPS against the suite's gradient methods and against greedy
reward-weighted updates on the LQR reaching tasks (Peters, Muelling & Altun 2010, AAAI).

The tasks, the budget (20 rollouts per update) and the exact progress measure are those of
peters-schaal-2008: a double integrator from a fixed start, u = K x + 0.1 eps, horizon 30, in
its natural units ("well scaled") and with the velocity 10x rescaled ("badly scaled");
progress (J(K) - J(K0)) / (J(K*) - J(K0)) with J in closed form.

Episodic REPS explores in parameter space: each update draws 20 gains from N(mu, Sigma) (Sigma
starts diagonal, each standard deviation a multiple of that coordinate of |K0|), scores
each by one rollout, reweights them under KL <= epsilon (`policysearch.episodic.reps`) and refits
the Gaussian by weighted maximum likelihood; progress is that of mu. Reward-weighted regression
(RWR) is the same loop with the greedy weights w ~ exp(beta (R - max R) / (max R - min R)) at a
fixed beta: no bound on the information lost per update. Finite differences, GPOMDP and eNAC
run as in peters-schaal-2008 (in the full run; `--quick` compares REPS and RWR only).

Every setting is chosen on tuning seeds (the learning rates; REPS's epsilon and initial standard
deviation; RWR's beta and initial standard deviation: the smallest worst-case rollouts to 95 %),
then the methods run on fresh seeds. The paper's claim tested: bounding the information loss
avoids the premature convergence of greedy reward-weighted updates (a run that freezes before
95 % counts as not reached, never as the budget).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from policysearch.episodic.reps import Gaussian, kl_to_uniform, reps_weights, weighted_ml
from policysearch.pg.finite_difference import lqr_returns
from reproduce.framework import Outcome, RunContext, save_figure
from reproduce.peters_schaal_2008 import (
    BUDGET,
    METHODS,
    SIGMA,
    TUNING_SEEDS,
    Task,
    learning_curve,
    make_task,
    rollouts_to_95,
    tune,
)
from reproduce.statistics import TABLE_REPS, probability_of_improvement

SEARCH = ("REPS", "RWR")


@dataclass(frozen=True)
class REPSReproConfig:
    epsilons: tuple[float, ...] = (0.3, 1.0, 2.0)
    """REPS's KL bounds searched on tuning seeds (below log 20, where the weights turn greedy)."""
    betas: tuple[float, ...] = (3.0, 10.0, 30.0)
    """RWR's inverse temperatures (in units of the batch's return spread) searched on tuning seeds."""
    init_stds: tuple[float, ...] = (0.3, 1.0, 3.0, 10.0)
    """Initial standard deviations of the search distribution, per coordinate in units of |K0|
    (the start's scale), searched on tuning seeds."""
    lr_grid: tuple[float, ...] = tuple(10.0 ** np.arange(-3.0, 3.51, 0.5))
    """The gradient methods' learning rates (peters-schaal-2008's grid)."""
    runs: int | None = None
    """Test seeds per method and task (None: 5 quick, 20 full)."""


SETTINGS = REPSReproConfig


def search_curve(kind: str, task: Task, param: float, init_std: float, seed: int, max_iters: int) -> np.ndarray:
    """Exact progress of the search distribution's mean after each update (NaN after a stop)."""
    rng = np.random.default_rng(seed)
    scale = np.abs(task.K0.ravel())  # the start's own scale, per coordinate (as CMA-ES takes one)
    dist = Gaussian(task.K0.ravel().copy(), np.diag((init_std * scale) ** 2))
    prog = np.full(max_iters, np.nan)
    for it in range(max_iters):
        thetas = dist.sample(BUDGET, rng)
        seeds = [int(rng.integers(2**31)) for _ in thetas]  # one rollout per sample, each its own seed
        with np.errstate(all="ignore"):
            R = lqr_returns(task.problem, SIGMA, 1, thetas, seeds)[:, 0]
        R = np.where(np.isfinite(R), R, np.nanmin(np.where(np.isfinite(R), R, np.nan)) if np.isfinite(R).any() else 0)
        if kind == "REPS":
            w, _ = reps_weights(R, param)
        else:
            spread = R.max() - R.min()
            z = param * (R - R.max()) / spread if spread > 0 else np.zeros_like(R)
            w = np.exp(z) / np.exp(z).sum()
        dist = weighted_ml(thetas, w, min_var=1e-12)
        K = dist.mean.reshape(task.K0.shape)
        if not np.all(np.isfinite(K)) or np.abs(K).max() > 1e4:
            break
        prog[it] = task.progress(K)
        if prog[it] >= 0.95:
            prog[it + 1:] = prog[it]
            break
    return prog


def tune_search(kind: str, task: Task, params: tuple[float, ...], stds: tuple[float, ...], seeds: tuple[int, ...],
                max_iters: int) -> tuple[float, float]:
    """(param, init_std) with the smallest worst-case rollouts to 95 % over the tuning seeds, ties
    to the best worst-case final progress."""
    def score(ps: tuple[float, float]) -> tuple[float, float]:
        curves = [search_curve(kind, task, ps[0], ps[1], s, max_iters) for s in seeds]
        final = [c[~np.isnan(c)][-1] if np.any(~np.isnan(c)) else -np.inf for c in curves]
        return max(rollouts_to_95(c) for c in curves), -min(final)

    grid = list(itertools.product(params, stds))
    scores = [score(g) for g in grid]
    return grid[min(range(len(grid)), key=lambda i: scores[i])]


def final_progress(c: np.ndarray) -> float:
    ok = c[~np.isnan(c)]
    return float(ok[-1]) if len(ok) else float("-inf")


def run(ctx: RunContext) -> Outcome:
    cfg = ctx.configure(REPSReproConfig())
    tasks = [make_task("well scaled", 1.0), make_task("badly scaled", 10.0)]
    max_iters = 100 if ctx.quick else 150
    tuning = TUNING_SEEDS[:2] if ctx.quick else TUNING_SEEDS
    n_eval = cfg.runs or (5 if ctx.quick else 20)
    eval_seeds = [ctx.seed * n_eval + i for i in range(n_eval)]
    metrics: dict = {"budget_per_iteration": BUDGET, "sigma": SIGMA, "n_eval_seeds": n_eval,
                     "max_iterations": max_iters}
    curves: dict[tuple[str, str], np.ndarray] = {}
    rows = []
    names = SEARCH if ctx.quick else (*SEARCH, *METHODS)  # quick: the search methods only
    n_jobs, done = len(tasks) * len(names), 0
    for task in tasks:
        tkey = task.name.replace(" ", "_")
        for name in names:
            ctx.progress(f"{task.name}: tuning {name}", done / n_jobs)
            if name in SEARCH:
                param, std = tune_search(name, task, cfg.epsilons if name == "REPS" else cfg.betas, cfg.init_stds,
                                         tuning, max_iters)
                c = np.array([search_curve(name, task, param, std, s, max_iters) for s in eval_seeds])
                setting = f"{'epsilon' if name == 'REPS' else 'beta'} {param:g}, initial std {std:g}"
                metrics[f"setting_{tkey}_{name}"] = [param, std]
            else:
                lr = tune(name, task, np.array(cfg.lr_grid), tuning, max_iters)
                c = np.array([learning_curve(name, task, lr, s, max_iters) for s in eval_seeds])
                setting = f"learning rate {lr:.3g}"
                metrics[f"setting_{tkey}_{name.replace(' ', '_')}"] = lr
            curves[task.name, name] = c
            n95 = np.array([rollouts_to_95(x) for x in c])
            key = f"{tkey}_{name.replace(' ', '_')}"
            metrics[f"rollouts_to_95_median_{key}"] = float(np.median(n95))
            metrics[f"reached_95_fraction_{key}"] = float(np.mean(np.isfinite(n95)))
            metrics[f"final_progress_median_{key}"] = float(np.median([final_progress(x) for x in c]))
            rows.append({"task": task.name, "method": name, "setting (tuning seeds)": setting,
                         "median rollouts to 95 %": float(np.median(n95)),
                         "runs reaching 95 %": f"{int(np.isfinite(n95).sum())}/{n_eval}",
                         "median final progress": metrics[f"final_progress_median_{key}"]})
            done += 1
        reps_final = [final_progress(x) for x in curves[task.name, "REPS"]]
        rwr_final = [final_progress(x) for x in curves[task.name, "RWR"]]
        poi = probability_of_improvement(reps_final, rwr_final, reps=TABLE_REPS)
        metrics[f"reps_over_rwr_p_{tkey}"] = poi["p"]
        metrics[f"reps_over_rwr_ci_{tkey}"] = [poi["ci_low"], poi["ci_high"]]
        metrics[f"reps_over_rwr_ci_low_{tkey}"] = poi["ci_low"]
    # the information-loss bound holds on the samples: KL of a REPS update's weights
    rng = np.random.default_rng(ctx.seed)
    kl_err = max(abs(kl_to_uniform(reps_weights(rng.normal(size=BUDGET) * 10, e)[0]) - e) for e in cfg.epsilons)
    metrics["reps_kl_bound_error"] = kl_err

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3), sharey=True)
    x = BUDGET * np.arange(1, max_iters + 1)
    for ax, task in zip(axes, tasks, strict=True):
        for j, name in enumerate(names):
            c = curves[task.name, name]
            med = np.nanmedian(np.where(np.isnan(c), -np.inf, c), axis=0).clip(-0.2, 1.05)
            ax.plot(x, med, color=f"C{j}", label=name, lw=1.5 if name in SEARCH else 1.0)
        ax.axhline(0.95, color="0.6", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("rollouts")
        ax.set_title(f"{task.name}: median progress over {n_eval} test seeds")
    axes[0].set_ylabel("(J(K) - J(K0)) / (J(K*) - J(K0))")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = save_figure(fig, ctx.figure_path("reps_lqr"))
    plt.close(fig)
    return Outcome(metrics=metrics, figures=[path], tables={"rollouts to 95 % of the optimum": rows})
