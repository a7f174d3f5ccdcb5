"""
Practical-consistency metrics: consistency score and rate (paper section 3.1 and appendix A), pure functions of
learning curves.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import NamedTuple

import numpy as np

from sb3_meta.metrics.curves import LEARNT_NOTHING_TOLERANCE, LearningCurve, within_noise

#: Length of the trailing moving average (paper appendix A).
SMOOTHING_WINDOW = 5
#: Fraction of the improvement that counts as having reached the peak (paper appendix A).
PEAK_FRACTION = 0.98
#: Added to the adapted time so that the rate stays finite (paper figure 5: "the maximal rate is 100").
RATE_EPSILON = 0.01


def smooth(returns: Sequence[float], window: int = SMOOTHING_WINDOW) -> np.ndarray:
    """
    Trailing moving average: ``smoothed[i] = mean(returns[max(0, i - window + 1) : i + 1])``.

    :param returns: the returns, in evaluation order
    :param window: number of evaluations averaged (fewer at the start)
    """
    if window < 1:
        raise ValueError(f"window must be at least 1, got {window}")
    values = np.asarray(returns, dtype=np.float64)
    sums = np.cumsum(np.concatenate([[0.0], values]))
    stop = np.arange(1, len(values) + 1)
    start = np.maximum(0, stop - window)
    return (sums[stop] - sums[start]) / (stop - start)


def peak_return(curve: LearningCurve) -> float:
    """``R``: the maximum of the smoothed curve."""
    return float(np.max(smooth(curve.returns)))


def time_to_peak(curve: LearningCurve, init_return: float, budget: float) -> float:
    """
    ``t``: the fraction of the budget spent before the smoothed curve first reaches
    ``R_init + 0.98 * (R - R_init)``, at most 1 (frames past the budget count as the budget).

    :param curve: the learning curve
    :param init_return: ``R_init``, the evaluation return of the untrained policy
    :param budget: ``F``, the frame budget of the curve
    """
    if budget <= 0:
        raise ValueError(f"budget must be positive, got {budget}")
    smoothed = smooth(curve.returns)
    peak = float(np.max(smoothed))
    threshold = init_return + PEAK_FRACTION * (peak - init_return)
    # With peak >= threshold the last comparison guards against rounding: the maximum itself always qualifies.
    first = int(np.argmax((smoothed >= threshold) | (smoothed == peak)))
    return min(1.0, curve.frames[first] / budget)


def _peak(curve_or_return: LearningCurve | float) -> float:
    return peak_return(curve_or_return) if isinstance(curve_or_return, LearningCurve) else float(curve_or_return)


def improvement_noise(scratch: LearningCurve | float, init_return: float) -> float:
    """
    The largest ``R_scratch - R_init`` that still means "learnt nothing": the standard error of the baseline's frame-0
    evaluation when its curve carries one, but at least ``LEARNT_NOTHING_TOLERANCE * max(1, |R_init|, |R_scratch|)``.

    :param scratch: the baseline's curve (its ``stderrs[0]`` is the noise of ``R_init``), or its peak return
    :param init_return: ``R_init``
    """
    peak = _peak(scratch)
    tolerance = LEARNT_NOTHING_TOLERANCE * max(1.0, abs(init_return), abs(peak))
    stderrs = scratch.stderrs if isinstance(scratch, LearningCurve) else None
    return tolerance if stderrs is None else max(stderrs[0], tolerance)


def learnt_nothing(scratch: LearningCurve | float, init_return: float) -> bool:
    """
    Whether the baseline's improvement ``R_scratch - R_init`` is within the evaluation noise (``improvement_noise``):
    score and rate are then undefined.

    :param scratch: the baseline's curve, or its peak return
    :param init_return: ``R_init``
    """
    peak = _peak(scratch)
    stderrs = scratch.stderrs if isinstance(scratch, LearningCurve) else None
    return within_noise(peak - init_return, init_return, peak, None if stderrs is None else stderrs[0])


def consistency_score(adapted: LearningCurve | float, scratch: LearningCurve | float, init_return: float) -> float:
    """
    ``(R_adapted - R_init) / (R_scratch - R_init)``: how close adaptation gets to learning from scratch.

    :param adapted: the adaptation curve, or the return of in-context adaptation (a flat curve)
    :param scratch: the baseline learnt from scratch with the same components and budget (single task: the expert on
        the test task; multi-task: meta-learning on the test split), or its peak return
    :param init_return: ``R_init``, the evaluation return of the untrained policy on the test task(s)
    :return: the score; NaN when the baseline learnt nothing (``learnt_nothing``: the score is undefined)
    """
    if learnt_nothing(scratch, init_return):
        return math.nan
    return (_peak(adapted) - init_return) / (_peak(scratch) - init_return)


def consistency_rate(adapted: LearningCurve, scratch: LearningCurve, init_return: float, budget: float) -> float:
    """
    ``t_scratch / (t_adapted + 0.01)``: how much faster than from scratch adaptation reaches its peak (at most 100).

    :param adapted: the adaptation curve
    :param scratch: the from-scratch baseline's curve
    :param init_return: ``R_init``, the evaluation return of the untrained policy
    :param budget: ``F``, the frame budget both curves were given
    :return: the rate; NaN when the baseline learnt nothing (``learnt_nothing``), as the score
    """
    if learnt_nothing(scratch, init_return):
        return math.nan
    return time_to_peak(scratch, init_return, budget) / (time_to_peak(adapted, init_return, budget) + RATE_EPSILON)


def never_above_init(adapted: LearningCurve | float, init_return: float) -> bool:
    """
    Whether no evaluation of the adapted curve exceeds ``R_init``: such a curve "peaks" at once, so its rate would
    read as fast adaptation where nothing was adapted.

    :param adapted: the adaptation curve, or the return of in-context adaptation
    :param init_return: ``R_init``
    """
    returns = adapted.returns if isinstance(adapted, LearningCurve) else (float(adapted),)
    return max(returns) <= init_return


def fast_without_gain(score: float, rate: float) -> bool:
    """
    Whether a pair has ``score <= 0`` but ``rate > 1``: a curve that peaks early because it then falls. False when
    either is NaN.

    :param score: the consistency score
    :param rate: the consistency rate
    """
    return score <= 0 and rate > 1


class Summary(NamedTuple):
    """Mean over seeds (or pairs) with a bootstrap confidence interval; undefined (NaN) values are counted apart."""

    mean: float
    low: float
    high: float
    n: int
    n_undefined: int


def summarize(values: Iterable[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0) -> Summary:
    """
    Mean of the defined values with a percentile-bootstrap interval; a single value has no interval (NaN bounds, shown
    as "n/a"), never a zero-width one.

    :param values: per-seed (or per-pair) values; NaN marks an undefined one and is left out of the mean
    :param confidence: width of the interval
    :param n_resamples: bootstrap resamples
    :param seed: seed of the resampling, for reproducible reports
    """
    array = np.asarray(list(values), dtype=np.float64)
    defined = array[~np.isnan(array)]
    n_undefined = int(array.size - defined.size)
    if defined.size == 0:
        return Summary(math.nan, math.nan, math.nan, 0, n_undefined)
    mean = float(defined.mean())
    if defined.size == 1:
        return Summary(mean, math.nan, math.nan, 1, n_undefined)
    rng = np.random.default_rng(seed)
    means = rng.choice(defined, size=(n_resamples, defined.size), replace=True).mean(axis=1)
    alpha = (1.0 - confidence) / 2
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return Summary(mean, float(low), float(high), int(defined.size), n_undefined)
