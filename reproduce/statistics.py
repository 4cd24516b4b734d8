"""Statistics over seeds, with rliable (Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice"): the interquartile mean and the mean with 95 % stratified-bootstrap confidence
intervals, the probability that one method beats another with its interval, and performance
profiles. Every bootstrap draws from a fixed seed, so a summary is reproducible: rliable's
stratified bootstraps draw their resampling indices from numpy's global generator
(`np.random.choice` in `update_indices`), not from the `random_state` they are given, so
`_seeded_bootstrap` seeds the global generator around each call and restores its state after.

Shapes follow rliable: scores (n_runs, n_tasks); a metric of one reproduction over seeds is a
single task, (n_seeds, 1).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

REPS = 20_000
"""Bootstrap resamples per interval of a sweep summary."""
TABLE_REPS = 2_000
"""Resamples per interval for a reproduction's own tables over its inner runs, which hold tens of
intervals (rliable resamples in Python, one call of the statistic per resample)."""
CONFIDENCE = 0.95
SEED = 0


@contextlib.contextmanager
def _seeded_bootstrap(seed: int) -> Iterator[np.random.RandomState]:
    """Warnings off, numpy's global generator seeded (rliable resamples with it) and restored
    after; yields the RandomState to hand rliable as well."""
    # the legacy global generator is what rliable draws from, so it is the one to seed
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield np.random.RandomState(seed)
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all scores: rliable's `aggregate_iqm` (scipy's `trim_mean`,
    a quarter cut from each end of the flattened scores), without scipy's per-call argument
    handling, which outweighs the arithmetic when a bootstrap calls it 20,000 times per interval
    (equal to rliable's to rounding: `tests/reproduce/test_sweep.py`)."""
    x = np.sort(np.asarray(scores, dtype=np.float64), axis=None)
    cut = int(0.25 * x.size)
    return float(np.mean(x[cut : x.size - cut]))


def improvement_probability(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's `probability_of_improvement` (per task, the Mann-Whitney U over all pairs of runs,
    P(X > Y) + P(X = Y) / 2, then the mean over tasks), counted directly instead of through
    scipy's `mannwhitneyu` and its per-call overhead. Shapes (runs_x, tasks), (runs_y, tasks)."""
    x = np.asarray(scores_x, dtype=np.float64)[:, None, :]
    y = np.asarray(scores_y, dtype=np.float64)[None, :, :]
    return float(np.mean((x > y).mean(axis=(0, 1)) + 0.5 * (x == y).mean(axis=(0, 1))))


def _rly() -> tuple[Any, Any]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rliable import library as rly
        from rliable import metrics
    return rly, metrics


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
    rly, metrics = _rly()

    def stats(scores: np.ndarray) -> np.ndarray:
        return np.array([iqm(scores), metrics.aggregate_mean(scores)])

    with _seeded_bootstrap(seed) as rs:
        point, ci = rly.get_interval_estimates({"m": x[:, None]}, stats, reps=reps,
                                               confidence_interval_size=CONFIDENCE, random_state=rs)
    (mid, _), ((iqm_lo, mean_lo), (iqm_hi, mean_hi)) = point["m"], ci["m"]
    return {**out, "mean": float(np.mean(x)), "iqm": float(mid), "ci_low": float(iqm_lo), "ci_high": float(iqm_hi),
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
    xs, ys = (np.asarray(v)[:, None] for v in zip(*pairs, strict=True))
    rly, _ = _rly()
    with _seeded_bootstrap(seed) as rs:
        point, ci = rly.get_interval_estimates({"xy": (xs, ys)}, improvement_probability, reps=reps,
                                               confidence_interval_size=CONFIDENCE, random_state=rs)
    lo, hi = np.asarray(ci["xy"]).ravel()
    return {"n": len(pairs), "p": float(point["xy"]), "ci_low": float(lo), "ci_high": float(hi)}


def performance_profiles(scores: Mapping[str, Any], taus: np.ndarray, *, reps: int = 2000,
                         seed: int = SEED) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Fraction of runs with a score above each tau, per method, with 95 % stratified-bootstrap
    intervals (rliable's score-distribution profiles, with a seeded bootstrap)."""
    rly, _ = _rly()
    data = {k: _finite(v)[:, None] for k, v in scores.items() if len(_finite(v))}
    taus = np.asarray(taus, dtype=np.float64)

    def profile(x: np.ndarray) -> np.ndarray:
        return (x.reshape(-1)[:, None] > taus[None, :]).mean(axis=0)

    with _seeded_bootstrap(seed) as rs:
        return rly.get_interval_estimates(data, profile, reps=reps, confidence_interval_size=CONFIDENCE,
                                          random_state=rs)
