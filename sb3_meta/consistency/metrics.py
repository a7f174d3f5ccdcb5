"""Practical-consistency metrics: consistency score and rate (paper section 3.1 and appendix A, DESIGN.md section 6).

A learning curve is evaluated from frame 0 to the budget ``F``. Every metric first smooths it with a trailing moving
average over the last ``SMOOTHING_WINDOW`` evaluations (fewer at the start)::

    smoothed[i] = mean(returns[max(0, i - 4) : i + 1])
    R = max(smoothed)                                              # peak return
    t = frames[i] / F  for the first i with  smoothed[i] >= R_init + 0.98 * (R - R_init)

The paper writes the threshold as ``0.98 * R``; that is the same when ``R_init = 0`` and is never reached when
returns are negative (as in navigation), so the threshold is 98% of the improvement over the untrained policy.

    score = (R_adapted - R_init) / (R_scratch - R_init)
    rate  = t_scratch / (t_adapted + 0.01)                         # at most 100
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

#: Length of the trailing moving average (paper appendix A).
SMOOTHING_WINDOW = 5
#: Fraction of the improvement that counts as having reached the peak (paper appendix A).
PEAK_FRACTION = 0.98
#: Added to the adapted time so that the rate stays finite (paper figure 5: "the maximal rate is 100").
RATE_EPSILON = 0.01


@dataclass(frozen=True)
class LearningCurve:
    """
    Evaluation returns along training: ``returns[i]`` was measured after ``frames[i]`` frames.

    :param frames: frames of training before each evaluation, non-decreasing, starting at the first evaluation
    :param returns: evaluation return at each of those frames
    """

    frames: tuple[float, ...]
    returns: tuple[float, ...]

    def __init__(self, frames: Iterable[float], returns: Iterable[float]) -> None:
        frames_t, returns_t = tuple(float(f) for f in frames), tuple(float(r) for r in returns)
        if len(frames_t) == 0 or len(frames_t) != len(returns_t):
            raise ValueError(
                f"A learning curve needs as many frames as returns, at least one; got {len(frames_t)} frames "
                f"and {len(returns_t)} returns"
            )
        if any(later < earlier for earlier, later in itertools.pairwise(frames_t)):
            raise ValueError(f"Learning-curve frames must be non-decreasing, got {list(frames_t)}")
        if not all(math.isfinite(value) for value in frames_t + returns_t):
            raise ValueError("Learning-curve frames and returns must be finite")
        object.__setattr__(self, "frames", frames_t)
        object.__setattr__(self, "returns", returns_t)

    @classmethod
    def flat(cls, value: float, budget: float) -> LearningCurve:
        """The curve of an agent that does not learn (in-context adaptation): ``value`` at frame 0 and at ``budget``."""
        return cls([0.0, budget], [value, value])

    def to_dict(self) -> dict[str, list[float]]:
        return {"frames": list(self.frames), "returns": list(self.returns)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearningCurve:
        return cls(data["frames"], data["returns"])

    def __len__(self) -> int:
        return len(self.frames)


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
    ``R_init + 0.98 * (R - R_init)``.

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
    return curve.frames[first] / budget


def _peak(curve_or_return: LearningCurve | float) -> float:
    return peak_return(curve_or_return) if isinstance(curve_or_return, LearningCurve) else float(curve_or_return)


def consistency_score(adapted: LearningCurve | float, scratch: LearningCurve | float, init_return: float) -> float:
    """
    ``(R_adapted - R_init) / (R_scratch - R_init)``: how close adaptation gets to learning from scratch.

    :param adapted: the adaptation curve, or the return of in-context adaptation (a flat curve)
    :param scratch: the baseline learnt from scratch with the same components and budget (single task: the expert on
        the test task; multi-task: meta-learning on the test split), or its peak return
    :param init_return: ``R_init``, the evaluation return of the untrained policy on the test task(s)
    :return: the score; NaN when ``R_scratch == R_init`` (the baseline learnt nothing, the score is undefined)
    """
    denominator = _peak(scratch) - init_return
    if denominator == 0:
        return math.nan
    return (_peak(adapted) - init_return) / denominator


def consistency_rate(adapted: LearningCurve, scratch: LearningCurve, init_return: float, budget: float) -> float:
    """
    ``t_scratch / (t_adapted + 0.01)``: how much faster than from scratch adaptation reaches its peak (at most 100).

    :param adapted: the adaptation curve
    :param scratch: the from-scratch baseline's curve
    :param init_return: ``R_init``, the evaluation return of the untrained policy
    :param budget: ``F``, the frame budget both curves were given
    """
    return time_to_peak(scratch, init_return, budget) / (time_to_peak(adapted, init_return, budget) + RATE_EPSILON)


class Summary(NamedTuple):
    """Mean over seeds (or pairs) with a bootstrap confidence interval; undefined (NaN) values are counted apart."""

    mean: float
    low: float
    high: float
    n: int
    n_undefined: int


def summarize(values: Iterable[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0) -> Summary:
    """
    Mean of the defined values with a percentile-bootstrap interval.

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
        return Summary(mean, mean, mean, 1, n_undefined)
    rng = np.random.default_rng(seed)
    means = rng.choice(defined, size=(n_resamples, defined.size), replace=True).mean(axis=1)
    alpha = (1.0 - confidence) / 2
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return Summary(mean, float(low), float(high), int(defined.size), n_undefined)
