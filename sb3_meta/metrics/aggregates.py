"""
Aggregates of a metric over ``seeds x pairs`` arrays, as rliable's API takes them (Agarwal et al. 2021): mean and IQM,
probability of improvement and performance profiles, with stratified-bootstrap intervals over seeds.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

#: Bootstrap resamples of the confidence intervals (rliable's recommendation is at least 2,000).
N_RESAMPLES = 2000
#: Width of the confidence intervals.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Aggregate:
    """A method's metric over the OOD pairs: mean and IQM with their confidence intervals (NaN bounds: none)."""

    mean: float
    mean_low: float
    mean_high: float
    iqm: float
    iqm_low: float
    iqm_high: float
    n_seeds: int
    n_pairs: int
    n_left_out: int


@contextlib.contextmanager
def _seeded_bootstrap(seed: int) -> Iterator[None]:
    """
    rliable's resampling draws from numpy's global generator (``np.random.choice``), whatever ``random_state`` it is
    given: seed that for the block, then restore it, so that a report is reproducible and leaves no trace. rliable
    also hands arch a RandomState, which arch 7 deprecates: a known, harmless warning, silenced here.
    """
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            yield
    finally:
        np.random.set_state(state)


def complete_pairs(matrix: np.ndarray) -> tuple[np.ndarray, int]:
    """
    :param matrix: ``seeds x pairs`` of a metric, NaN where a value is undefined or missing
    :return: the columns (pairs) defined in every seed, and how many were left out
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.ndim != 2:
        raise ValueError(f"Expected a seeds x pairs matrix, got an array of shape {matrix.shape}")
    complete = ~np.isnan(matrix).any(axis=0)
    return matrix[:, complete], int((~complete).sum())


def _check_resamples(resamples: int) -> int:
    if not isinstance(resamples, int | np.integer) or isinstance(resamples, bool) or resamples < 2:
        raise ValueError(f"resamples must be an integer of at least 2, got {resamples!r}")
    return int(resamples)


def _intervals(
    matrix: np.ndarray, func: Callable[[np.ndarray], np.ndarray], seed: int, resamples: int
) -> tuple[np.ndarray, ...]:
    from rliable import library

    with _seeded_bootstrap(seed):
        point, interval = library.get_interval_estimates(
            {"method": matrix},
            func,
            reps=resamples,
            confidence_interval_size=CONFIDENCE,
            random_state=np.random.RandomState(seed),
        )
    return point["method"], interval["method"]


def aggregate(matrix: np.ndarray, seed: int = 0, resamples: int = N_RESAMPLES) -> Aggregate:
    """
    Mean and IQM of a method's metric over its pairs, with stratified-bootstrap confidence intervals over seeds; the
    pairs undefined (NaN) in some seed are left out (``complete_pairs``).

    :param matrix: ``seeds x pairs`` of the metric
    :param seed: seed of the bootstrap, for reproducible reports
    :param resamples: bootstrap resamples of the intervals (rliable recommends at least 2,000)
    """
    from rliable import metrics

    resamples = _check_resamples(resamples)

    matrix, left_out = complete_pairs(matrix)
    n_seeds, n_pairs = matrix.shape
    if n_pairs == 0 or n_seeds == 0:
        return Aggregate(*([math.nan] * 6), n_seeds, 0, left_out)
    point = np.array([metrics.aggregate_mean(matrix), metrics.aggregate_iqm(matrix)])
    if n_seeds < 2:
        return Aggregate(point[0], math.nan, math.nan, point[1], math.nan, math.nan, n_seeds, n_pairs, left_out)
    _, interval = _intervals(
        matrix, lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)]), seed, resamples
    )
    return Aggregate(
        float(point[0]),
        float(interval[0, 0]),
        float(interval[1, 0]),
        float(point[1]),
        float(interval[0, 1]),
        float(interval[1, 1]),
        n_seeds,
        n_pairs,
        left_out,
    )


@dataclass(frozen=True)
class Improvement:
    """``P(X > Y)`` over the pairs both methods have, with its confidence interval (NaN bounds: none)."""

    probability: float
    low: float
    high: float
    n_pairs: int


def probability_of_improvement(
    better: np.ndarray, worse: np.ndarray, seed: int = 0, resamples: int = N_RESAMPLES
) -> Improvement:
    """
    rliable's probability of improvement of one method over another, on the pairs both have defined in every seed.

    :param better: ``seeds x pairs`` of X's metric (e.g. RL²-GA's score)
    :param worse: Y's on the same seeds and pairs (e.g. RL²-default's), NaN where missing
    :param seed: seed of the bootstrap
    :param resamples: bootstrap resamples of the interval
    """
    from rliable import library, metrics

    resamples = _check_resamples(resamples)

    x, y = np.asarray(better, dtype=np.float64), np.asarray(worse, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"Expected two seeds x pairs matrices of one shape, got {x.shape} and {y.shape}")
    if x.size:
        defined = ~(np.isnan(x).any(axis=0) | np.isnan(y).any(axis=0))
        x, y = x[:, defined], y[:, defined]
    if x.size == 0:
        return Improvement(math.nan, math.nan, math.nan, 0)
    probability = float(metrics.probability_of_improvement(x, y))
    if x.shape[0] < 2:
        return Improvement(probability, math.nan, math.nan, x.shape[1])
    with _seeded_bootstrap(seed):
        _, interval = library.get_interval_estimates(
            {"pair": [x, y]},
            metrics.probability_of_improvement,
            reps=resamples,
            confidence_interval_size=CONFIDENCE,
            random_state=np.random.RandomState(seed),
        )
    low, high = np.asarray(interval["pair"]).ravel()
    return Improvement(probability, float(low), float(high), x.shape[1])


def performance_profile(
    matrix: np.ndarray, thresholds: np.ndarray, seed: int = 0, resamples: int = N_RESAMPLES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The fraction of (pair, seed) values above each threshold, with its stratified-bootstrap confidence band; the pairs
    undefined in some seed are left out (``complete_pairs``).

    :param matrix: ``seeds x pairs`` of a method's metric
    :param thresholds: the thresholds (``tau``)
    :param seed: seed of the bootstrap
    :param resamples: bootstrap resamples of the band
    :return: the profile, and the band's lower and upper bounds (NaN with one seed)
    """
    from rliable import library

    resamples = _check_resamples(resamples)

    matrix, _ = complete_pairs(matrix)
    if matrix.size == 0:
        nan = np.full(len(thresholds), math.nan)
        return nan, nan, nan
    profile = np.array([(matrix > tau).mean() for tau in thresholds])
    if matrix.shape[0] < 2:
        nan = np.full(len(thresholds), math.nan)
        return profile, nan, nan
    with _seeded_bootstrap(seed):
        _, bands = library.create_performance_profile({"method": matrix}, thresholds, reps=resamples)
    return profile, bands["method"][0], bands["method"][1]
