"""The linear-quadratic problem the trajectory optimisers are checked on against its exact
Riccati solution (2 states, 1 input, the terminal cost the stage cost's)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from policysearch.envs.lqr import LQRProblem

Riccati = Callable[[int, np.ndarray], tuple[LQRProblem, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]


def _riccati(T: int, x0: np.ndarray) -> tuple[LQRProblem, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(problem, xs (T + 1, 2), us (T, 1), gains K (T, 1, 2), cost-to-go matrices P): the noise-free
    rollout from x0 under the Riccati gains, whose cost is x0' P[0] x0."""
    p = LQRProblem(A=np.array([[1.0, 0.1], [0.05, 1.0]]), B=np.array([[0.005], [0.1]]), Q=np.diag([1.0, 0.1]),
                   R=np.array([[0.01]]), T=T)
    K, P = p.riccati_gains()
    xs, us = [np.asarray(x0, float)], []
    for t in range(T):
        us.append(K[t] @ xs[-1])
        xs.append(p.A @ xs[-1] + p.B @ us[-1])
    return p, np.array(xs), np.array(us), K, P


@pytest.fixture(scope="session")
def riccati() -> Riccati:
    """`riccati(T, x0)`: the problem at horizon T and its exact solution from x0 (`_riccati`)."""
    return _riccati
