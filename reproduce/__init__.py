"""Reproductions of classic experiments, each registered under a short name.

Modules are imported only when their reproduction runs, so `psuite reproduce --list` is fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from reproduce.framework import Outcome, RunContext


@dataclass(frozen=True)
class Entry:
    module: str
    """Module under `reproduce` holding `run(ctx) -> Outcome`."""
    summary: str
    """One line for `psuite reproduce --list`."""

    def load(self) -> Callable[[RunContext], Outcome]:
        return importlib.import_module(f"reproduce.{self.module}").run

    def settings_type(self) -> type | None:
        """The config dataclass whose fields `--set` may change (the module's `SETTINGS`), or None."""
        return getattr(importlib.import_module(f"reproduce.{self.module}"), "SETTINGS", None)

    def choices(self) -> tuple[Any, ...]:
        """The settings its defaults took on validation (the module's `CHOICES`, `gps_arm.Choice`s), or ()."""
        return tuple(getattr(importlib.import_module(f"reproduce.{self.module}"), "CHOICES", ()))


REGISTRY: dict[str, Entry] = {
    "abbeel-ng-2004": Entry(
        "abbeel_ng_2004", "apprenticeship learning (max-margin QP with OSQP, projection) on the macro-cell gridworld"
    ),
    "deisenroth-2011-pilco": Entry(
        "deisenroth_2011_pilco", "PILCO on the cart-pole swing-up: seconds of interaction, beside SAC and REINFORCE"
    ),
    "gps-arm": Entry(
        "gps_arm", "held-out reaching on the arms: BC, DAgger (trajopt oracle), MDGPS, REINFORCE, PPO"
    ),
    "gps-arm-planar3": Entry(
        "gps_arm_planar3", "the gps-arm pipeline on the redundant 3-link arm, its budget chosen on validation"
    ),
    "gps-peg": Entry(
        "gps_peg", "peg insertion with contacts: MDGPS and the earlier GPS on GMM-prior fitted dynamics, unseen holes"
    ),
    "lqr-exact": Entry(
        "lqr_exact", "Monte-Carlo return and gradient of a linear-Gaussian policy vs the exact LQR answers"
    ),
    "ng-1999-shaping": Entry(
        "ng_1999_shaping",
        "potential-based shaping: policy invariance exactly, the looping counterexample, Q-learning's speed-up",
    ),
    "peters-2010-reps": Entry(
        "peters_2010_reps", "episodic REPS vs reward-weighted regression, FD, GPOMDP and eNAC on LQR: rollouts to 95 %"
    ),
    "peters-schaal-2008": Entry(
        "peters_schaal_2008", "FD vs vanilla vs natural policy gradients on LQR: rollouts to 95 % of the optimum"
    ),
    "ratliff-2006-mmp": Entry(
        "ratliff_2006_mmp", "maximum margin planning on synthetic maps: cosine(w, w*) and held-out path loss"
    ),
    "ross-2011-dagger": Entry(
        "ross_2011_dagger", "compounding error: cost gap vs horizon, behaviour cloning (T^2) vs DAgger (T)"
    ),
    "sutton-barto-cliff": Entry(
        "sutton_barto_cliff", "cliff walking: SARSA's safe path earns more online than Q-learning's optimal edge path"
    ),
    "sutton-barto-random-walk": Entry(
        "sutton_barto_random_walk",
        "19-state random walk: n-step TD and offline lambda-return, intermediate n and lambda best",
    ),
    "schulman-2016-gae": Entry(
        "schulman_2016_gae", "GAE (gamma, lambda) sweep on CartPole-v1: lambda ~0.95 vs 0 and 1"
    ),
}
