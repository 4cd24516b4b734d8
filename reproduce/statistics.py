"""Statistics over seeds, after rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice"): the interquartile mean and the mean with 95 % stratified-bootstrap confidence
intervals, the probability that one method beats another with its interval, and performance
profiles.

The bootstraps are rliable's, computed all at once. rliable (through arch) resamples in Python,
one call of the statistic per resample, which dominates a large summary's time. These
functions draw the same resampling indices from the same generator in the same order, apply the
same statistics to every resample as one array operation, and take the same percentile interval
(arch's `percentile` method: `np.percentile` at 2.5 and 97.5 of the resampled statistics). So
every point estimate and interval equals rliable's `get_interval_estimates` exactly, not just to
rounding; `tests/reproduce/test_statistics.py` checks this against rliable itself. rliable's
stratified bootstraps draw their indices from numpy's global generator (`np.random.choice` in
`update_indices`; with replacement that is `randint(0, n)`), not from the `random_state` they
are given, so `_seeded_bootstrap` seeds the global generator around each draw and restores its
state after. Every bootstrap draws from a fixed seed, so a summary is reproducible.

Shapes follow rliable: scores (n_runs, n_tasks); a metric of one reproduction over seeds is a
single task, (n_seeds, 1).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

REPS = 20_000
"""Bootstrap resamples per interval of a sweep summary."""
TABLE_REPS = 2_000
"""Resamples per interval for a reproduction's own tables over its inner runs, which hold tens of
intervals."""
CONFIDENCE = 0.95
SEED = 0
_CHUNK = 4_000_000
"""Elements per block of resamples (an evaluation's thousands of episodes, or all pairs of two
methods' seeds, resampled 20,000 times would otherwise take gigabytes at once)."""


@contextlib.contextmanager
def _seeded_bootstrap(seed: int) -> Iterator[None]:
    """numpy's global generator (the one rliable resamples with) seeded, and restored after."""
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _draws(n: int, reps: int, seed: int, *, samples: int = 1, per_row: int | None = None
           ) -> Iterator[tuple[int, np.ndarray]]:
    """rliable's resampling indices for `samples` samples of n runs each, resampled together `reps`
    times, in blocks of resamples: (first resample, indices (b, samples * n)), the k-th sample's
    indices in columns k*n to (k+1)*n, a block's rows times `per_row` (default its columns) at
    most `_CHUNK`. rliable draws, per resample and per sample in turn, `np.random.choice(n, (n, 1))`
    from the global generator; `randint` calls of consecutive blocks take the same numbers from
    the stream in the same order."""
    block = max(1, _CHUNK // (per_row or samples * n))
    with _seeded_bootstrap(seed):
        for a in range(0, reps, block):
            yield a, np.random.randint(0, n, size=(min(block, reps - a), samples * n))  # noqa: NPY002


def _percentile_interval(resampled: np.ndarray) -> np.ndarray:
    """arch's two-sided `percentile` interval (rliable's default method) of each column of the
    resampled statistics (reps, k): (2, k), the lower bounds then the upper, the percentiles
    computed as arch computes them."""
    alpha = (1.0 - CONFIDENCE) / 2
    return np.percentile(resampled, [100 * alpha, 100 * (1.0 - alpha)], axis=0)


def _iqm_rows(x: np.ndarray) -> np.ndarray:
    """The interquartile mean of each row of x (reps, n): a quarter of the sorted row cut from each
    end, the rest averaged."""
    s = np.sort(x, axis=1)
    cut = int(0.25 * x.shape[1])
    return np.mean(s[:, cut : x.shape[1] - cut], axis=1)


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all scores: rliable's `aggregate_iqm` (scipy's `trim_mean`,
    a quarter cut from each end of the flattened scores), computed directly (equal to rliable's
    to rounding: `tests/reproduce/test_sweep.py`)."""
    return float(_iqm_rows(np.asarray(scores, dtype=np.float64).reshape(1, -1))[0])


def improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's `probability_of_improvement` (per task, the Mann-Whitney U over all pairs of runs,
    P(X > Y) + P(X = Y) / 2, then the mean over tasks), counted directly instead of through
    scipy's `mannwhitneyu` and its per-call overhead. Shapes (runs_x, tasks), (runs_y, tasks)."""
    x = np.asarray(scores_x, dtype=np.float64)[:, None, :]
    y = np.asarray(scores_y, dtype=np.float64)[None, :, :]
    return float(np.mean((x > y).mean(axis=(0, 1)) + 0.5 * (x == y).mean(axis=(0, 1))))


def _finite(values: Any) -> np.ndarray:
    out = []
    for v in values:
        if isinstance(v, bool | np.bool_):
            out.append(float(v))
        elif isinstance(v, int | float | np.number) and np.isfinite(float(v)):
            out.append(float(v))
    return np.asarray(out, dtype=np.float64)


def interval_estimates(values: Any, *, reps: int = REPS, seed: int = SEED) -> dict[str, Any]:
    """n, mean, IQM and their 95 % stratified-bootstrap intervals of one metric over seeds.

    Values that are not finite numbers (a threshold not reached, a failed seed) are left out and
    counted in `missing`. Keys: n, missing, mean, iqm, ci_low, ci_high (the IQM's interval),
    mean_ci_low, mean_ci_high, min, max.
    """
    raw = list(values)
    x = _finite(raw)
    out: dict[str, Any] = {"n": len(x), "missing": len(raw) - len(x)}
    if len(x) == 0:
        return {**out, **dict.fromkeys(("mean", "iqm", "ci_low", "ci_high", "mean_ci_low", "mean_ci_high", "min",
                                        "max"))}
    stats = np.empty((reps, 2))  # per resample: the IQM and the mean
    for a, idx in _draws(len(x), reps, seed):
        resampled = x[idx]
        stats[a : a + len(idx), 0] = _iqm_rows(resampled)
        # the mean as rliable's aggregate_mean takes it, over the runs of one task: an (n, 1) column
        stats[a : a + len(idx), 1] = np.mean(resampled[:, :, None], axis=1)[:, 0]
    (iqm_lo, mean_lo), (iqm_hi, mean_hi) = _percentile_interval(stats)
    return {**out, "mean": float(np.mean(x)), "iqm": iqm(x), "ci_low": float(iqm_lo), "ci_high": float(iqm_hi),
            "mean_ci_low": float(mean_lo), "mean_ci_high": float(mean_hi), "min": float(x.min()), "max": float(x.max())}


def _score(v: Any) -> float | None:
    """A score as a float: numbers (not NaN), and the "inf" / "-inf" strings results.json writes for
    infinite floats (`framework.jsonable`); None for anything else (a missing or undefined score)."""
    if isinstance(v, str) and v in ("inf", "-inf"):
        return float(v)
    if isinstance(v, int | float | np.number) and not np.isnan(float(v)):
        return float(v)
    return None


def probability_of_improvement(x: Any, y: Any, *, reps: int = REPS, seed: int = SEED) -> dict[str, Any]:
    """P(X > Y) (ties count half) of two methods' scores over seeds, with its 95 % interval.

    x and y hold one score per seed each (the same seeds, in order; seeds missing from either
    are dropped in both). Infinite scores compare as such (a threshold never reached, counted as
    +inf steps, loses to any finite count), whether floats or the strings results.json holds.
    """
    scored = [(_score(a), _score(b)) for a, b in zip(x, y, strict=True)]
    pairs = [(a, b) for a, b in scored if a is not None and b is not None]
    if not pairs:
        return {"n": 0, "p": None, "ci_low": None, "ci_high": None}
    xs, ys = (np.asarray(v, dtype=np.float64) for v in zip(*pairs, strict=True))
    n = len(pairs)
    resampled = np.empty(reps)
    # per resample, x's runs then y's (rliable's independent bootstrap); blocks bounded by the n x n pairs
    for a, idx in _draws(n, reps, seed, samples=2, per_row=n * n):
        xi, yi = xs[idx[:, :n]][:, :, None], ys[idx[:, n:]][:, None, :]
        # counts over the n x n pairs, then divided as np.mean divides: improvement_probability's arithmetic
        resampled[a : a + len(idx)] = ((xi > yi).sum(axis=(1, 2)) / (n * n)
                                       + 0.5 * ((xi == yi).sum(axis=(1, 2)) / (n * n)))
    lo, hi = _percentile_interval(resampled[:, None]).ravel()
    return {"n": n, "p": improvement_probability(xs[:, None], ys[:, None]), "ci_low": float(lo), "ci_high": float(hi)}


def performance_profiles(scores: Mapping[str, Any], taus: np.ndarray, *, reps: int = 2000,
                         seed: int = SEED) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Fraction of runs with a score above each tau, per method, with 95 % stratified-bootstrap
    intervals (rliable's score-distribution profiles, with a seeded bootstrap)."""
    data = {k: _finite(v) for k, v in scores.items() if len(_finite(v))}
    taus = np.asarray(taus, dtype=np.float64)

    def profile(x: np.ndarray) -> np.ndarray:  # (..., n) runs -> (..., taus): the fraction above each tau
        return (x[..., :, None] > taus).sum(axis=-2) / x.shape[-1]

    with _seeded_bootstrap(seed):  # rliable draws for each method in turn from the one seeded stream
        draws = {k: np.random.randint(0, len(x), size=(reps, len(x))) for k, x in data.items()}  # noqa: NPY002
    point = {k: profile(x) for k, x in data.items()}
    return point, {k: _percentile_interval(profile(x[draws[k]])) for k, x in data.items()}
