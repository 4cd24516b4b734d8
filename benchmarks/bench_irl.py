"""Inverse-RL costs, same problems, same run:

- the max-margin QP of every apprenticeship iteration on the 64 x 64 macro-cell world, solved by
  OSQP, by cvxpy's own default choice of solver (which for this QP is OSQP itself, reported as
  such) and by CLARABEL (cvxpy's default for conic problems): wall time of `Problem.solve`,
  which includes cvxpy's compilation, and the solver's reported time; ratio OSQP / CLARABEL;
- optimal planning on the paper's 128 x 128 world (gamma = 0.99): value iteration (tol 1e-6)
  against policy iteration (sparse LU solves), as a ratio VI / PI.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from irl.maxmargin import ApprenticeshipConfig, apprenticeship
from irl.mdp import TabularMDP, feature_expectations, policy_iteration, tabular_planner, value_iteration
from policysearch.envs.gridworld import GridWorld, sparse_random_weights


def _qp(mu_E: np.ndarray, mus: np.ndarray) -> cp.Problem:
    w = cp.Variable(len(mu_E))
    return cp.Problem(cp.Minimize(cp.sum_squares(w)), [(mu_E[None, :] - mus) @ w >= 1.0])


def main() -> list[dict]:
    rng = np.random.default_rng(0)
    w_star = sparse_random_weights(64, rng)
    world = GridWorld(size=64, macro=8, weights=w_star)
    mdp = TabularMDP.from_gridworld(world, 0.99)
    expert = policy_iteration(mdp, mdp.reward(w_star))
    mu_E = feature_expectations(mdp, expert.policy)
    pi0 = rng.integers(0, 4, mdp.n_states)
    res = apprenticeship(mu_E, tabular_planner(mdp), ApprenticeshipConfig(epsilon=1e-3, max_iterations=15),
                         initial=(pi0, feature_expectations(mdp, pi0)))
    problems = [res.mus[: i + 1] for i in range(len(res.mus))]
    rows = []
    timings: dict[str, list[tuple[float, float]]] = {"OSQP": [], "default": [], "CLARABEL": []}
    default_name = ""
    for mus in problems:
        for name in timings:
            prob = _qp(mu_E, mus)
            t0 = time.perf_counter()
            prob.solve() if name == "default" else prob.solve(solver=name)
            wall = time.perf_counter() - t0
            if name == "default":
                default_name = prob.solver_stats.solver_name
            timings[name].append((wall, float(prob.solver_stats.solve_time or 0.0)))
    for name, ts in timings.items():
        walls, solves = np.array(ts).T
        label = f"cvxpy default = {default_name}" if name == "default" else name
        rows.append({"what": f"max-margin QP ({label})", "problems": len(ts),
                     "median wall (ms)": 1e3 * float(np.median(walls)),
                     "median solver time (ms)": 1e3 * float(np.median(solves))})
    osqp, clar = (np.median(np.array(timings[k])[:, 0]) for k in ("OSQP", "CLARABEL"))
    rows.append({"what": "ratio OSQP / CLARABEL (wall)", "problems": len(problems),
                 "median wall (ms)": float(osqp / clar), "median solver time (ms)": None})

    big = GridWorld(size=128, macro=8, weights=sparse_random_weights(64, np.random.default_rng(1)))
    bmdp = TabularMDP.from_gridworld(big, 0.99)
    R = bmdp.reward(big.weights)
    t0 = time.perf_counter()
    vi = value_iteration(bmdp, R, tol=1e-6)
    t_vi = time.perf_counter() - t0
    t0 = time.perf_counter()
    pi = policy_iteration(bmdp, R)
    t_pi = time.perf_counter() - t0
    agree = float(np.mean(vi.policy == pi.policy))
    rows.append({"what": f"value iteration, 128x128, gamma 0.99 ({vi.iterations} sweeps)", "problems": 1,
                 "median wall (ms)": 1e3 * t_vi, "median solver time (ms)": None})
    rows.append({"what": f"policy iteration ({pi.iterations} solves; same greedy action in {agree:.1%} of states)",
                 "problems": 1, "median wall (ms)": 1e3 * t_pi, "median solver time (ms)": None})
    rows.append({"what": "ratio VI / PI", "problems": 1, "median wall (ms)": t_vi / t_pi,
                 "median solver time (ms)": None})
    return rows
