"""Learning curves and the iteration loop every learner shares.

A learner supplies `step(iteration) -> IterationRecord`; `run_iterations` calls it until an
iteration budget, an environment-step budget or a target return is reached, timing each
iteration and passing each record to the optional callback (the CLI turns it into a progress
bar). Algorithms never print.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch


@dataclass
class IterationRecord:
    iteration: int
    env_steps: int
    """Environment steps simulated in this iteration (training rollouts only)."""
    episodes: int
    mean_return: float
    """Mean undiscounted return of the iteration's training episodes."""
    eval_return: float | None = None
    """Mean return of the evaluation episodes, when evaluated this iteration."""
    extras: dict[str, float] = field(default_factory=dict)
    wall_time: float = 0.0
    """Seconds since training started, at the end of this iteration."""
    total_env_steps: int = 0
    """Cumulative environment steps, at the end of this iteration."""


@dataclass
class LearningCurve:
    records: list[IterationRecord] = field(default_factory=list)

    def column(self, name: str) -> np.ndarray:
        return np.array([getattr(r, name) if hasattr(r, name) else r.extras[name] for r in self.records],
                        dtype=float)

    @property
    def env_steps(self) -> np.ndarray:
        return self.column("total_env_steps")

    @property
    def returns(self) -> np.ndarray:
        return self.column("mean_return")

    def to_dict(self) -> dict[str, list[Any]]:
        keys = ["iteration", "total_env_steps", "episodes", "mean_return", "eval_return", "wall_time"]
        out: dict[str, list[Any]] = {k: [getattr(r, k) for r in self.records] for k in keys}
        for k in sorted({k for r in self.records for k in r.extras}):
            out[k] = [r.extras.get(k) for r in self.records]
        return out


@dataclass(frozen=True)
class StopRule:
    n_iterations: int
    """Iteration budget."""
    max_env_steps: int | None = None
    """Environment-step budget (checked after each iteration)."""
    target_return: float | None = None
    """Stop when an iteration's score reaches this."""
    on_eval: bool = False
    """Score = the evaluation return (iterations without evaluation cannot stop); else the batch mean."""

    def __post_init__(self) -> None:
        if self.n_iterations < 1:
            raise ValueError(f"n_iterations must be at least 1, got {self.n_iterations}")


@dataclass(frozen=True)
class TrainResult:
    curve: LearningCurve
    stopped: str
    """'iterations', 'env_steps' or 'target'."""
    wall_time: float

    @property
    def total_env_steps(self) -> int:
        return self.curve.records[-1].total_env_steps if self.curve.records else 0

    def steps_to_reach(self, target: float, *, use_eval: bool = True) -> int | None:
        """Cumulative env steps at the first iteration whose (eval) return reached `target`."""
        for r in self.curve.records:
            value = r.eval_return if use_eval and r.eval_return is not None else r.mean_return
            if value is not None and value >= target:
                return r.total_env_steps
        return None


@contextmanager
def torch_threads(n: int = 1) -> Iterator[None]:
    """Run torch with `n` intra-op threads, restoring the previous setting afterwards.

    The suite's networks are small: torch's thread pool then costs more than it saves, and its
    threads contend with numpy's and MuJoCo's for the cores (measured: a CartPole GAE iteration
    took 1.05 s with 2 torch threads, 0.45 s with 1, on this 2-core machine).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_iterations(
    step: Callable[[int], IterationRecord],
    rule: StopRule,
    callback: Callable[[IterationRecord], None] | None = None,
) -> TrainResult:
    with torch_threads(1):
        return _run(step, rule, callback)


def _run(
    step: Callable[[int], IterationRecord],
    rule: StopRule,
    callback: Callable[[IterationRecord], None] | None,
) -> TrainResult:
    curve = LearningCurve()
    t0 = time.perf_counter()
    total = 0
    stopped = "iterations"
    for it in range(rule.n_iterations):
        rec = step(it)
        total += rec.env_steps
        rec.total_env_steps = total
        rec.wall_time = time.perf_counter() - t0
        curve.records.append(rec)
        if callback is not None:
            callback(rec)
        score = rec.eval_return if rule.on_eval else rec.mean_return
        if rule.target_return is not None and score is not None and score >= rule.target_return:
            stopped = "target"
            break
        if rule.max_env_steps is not None and total >= rule.max_env_steps:
            stopped = "env_steps"
            break
    return TrainResult(curve, stopped, time.perf_counter() - t0)
