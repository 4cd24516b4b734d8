"""The summaries' bootstraps equal rliable's exactly: the same resampling indices from the same
seeded generator, the same statistics, the same percentile interval, computed for all resamples
at once instead of one Python call per resample."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np

from reproduce.statistics import (
    REPS,
    improvement_probability,
    interval_estimates,
    iqm,
    performance_profiles,
    probability_of_improvement,
)


@contextlib.contextmanager
def _seeded(seed: int) -> Iterator[np.random.RandomState]:
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002  (rliable resamples with the legacy global generator)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield np.random.RandomState(seed)
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _rliable(scores: dict[str, Any], func: Any, reps: int, seed: int = 0) -> tuple[dict, dict]:
    """rliable's own stratified bootstrap, one call of `func` per resample."""
    from rliable import library as rly

    with _seeded(seed) as rs:
        return rly.get_interval_estimates(scores, func, reps=reps, confidence_interval_size=0.95, random_state=rs)


def _samples(rng: np.random.Generator) -> Iterator[np.ndarray]:
    """Sizes whose quarter cuts round differently, up to sizes where numpy sums pairwise; continuous
    scores, 0/1 successes, rounded values with many ties."""
    for n in (1, 2, 3, 4, 5, 7, 8, 10, 13, 21, 40, 64):
        yield rng.normal(size=n)
        yield (rng.random(n) < 0.7).astype(float)
        yield np.round(rng.normal(size=n), 1)


def test_intervals_equal_rliables_exactly() -> None:
    from rliable import metrics

    def stats(s: np.ndarray) -> np.ndarray:
        return np.array([iqm(s), metrics.aggregate_mean(s)])

    for seed, x in enumerate(_samples(np.random.default_rng(3))):
        point, ci = _rliable({"m": x[:, None]}, stats, reps=300, seed=seed)
        ours = interval_estimates(x, reps=300, seed=seed)
        assert (ours["iqm"], ours["ci_low"], ours["mean_ci_low"], ours["ci_high"], ours["mean_ci_high"]) == (
            point["m"][0], *ci["m"][0], *ci["m"][1]), f"n={len(x)}, seed={seed}"
    # at the summaries' own number of resamples
    x = np.random.default_rng(4).random(6)
    _, ci = _rliable({"m": x[:, None]}, stats, reps=REPS)
    ours = interval_estimates(x)
    assert (ours["ci_low"], ours["mean_ci_low"], ours["ci_high"], ours["mean_ci_high"]) == (*ci["m"][0], *ci["m"][1])


def test_improvement_probability_intervals_equal_rliables_exactly() -> None:
    rng = np.random.default_rng(5)
    cases = [(a, rng.normal(size=len(a))) for a in _samples(rng)]
    cases += [(np.array([np.inf, 3.0, np.inf, 1.0]), np.array([np.inf, 1.0, 5.0, 1.0])),
              (np.ones(5), np.ones(5))]
    for seed, (x, y) in enumerate(cases):
        point, ci = _rliable({"xy": (x[:, None], y[:, None])}, improvement_probability, reps=300, seed=seed)
        ours = probability_of_improvement(x, y, reps=300, seed=seed)
        assert (ours["p"], ours["ci_low"], ours["ci_high"]) == (point["xy"], *np.asarray(ci["xy"]).ravel()), (
            f"n={len(x)}, seed={seed}")


def test_performance_profiles_equal_rliables_exactly() -> None:
    rng = np.random.default_rng(6)
    scores = {"a": rng.random(7), "b": (rng.random(12) < 0.5).astype(float), "c": np.round(rng.random(3), 1)}
    taus = np.linspace(0.0, 1.0, 21)

    def profile(x: np.ndarray) -> np.ndarray:
        return (x.reshape(-1)[:, None] > taus[None, :]).mean(axis=0)

    point, ci = _rliable({k: v[:, None] for k, v in scores.items()}, profile, reps=300)
    ours_point, ours_ci = performance_profiles(scores, taus, reps=300)
    for k in scores:
        np.testing.assert_array_equal(ours_point[k], point[k])
        np.testing.assert_array_equal(ours_ci[k], ci[k])


def test_large_samples_are_resampled_in_blocks_and_equal_the_whole() -> None:
    """Resamples of many runs are computed in blocks that bound memory; the blocks change nothing."""
    import reproduce.statistics as st

    x, y = np.random.default_rng(7).normal(size=(2, 30))
    whole = probability_of_improvement(x, y, reps=500), interval_estimates(x, reps=500)
    chunk = st._CHUNK
    try:
        st._CHUNK = 30 * 30 * 7  # 7 resamples per block of the comparison, 210 of the interval; the last short
        assert (probability_of_improvement(x, y, reps=500), interval_estimates(x, reps=500)) == whole
    finally:
        st._CHUNK = chunk
    poi, est = whole
    assert poi["ci_low"] <= poi["p"] <= poi["ci_high"] and poi["p"] == improvement_probability(x[:, None], y[:, None])
    assert est["ci_low"] <= est["iqm"] <= est["ci_high"] and est["mean_ci_low"] <= est["mean"] <= est["mean_ci_high"]
