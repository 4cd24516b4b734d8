"""DAgger (Ross, Gordon & Bagnell 2011, Algorithm 3.1): dataset aggregation.

    D <- {}
    for i = 1..N:
        pi_i   = beta_i * expert + (1 - beta_i) * learner_i      (a per-step mixture)
        roll out pi_i; label every visited state with the expert's action
        D <- D u {(s, expert(s))};  learner_{i+1} <- fit(D)

beta schedules: "indicator" (beta_1 = 1, then 0, the paper's recommended default), and
"exponential" (beta_i = p^(i-1), the Super Tux Kart / Mario setting with p = 0.5).
Round 1 with beta_1 = 1 is behaviour cloning from expert rollouts.

An expert may also intervene: with `takes_over(obs, t) -> (B,) bool` it takes the controls
wherever it says so, whatever beta is (as in HG-DAgger, Kelly et al. 2019, where the expert
takes over when the learner drifts out of where the expert trusts it; here for a local expert,
the plan's feedback law, whose labels far from its plan are not the task's). Every visited
state is labelled either way.

The expert is anything with `label(obs, t) -> actions` (a scripted controller, an LQR gain, a
trained policy, a trajectory optimiser); `fit` turns the aggregate dataset into a new learner
(e.g. `train_bc` on a torch policy, or `tabular_bc`); `collect` rolls out an actor.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from policysearch.data import Dataset, Trajectory
from policysearch.rollout import Actor


@runtime_checkable
class Expert(Protocol):
    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Expert actions for a batch of observations (B, ...) at steps t (B,)."""
        ...


@dataclass(frozen=True)
class ActorExpert:
    """Any `Actor` callable (obs, t) -> actions as an expert."""

    actor: Actor

    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.asarray(self.actor(obs, t))


@dataclass(frozen=True)
class LinearExpert:
    """u = K x (+ k): an LQR gain as an expert. Shapes: K (m, n), k (m,)."""

    K: np.ndarray
    k: np.ndarray | None = None

    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        u = np.asarray(obs) @ np.asarray(self.K).T
        return u + self.k if self.k is not None else u


@dataclass(frozen=True)
class TabularExpert:
    """A deterministic tabular policy (S,) as an expert on integer states."""

    policy: np.ndarray

    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        return np.asarray(self.policy)[np.asarray(obs).astype(np.int64).reshape(-1)]


SCHEDULES = ("indicator", "exponential")


@dataclass(frozen=True)
class DAggerConfig:
    n_rounds: int = 10
    """Iterations N (round 1 uses beta_1 = 1: expert rollouts)."""
    episodes_per_round: int = 10
    """Rollouts per round."""
    schedule: str = "indicator"
    """indicator (beta_1 = 1, beta_i = 0 after) | exponential (beta_i = p^(i - 1))."""
    p: float = 0.5
    """Decay of the exponential schedule."""

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.n_rounds < 1 or self.episodes_per_round < 1 or not 0.0 <= self.p <= 1.0:
            raise ValueError(f"bad DAggerConfig: {self}")

    def beta(self, i: int) -> float:
        """beta_i for round i = 1..N."""
        if self.schedule == "indicator":
            return 1.0 if i == 1 else 0.0
        return float(self.p ** (i - 1))


class MixtureActor:
    """Per step, the expert's action with probability beta (and wherever it `takes_over`), else the learner's."""

    def __init__(self, expert: Expert, learner: Actor | None, beta: float, rng: np.random.Generator) -> None:
        if learner is None and beta < 1.0:
            raise ValueError("a mixture with beta < 1 needs a learner")
        self.expert, self.learner, self.beta, self.rng = expert, learner, beta, rng

    def __call__(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        a_exp = np.asarray(self.expert.label(obs, t))
        if self.beta >= 1.0 or self.learner is None:
            return a_exp
        a_lrn = np.asarray(self.learner(obs, t))
        use_expert = self.rng.random(len(a_exp)) < self.beta
        if hasattr(self.expert, "takes_over"):
            use_expert |= np.asarray(self.expert.takes_over(obs, t), dtype=bool)
        mask = use_expert.reshape((-1,) + (1,) * (a_exp.ndim - 1))
        return np.where(mask, a_exp, a_lrn)


def relabel(data: Dataset, expert: Expert) -> Dataset:
    """The same visited states with the expert's actions in place of the executed ones.

    An expert with `label_episode(obs (T + 1, ...)) -> actions (T, ...)` labels each visited
    episode as a whole (e.g. a trajectory optimiser re-planning from the visited states);
    otherwise its `label(obs, t)` labels the steps."""
    trajs = []
    for tr in data:
        if hasattr(expert, "label_episode"):
            labels = np.asarray(expert.label_episode(tr.obs))
        else:
            labels = np.asarray(expert.label(tr.obs[:-1], np.arange(len(tr))))
        trajs.append(Trajectory(obs=tr.obs, acts=labels.astype(tr.acts.dtype, copy=False), rews=tr.rews,
                                terminated=tr.terminated, infos=dict(tr.infos)))
    return Dataset(tuple(trajs), data.meta.replace(source="dagger-labels"))


@dataclass
class DAggerRound:
    round: int
    beta: float
    n_labels: int
    """Expert labels in the aggregate dataset after this round."""
    rollout_return: float
    """Mean return of this round's (mixture) rollouts."""


@dataclass
class DAggerResult:
    learner: Actor
    aggregate: Dataset
    rounds: list[DAggerRound] = field(default_factory=list)
    learners: list[Actor] = field(default_factory=list)
    """The learner after each round (learner_2 .. learner_{N+1})."""


def dagger(
    expert: Expert,
    fit: Callable[[Dataset], Actor],
    collect: Callable[[Actor, int, int], Dataset],
    config: DAggerConfig,
    *,
    seed: int,
    callback: Callable[[DAggerRound], None] | None = None,
) -> DAggerResult:
    """Run DAgger. `collect(actor, n_episodes, seed) -> Dataset` rolls out an actor."""
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, 2**31 - 1, size=config.n_rounds)
    learner: Actor | None = None
    aggregate: Dataset | None = None
    result_rounds: list[DAggerRound] = []
    learners: list[Actor] = []
    for i in range(1, config.n_rounds + 1):
        beta = config.beta(i)
        actor = MixtureActor(expert, learner, beta, np.random.default_rng(int(seeds[i - 1]) + 1))
        visited = collect(actor, config.episodes_per_round, int(seeds[i - 1]))
        labelled = relabel(visited, expert)
        aggregate = labelled if aggregate is None else aggregate.concat(labelled)
        learner = fit(aggregate)
        learners.append(learner)
        rec = DAggerRound(i, beta, aggregate.n_steps, float(visited.returns().mean()))
        result_rounds.append(rec)
        if callback is not None:
            callback(rec)
    assert learner is not None and aggregate is not None
    return DAggerResult(learner, aggregate, result_rounds, learners)
