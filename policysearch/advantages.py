"""Returns and advantages as small pure functions, arrays in and arrays out (rlax style).

All functions work on the last axis as time: rews (T,) or (N, T).

    discounted_returns:  G_t = r_t + gamma * G_{t+1},  G_T = bootstrap
    reward_to_go:        alias of discounted_returns (the GPOMDP / temporal-coherence weights)
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")


def discounted_returns(rews: np.ndarray, gamma: float, *, bootstrap: float | np.ndarray = 0.0) -> np.ndarray:
    """G_t = sum_{k>=t} gamma^(k-t) r_k + gamma^(T-t) * bootstrap.

    Shapes: rews (..., T), bootstrap scalar or (...,), returns (..., T).
    `bootstrap` is V(x_T) for an episode cut by a time limit, 0 for a terminal one.
    """
    _check_gamma(gamma)
    r = np.asarray(rews, dtype=np.float64)
    if r.ndim == 0:
        raise ValueError("rews must have a time axis, got a scalar")
    # G reversed is an IIR filter of the reversed rewards: y_t = x_t + gamma * y_{t-1}.
    g = lfilter([1.0], [1.0, -gamma], r[..., ::-1], axis=-1)[..., ::-1]
    b = np.asarray(bootstrap, dtype=np.float64)
    if np.any(b != 0):
        T = r.shape[-1]
        g = g + np.asarray(b)[..., None] * gamma ** np.arange(T, 0, -1, dtype=np.float64)
    return np.ascontiguousarray(g)


def reward_to_go(rews: np.ndarray, gamma: float = 1.0, *, bootstrap: float | np.ndarray = 0.0) -> np.ndarray:
    """Reward-to-go weights of the GPOMDP estimator; the same recursion as `discounted_returns`."""
    return discounted_returns(rews, gamma, bootstrap=bootstrap)
