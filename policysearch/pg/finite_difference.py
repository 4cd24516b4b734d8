"""Finite-difference policy gradients by regression on parameter perturbations.

Perturb theta by the rows of Delta Theta = [dtheta_1 ... dtheta_n]' (n, p), estimate the return
change of each by rollouts, and solve the least-squares problem (Peters & Schaal 2008, eq. 7):

    forward    dJ_i = J(theta + dtheta_i) - J(theta)
    central    dJ_i = [J(theta + dtheta_i) - J(theta - dtheta_i)] / 2     (antithetic pairs)
    g = (Delta Theta' Delta Theta)^-1 Delta Theta' dJ = pinv(Delta Theta) dJ

Perturbations are `random` (Gaussian, scale * N(0, I)) or `coordinate` (scale * e_k, cycling
over the parameters). With common random numbers an evaluation uses the same
seed (the same initial states and exploration noise) as its partner: theta +- dtheta_i share one
(central), or every perturbation shares the reference's (forward), so the noise largely cancels
in dJ_i.

The standard error is the sandwich pinv(dTheta) Cov(dJ) pinv(dTheta)' with Cov(dJ) estimated
from the rollouts (paired by seed); it measures the Monte-Carlo noise, not the O(scale^2)
(central) or O(scale) (forward) bias of the difference itself.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv

from policysearch.envs.lqr import LQRProblem
from policysearch.pg.reinforce import GradientEstimate
from policysearch.policies import Policy
from policysearch.rollout import rollout

Evaluator = Callable[[np.ndarray, int], np.ndarray]
"""evaluate(theta (p,), seed) -> per-rollout returns (n_rollouts,)."""

SCHEMES = ("forward", "central")
PERTURBATIONS = ("random", "coordinate")


@dataclass(frozen=True)
class FDConfig:
    n_perturbations: int = 0
    """Number of perturbations n; 0 means 2 p (random) or p (coordinate)."""
    scale: float = 0.05
    """Perturbation size (std of random perturbations, length of coordinate ones)."""
    scheme: str = "central"
    """forward | central (antithetic)."""
    perturbation: str = "random"
    """random | coordinate."""
    common_random_numbers: bool = True
    """Pair evaluations by seed: theta +- dtheta_i (central), or all with the reference (forward)."""

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.perturbation not in PERTURBATIONS:
            raise ValueError(f"perturbation must be one of {PERTURBATIONS}, got {self.perturbation!r}")
        if not self.scale > 0:
            raise ValueError(f"scale must be positive, got {self.scale}")
        if self.n_perturbations < 0:
            raise ValueError(f"n_perturbations must be >= 0, got {self.n_perturbations}")

    def n_for(self, p: int) -> int:
        if self.n_perturbations:
            return self.n_perturbations
        return 2 * p if self.perturbation == "random" else p


def perturbations(p: int, config: FDConfig, rng: np.random.Generator) -> np.ndarray:
    """Delta Theta, (n, p)."""
    n = config.n_for(p)
    if config.perturbation == "random":
        return config.scale * rng.standard_normal((n, p))
    return config.scale * np.eye(p)[np.arange(n) % p]


@dataclass(frozen=True)
class FDResult(GradientEstimate):
    n_rollouts: int = 0
    """Rollouts spent on this estimate."""


def fd_gradient(evaluate: Evaluator, theta: np.ndarray, config: FDConfig, rng: np.random.Generator) -> FDResult:
    """Finite-difference estimate of dJ/dtheta at `theta` (see module docstring)."""
    theta = np.asarray(theta, dtype=np.float64)
    p = len(theta)
    dTheta = perturbations(p, config, rng)
    n = len(dTheta)
    if np.linalg.matrix_rank(dTheta) < p:
        raise ValueError(f"{n} perturbations do not span the {p} parameters; use n_perturbations >= {p}")
    # seeds[i, 0] for theta + dtheta_i, seeds[i, 1] for theta - dtheta_i (central) or the reference.
    seeds = rng.integers(0, 2**31 - 1, size=(n, 2))
    if config.common_random_numbers:
        if config.scheme == "forward":
            seeds[:] = seeds[0, 0]  # the shared reference and every perturbation see the same noise
        else:
            seeds[:, 1] = seeds[:, 0]  # each antithetic pair shares its noise; pairs are independent
    scale = 0.5 if config.scheme == "central" else 1.0
    ref = np.asarray(evaluate(theta, int(seeds[0, 1])), dtype=np.float64) if config.scheme == "forward" else None
    rollouts = 0 if ref is None else len(ref)
    columns = []
    for i, d in enumerate(dTheta):
        plus = np.asarray(evaluate(theta + d, int(seeds[i, 0])), dtype=np.float64)
        other = ref if ref is not None else np.asarray(evaluate(theta - d, int(seeds[i, 1])), dtype=np.float64)
        rollouts += len(plus) + (len(other) if ref is None else 0)
        if len(plus) < 2 or len(other) != len(plus):
            raise ValueError("every evaluation must return the same number (>= 2) of rollout returns")
        columns.append(scale * (plus - other))
    # Rollout r of every difference shares its seed (with common random numbers) and the forward
    # scheme's reference: the full covariance of the differences carries both correlations.
    D = np.stack(columns, axis=1)  # (n_rollouts, n)
    diffs = D.mean(axis=0)
    cov_d = np.atleast_2d(np.cov(D, rowvar=False)) / len(D)
    pinv = np.linalg.pinv(dTheta)
    g = pinv @ diffs
    cov = pinv @ cov_d @ pinv.T
    return FDResult(g, np.sqrt(np.diag(cov)), n_episodes=rollouts, n_steps=0, n_rollouts=rollouts)


def lqr_evaluator(problem: LQRProblem, sigma: float | np.ndarray, n_rollouts: int) -> Evaluator:
    """J estimates on an `LQRProblem` with theta = vec(K) (row-major), by its vectorised simulator."""

    def evaluate(theta: np.ndarray, seed: int) -> np.ndarray:
        return lqr_returns(problem, sigma, n_rollouts, np.asarray(theta)[None], [seed])[0]

    return evaluate


def lqr_returns(problem: LQRProblem, sigma: float | np.ndarray, n_rollouts: int, thetas: np.ndarray,
                seeds: Sequence[int]) -> np.ndarray:
    """`lqr_evaluator`'s estimates for many parameters at once, theta k's rollouts seeded by seeds[k]:
    (S, n_rollouts), row k exactly what the evaluator returns for (thetas[k], seeds[k])."""
    disc = problem.gamma ** np.arange(problem.T)
    Ks = np.asarray(thetas).reshape(len(thetas), problem.m, problem.n)
    _, _, rews = problem.simulate_gains(Ks, sigma, n_rollouts, [np.random.default_rng(s) for s in seeds])
    return np.stack([np.asarray(r @ disc) for r in rews])


def env_evaluator(env: gym.Env | VectorEnv, policy: Policy, n_rollouts: int, *, gamma: float = 1.0,
                  deterministic: bool = False) -> Evaluator:
    """J estimates by `rollout` of `policy` with parameters theta in `env` (the policy is modified)."""

    def evaluate(theta: np.ndarray, seed: int) -> np.ndarray:
        policy.set_flat(theta)
        data = rollout(env, policy, n_episodes=n_rollouts, seed=seed, deterministic=deterministic)
        return np.array([tr.rews @ gamma ** np.arange(len(tr)) for tr in data])

    return evaluate
