"""Returns, baselines and advantages as small pure functions, arrays in and arrays out (rlax style).

Time is the last axis: rews (T,) or (N, T). Padded batches carry a `mask` (N, T) that is True on
real steps; padded steps have zero reward and are ignored.

    discounted_returns   G_t = r_t + gamma * G_{t+1},                G_T = bootstrap
    td_residuals         delta_t = r_t + gamma * V(x_{t+1}) - V(x_t)  (V(x_T) = bootstrap)
    gae                  A_t = delta_t + gamma * lam * A_{t+1}        (Schulman et al. 2016, eq. 16)
    lambda_returns       G^lam_t = A_t + V(x_t)                       (targets for V)
    loo_mean             leave-one-out means, the unbiased batch baselines

Identities (tested): gae(lam=0) = td_residuals; gae(lam=1) = discounted_returns - V.

Bootstrapping: an episode cut by a time limit continues past x_T, so its return is bootstrapped
with V(x_T); a terminated episode's is not (bootstrap 0). `bootstrap_values` builds that vector.
"""

from __future__ import annotations

import numpy as np


def _check_gamma(gamma: float, name: str = "gamma") -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {gamma}")


def _discounted_cumsum(x: np.ndarray, c: float) -> np.ndarray:
    """y_t = x_t + c * y_{t+1} along the last axis."""
    from scipy.signal import lfilter  # half a second to import, so only when first needed

    return np.ascontiguousarray(lfilter([1.0], [1.0, -c], x[..., ::-1], axis=-1)[..., ::-1])


def _check_padded(rews: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = np.asarray(rews, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if r.ndim != 2 or m.shape != r.shape:
        raise ValueError(f"rews and mask must both be (N, T), got {r.shape} and {m.shape}")
    lengths = m.sum(axis=1)
    if not np.all(m == (np.arange(r.shape[1])[None, :] < lengths[:, None])):
        raise ValueError("mask must be True on a prefix of each row (steps 0..T_i - 1)")
    return np.where(m, r, 0.0), m, lengths


def discounted_returns(rews: np.ndarray, gamma: float, *, bootstrap: float | np.ndarray = 0.0,
                       mask: np.ndarray | None = None) -> np.ndarray:
    """G_t = sum_{k>=t} gamma^(k-t) r_k + gamma^(T-t) * bootstrap: the return from step t, the
    reward-to-go weight of the GPOMDP estimator.

    Shapes: rews (..., T), bootstrap scalar or (...,), returns (..., T). `bootstrap` is V(x_T)
    for an episode cut by a time limit, 0 for a terminal one. With `mask` (N, T) the rows are a
    padded batch: row i's real steps are the prefix where mask is True, its bootstrap applies
    after its last real step, and padded entries are 0.
    """
    _check_gamma(gamma)
    if mask is not None:
        r, m, lengths = _check_padded(rews, mask)
        N, T = r.shape
        b = np.broadcast_to(np.asarray(bootstrap, dtype=np.float64), (N,))
        # Put gamma * bootstrap into the slot after the last step, then discount-sum and drop it.
        ext = np.concatenate([r, np.zeros((N, 1))], axis=1)
        ext[np.arange(N), lengths] = b
        return np.where(m, _discounted_cumsum(ext, gamma)[:, :T], 0.0)
    r = np.asarray(rews, dtype=np.float64)
    if r.ndim == 0:
        raise ValueError("rews must have a time axis, got a scalar")
    g = _discounted_cumsum(r, gamma)
    b = np.asarray(bootstrap, dtype=np.float64)
    if np.any(b != 0):
        T = r.shape[-1]
        g = g + b[..., None] * gamma ** np.arange(T, 0, -1, dtype=np.float64)
    return g


def td_residuals(
    rews: np.ndarray, values: np.ndarray, mask: np.ndarray, gamma: float, bootstrap: np.ndarray
) -> np.ndarray:
    """delta_t = r_t + gamma V(x_{t+1}) - V(x_t), with V(x_{T_i}) = bootstrap_i.

    Shapes: rews, mask (N, T); values (N, T) = V(x_t) on real steps; bootstrap (N,).
    """
    _check_gamma(gamma)
    r, m, lengths = _check_padded(rews, mask)
    v = np.where(m, np.asarray(values, dtype=np.float64), 0.0)
    N = r.shape[0]
    v_next = np.concatenate([v[:, 1:], np.zeros((N, 1))], axis=1)
    last = lengths - 1
    rows = np.nonzero(lengths > 0)[0]
    v_next[rows, last[rows]] = np.asarray(bootstrap, dtype=np.float64).reshape(N)[rows]
    return np.where(m, r + gamma * v_next - v, 0.0)


def gae(
    rews: np.ndarray, values: np.ndarray, mask: np.ndarray, gamma: float, lam: float, bootstrap: np.ndarray
) -> np.ndarray:
    """Generalized advantage estimation: A_t = sum_l (gamma lam)^l delta_{t+l} (Schulman et al. 2016, eq. 16).

    Shapes: rews, values, mask (N, T); bootstrap (N,) = V(x_T) for cut episodes, 0 for terminated.
    """
    _check_gamma(lam, "lam")
    delta = td_residuals(rews, values, mask, gamma, bootstrap)
    return np.where(mask, _discounted_cumsum(delta, gamma * lam), 0.0)


def lambda_returns(
    rews: np.ndarray, values: np.ndarray, mask: np.ndarray, gamma: float, lam: float, bootstrap: np.ndarray
) -> np.ndarray:
    """TD(lambda) targets G^lam_t = A^GAE_t + V(x_t), the regression targets of the value function."""
    adv = gae(rews, values, mask, gamma, lam, bootstrap)
    return np.where(mask, adv + np.asarray(values, dtype=np.float64), 0.0)


def bootstrap_values(terminated: np.ndarray, v_final: np.ndarray | None) -> np.ndarray:
    """V(x_T) for episodes cut by a time limit, 0 for terminated ones (or all 0 without a V)."""
    term = np.asarray(terminated, dtype=bool)
    if v_final is None:
        return np.zeros(term.shape)
    return np.where(term, 0.0, np.asarray(v_final, dtype=np.float64))


def loo_mean(x: np.ndarray, axis: int = 0, weights: np.ndarray | None = None) -> np.ndarray:
    """Leave-one-out (weighted) means along `axis`: out[i] = sum_{j != i} w_j x_j / sum_{j != i} w_j.

    A baseline that excludes the sample it is applied to keeps the likelihood-ratio estimator
    exactly unbiased. Where the other samples carry no weight, the mean is 0.
    """
    x = np.asarray(x, dtype=np.float64)
    w = np.ones_like(x) if weights is None else np.broadcast_to(np.asarray(weights, dtype=np.float64), x.shape)
    if x.shape[axis] < 2:
        raise ValueError(f"leave-one-out needs at least 2 samples along axis {axis}, got {x.shape[axis]}")
    num = (w * x).sum(axis=axis, keepdims=True) - w * x
    den = w.sum(axis=axis, keepdims=True) - w
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)
