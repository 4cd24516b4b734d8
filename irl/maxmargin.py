"""Apprenticeship learning via inverse RL (Abbeel & Ng 2004): max-margin and projection methods.

Given the expert's feature expectations mu_E and those of the policies found so far mu_0..mu_{i-1},

  max-margin (eq. 11, "epigraph" form)   max_{t, w} t  s.t.  w'mu_E >= w'mu_j + t  for all j,  ||w||_2 <= 1
  max-margin ("svm" form, the QP)        min_w ||w||^2  s.t.  w'(mu_E - mu_j) >= margin  for all j
      The two agree: w_svm / ||w_svm|| is the epigraph solution with t = margin / ||w_svm||. The svm
      form is a QP, solved by OSQP; the epigraph form has a second-order-cone constraint, which
      OSQP (a QP solver) cannot take, so it goes to an SOCP solver (CLARABEL by default). The svm
      form is infeasible exactly when mu_E lies in the convex hull of the mu_j, i.e. t* <= 0.
  projection (section 3.1)               w_i = mu_E - mu_bar_{i-1}, mu_bar the running projection
      mu_bar_i = mu_bar_{i-1} + [(mu_i - mu_bar)'(mu_E - mu_bar) / ||mu_i - mu_bar||^2] (mu_i - mu_bar)

Each iteration asks the `planner` for an optimal policy for R = w' phi and its feature
expectations; the loop stops when t_i <= epsilon. The output policy is the mixture over the
found policies whose feature expectations are closest to mu_E (a QP over the simplex, OSQP).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

QP_FORMS = ("svm", "epigraph")
METHODS = ("max_margin", "projection")


class IRLSolverError(RuntimeError):
    """A convex solve ended in a status other than the ones the algorithm can act on."""


@dataclass(frozen=True)
class MarginResult:
    w: np.ndarray
    """Unit-norm reward direction, (k,) (zero when the margin is not positive)."""
    margin: float
    """t: the expert's lead over the best competitor under w (0 if the expert is matched)."""
    status: str
    """cvxpy's status string: optimal, optimal_inaccurate, infeasible, ..."""
    solver: str
    solve_time: float
    raw_w: np.ndarray | None = None
    """The svm form's unnormalised solution (for KKT checks)."""
    duals: np.ndarray | None = None
    """Dual variables of the margin constraints, (n_policies,)."""


def _check_mus(mu_E: np.ndarray, mus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mu_E = np.asarray(mu_E, dtype=np.float64)
    mus = np.atleast_2d(np.asarray(mus, dtype=np.float64))
    if mu_E.ndim != 1:
        raise ValueError(f"mu_E must be a feature vector (k,), got shape {mu_E.shape}")
    if mus.shape[1] != mu_E.shape[0]:
        raise ValueError(f"feature dimension mismatch: mu_E has {mu_E.shape[0]} features, the policies' "
                         f"feature expectations have {mus.shape[1]}")
    if not (np.all(np.isfinite(mu_E)) and np.all(np.isfinite(mus))):
        raise ValueError("feature expectations must be finite (got NaN or inf)")
    if len(mus) == 0:
        raise ValueError("need at least one competing policy's feature expectations")
    return mu_E, mus


def max_margin_weights(
    mu_E: np.ndarray,
    mus: np.ndarray,
    *,
    form: str = "svm",
    solver: str | None = None,
    margin: float = 1.0,
    solver_options: dict[str, Any] | None = None,
) -> MarginResult:
    """Solve the max-margin problem (module docstring). Shapes: mu_E (k,), mus (n, k)."""
    if form not in QP_FORMS:
        raise ValueError(f"form must be one of {QP_FORMS}, got {form!r}")
    mu_E, mus = _check_mus(mu_E, mus)
    D = mu_E[None, :] - mus  # (n, k): the expert's lead per policy, per feature
    k = mu_E.shape[0]
    w = cp.Variable(k)
    solver = solver or ("OSQP" if form == "svm" else "CLARABEL")
    opts = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200_000, "polishing": True} if solver == "OSQP" else {}
    opts.update(solver_options or {})
    if form == "svm":
        cons = [D @ w >= margin]
        prob = cp.Problem(cp.Minimize(cp.sum_squares(w)), cons)
    else:
        if solver == "OSQP":
            raise ValueError("the epigraph form has the cone constraint ||w||_2 <= 1, which OSQP (a QP solver) "
                             "cannot take; use form='svm' with OSQP, or an SOCP solver such as CLARABEL or SCS")
        t = cp.Variable()
        cons = [D @ w >= t, cp.norm(w, 2) <= 1]
        prob = cp.Problem(cp.Maximize(t), cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver=solver, **opts)
    except cp.error.SolverError as exc:
        raise IRLSolverError(f"{solver} failed on the {form} max-margin problem: {exc}") from exc
    elapsed = time.perf_counter() - t0
    status = str(prob.status)
    if form == "svm":
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            # No w separates the expert from every policy: mu_E is in their convex hull, t* <= 0.
            return MarginResult(np.zeros(k), 0.0, status, solver, elapsed)
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or w.value is None:
            raise IRLSolverError(f"{solver} returned status {status!r} on the svm max-margin QP")
        raw = np.asarray(w.value)
        norm = float(np.linalg.norm(raw))
        duals = np.asarray(cons[0].dual_value, dtype=np.float64)
        return MarginResult(raw / norm, margin / norm, status, solver, elapsed, raw, duals)
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or w.value is None:
        raise IRLSolverError(f"{solver} returned status {status!r} on the epigraph max-margin problem")
    tval = float(np.asarray(t.value))
    wv = np.asarray(w.value)
    if tval <= 0:
        return MarginResult(np.zeros(k), 0.0, status, solver, elapsed, duals=np.asarray(cons[0].dual_value))
    return MarginResult(wv / np.linalg.norm(wv), tval, status, solver, elapsed, duals=np.asarray(cons[0].dual_value))


def closest_mixture(mu_E: np.ndarray, mus: np.ndarray, *, solver: str = "OSQP") -> tuple[np.ndarray, float, str]:
    """lambda = argmin ||mu_E - sum_j lambda_j mu_j||^2 over the simplex (a QP). Returns (lambda, distance, status)."""
    mu_E, mus = _check_mus(mu_E, mus)
    lam = cp.Variable(len(mus))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(mus.T @ lam - mu_E)), [lam >= 0, cp.sum(lam) == 1])
    opts = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200_000, "polishing": True} if solver == "OSQP" else {}
    prob.solve(solver=solver, **opts)
    if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or lam.value is None:
        raise IRLSolverError(f"{solver} returned status {prob.status!r} on the mixture QP")
    weights = np.clip(np.asarray(lam.value), 0.0, None)
    weights /= weights.sum()
    return weights, float(np.linalg.norm(mus.T @ weights - mu_E)), str(prob.status)


Planner = Callable[[np.ndarray], tuple[Any, np.ndarray]]
"""planner(w (k,)) -> (a policy optimal for R = w' phi, its feature expectations mu (k,))."""


@dataclass(frozen=True)
class ApprenticeshipConfig:
    method: str = "max_margin"
    """max_margin | projection."""
    epsilon: float = 1e-3
    """Stop when the margin t_i (max-margin) or ||mu_E - mu_bar|| (projection) is at most this."""
    max_iterations: int = 50
    """Iteration budget (policies found after the initial one)."""
    qp_form: str = "svm"
    """Max-margin problem form: svm (a QP, OSQP) | epigraph (SOCP)."""
    solver: str | None = None
    """cvxpy solver for the max-margin problem (default OSQP for svm, CLARABEL for epigraph)."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.qp_form not in QP_FORMS:
            raise ValueError(f"qp_form must be one of {QP_FORMS}, got {self.qp_form!r}")
        if self.epsilon < 0 or self.max_iterations < 1:
            raise ValueError(f"bad config: epsilon={self.epsilon}, max_iterations={self.max_iterations}")


@dataclass
class IRLIteration:
    iteration: int
    w: np.ndarray
    t: float
    """Margin (max-margin) or distance ||mu_E - mu_bar|| (projection) when w was chosen."""
    distance: float
    """||mu_E - mu(pi_i)|| of the policy found this iteration (Abbeel & Ng's Fig. 3 quantity)."""
    status: str
    solve_time: float


@dataclass(frozen=True)
class IRLResult:
    policies: list[Any]
    mus: np.ndarray
    """Feature expectations of every policy found (the initial one first), (n, k)."""
    history: list[IRLIteration]
    converged: bool
    mixture: np.ndarray
    """Weights of the closest mixture of the found policies, (n,)."""
    mixture_distance: float
    w: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The last reward weights."""


def apprenticeship(
    mu_E: np.ndarray,
    planner: Planner,
    config: ApprenticeshipConfig,
    *,
    initial: tuple[Any, np.ndarray],
    callback: Callable[[IRLIteration], None] | None = None,
) -> IRLResult:
    """Abbeel & Ng's apprenticeship learning loop (module docstring)."""
    mu_E = np.asarray(mu_E, dtype=np.float64)
    policies = [initial[0]]
    mus = [np.asarray(initial[1], dtype=np.float64)]
    _check_mus(mu_E, np.array(mus))
    history: list[IRLIteration] = []
    mu_bar = mus[0].copy()
    converged = False
    w = np.zeros_like(mu_E)
    for i in range(1, config.max_iterations + 1):
        if config.method == "max_margin":
            res = max_margin_weights(mu_E, np.array(mus), form=config.qp_form, solver=config.solver)
            w, t, status, st = res.w, res.margin, res.status, res.solve_time
        else:
            if i > 1:
                d = mus[-1] - mu_bar
                denom = float(d @ d)
                if denom > 0:
                    mu_bar = mu_bar + (d @ (mu_E - mu_bar)) / denom * d
            w = mu_E - mu_bar
            t, status, st = float(np.linalg.norm(w)), "closed-form", 0.0
        if t <= config.epsilon:
            converged = True
            history.append(IRLIteration(i, w, t, float("nan"), status, st))
            if callback is not None:
                callback(history[-1])
            break
        policy, mu = planner(w)
        policies.append(policy)
        mus.append(np.asarray(mu, dtype=np.float64))
        history.append(IRLIteration(i, w, t, float(np.linalg.norm(mu_E - mus[-1])), status, st))
        if callback is not None:
            callback(history[-1])
    mus_arr = np.array(mus)
    lam, dist, _ = closest_mixture(mu_E, mus_arr)
    return IRLResult(policies, mus_arr, history, converged, lam, dist, w)
