"""
Aggregates of consistency over a study's OOD pairs with rliable's intervals (Agarwal et al. 2021): means, IQM,
probability of improvement, performance profiles.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from sb3_meta.consistency.values import PairValue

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


def _matrix(values: Sequence[PairValue], seeds: Sequence[int], pairs: Sequence[tuple], metric: str) -> np.ndarray:
    """``seeds x pairs`` of the metric as the means take it (``PairValue.averaged``); NaN where a value is missing."""
    lookup = {(value.seed, value.train, value.test): value.averaged(metric) for value in values}
    return np.array([[lookup.get((seed, *pair), math.nan) for pair in pairs] for seed in seeds], dtype=np.float64)


def value_matrix(values: Sequence[PairValue], metric: str) -> tuple[np.ndarray, int]:
    """
    The ``seeds x pairs`` matrix of a metric as the aggregates take it, without the pairs that are undefined (NaN) or
    missing in some seed.

    :param values: the OOD pair values of one method
    :param metric: ``"score"`` or ``"rate"``
    :return: the matrix, and how many pairs were left out
    """
    seeds = sorted({value.seed for value in values})
    pairs = sorted({(value.train, value.test) for value in values}, key=str)
    matrix = _matrix(values, seeds, pairs, metric)
    complete = ~np.isnan(matrix).any(axis=0)
    return matrix[:, complete], int((~complete).sum())


def _intervals(matrix: np.ndarray, func: Callable[[np.ndarray], np.ndarray], seed: int) -> tuple[np.ndarray, ...]:
    from rliable import library

    with _seeded_bootstrap(seed):
        point, interval = library.get_interval_estimates(
            {"method": matrix},
            func,
            reps=N_RESAMPLES,
            confidence_interval_size=CONFIDENCE,
            random_state=np.random.RandomState(seed),
        )
    return point["method"], interval["method"]


def aggregate(values: Sequence[PairValue], metric: str, seed: int = 0) -> Aggregate:
    """
    Mean and IQM of a method's metric over its OOD pairs, with stratified-bootstrap confidence intervals over seeds.

    :param values: the OOD pair values of one method
    :param metric: ``"score"`` or ``"rate"``
    :param seed: seed of the bootstrap, for reproducible reports
    """
    from rliable import metrics

    matrix, left_out = value_matrix(values, metric)
    n_seeds, n_pairs = matrix.shape
    if n_pairs == 0 or n_seeds == 0:
        return Aggregate(*([math.nan] * 6), n_seeds, 0, left_out)
    point = np.array([metrics.aggregate_mean(matrix), metrics.aggregate_iqm(matrix)])
    if n_seeds < 2:
        return Aggregate(point[0], math.nan, math.nan, point[1], math.nan, math.nan, n_seeds, n_pairs, left_out)
    _, interval = _intervals(matrix, lambda x: np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)]), seed)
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
    better: Sequence[PairValue], worse: Sequence[PairValue], metric: str = "score", seed: int = 0
) -> Improvement:
    """
    rliable's probability of improvement of one method over another, on the seeds and pairs both have defined.

    :param better: the OOD pair values of X (e.g. RL²-GA)
    :param worse: those of Y (e.g. RL²-default)
    :param metric: the metric compared
    :param seed: seed of the bootstrap
    """
    from rliable import library, metrics

    seeds = sorted({v.seed for v in better} & {v.seed for v in worse})
    pairs = sorted({(v.train, v.test) for v in better} & {(v.train, v.test) for v in worse}, key=str)
    x, y = _matrix(better, seeds, pairs, metric), _matrix(worse, seeds, pairs, metric)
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
            reps=N_RESAMPLES,
            confidence_interval_size=CONFIDENCE,
            random_state=np.random.RandomState(seed),
        )
    low, high = np.asarray(interval["pair"]).ravel()
    return Improvement(probability, float(low), float(high), x.shape[1])


def performance_profile(
    values: Sequence[PairValue], thresholds: np.ndarray, metric: str = "score", seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    The fraction of (pair, seed) values above each threshold, with its stratified-bootstrap confidence band.

    :param values: the OOD pair values of one method
    :param thresholds: the thresholds (``tau``)
    :param metric: the metric
    :param seed: seed of the bootstrap
    :return: the profile, and the band's lower and upper bounds (NaN with one seed)
    """
    from rliable import library

    matrix, _ = value_matrix(values, metric)
    if matrix.size == 0:
        nan = np.full(len(thresholds), math.nan)
        return nan, nan, nan
    profile = np.array([(matrix > tau).mean() for tau in thresholds])
    if matrix.shape[0] < 2:
        nan = np.full(len(thresholds), math.nan)
        return profile, nan, nan
    with _seeded_bootstrap(seed):
        _, bands = library.create_performance_profile({"method": matrix}, thresholds, reps=N_RESAMPLES)
    return profile, bands["method"][0], bands["method"][1]
