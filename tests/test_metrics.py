"""Consistency metrics on hand-made curves, with answers computed by hand."""

import math

import numpy as np
import pytest

from sb3_meta import consistency_rate, consistency_score
from sb3_meta.metrics import (
    LearningCurve,
    fast_without_gain,
    improvement_noise,
    learnt_nothing,
    never_above_init,
    peak_return,
    smooth,
    summarize,
    time_to_peak,
)


def test_smooth_is_a_trailing_window_of_five():
    returns = [0, 10, 20, 30, 40, 50, 60]
    # [0], [0,10], [0,10,20], [0..30], [0..40], [10..50], [20..60]
    expected = [0, 5, 10, 15, 20, 30, 40]
    np.testing.assert_allclose(smooth(returns), expected)
    np.testing.assert_allclose(smooth([3.0]), [3.0])
    np.testing.assert_allclose(smooth([1, 2, 3], window=1), [1, 2, 3])
    with pytest.raises(ValueError, match="window must be at least 1, got 0"):
        smooth([1.0], window=0)


def test_peak_and_time_to_peak_by_hand():
    returns = [0, 10, 20, 30, 40, 50, 60, 70, 60, 60]
    frames = [0, 10, 20, 30, 40, 50, 60, 70, 80, 90]
    curve = LearningCurve(frames, returns)
    smoothed = smooth(returns)
    # Recomputed by hand with windows of five: [30..70]=50, [40,50,60,70,60]=56, [50,60,70,60,60]=60.
    np.testing.assert_allclose(smoothed, [0, 5, 10, 15, 20, 30, 40, 50, 56, 60])
    assert peak_return(curve) == 60.0
    # Threshold 0.98 * 60 = 58.8: first reached at the last evaluation, frame 90 of a budget of 100.
    assert time_to_peak(curve, init_return=0.0, budget=100) == pytest.approx(0.9)


def test_negative_returns_use_the_improvement_not_the_peak():
    # Navigation-like: from -100 up to -10. 0.98 * R = -9.8 is never reached; 98% of the improvement is -11.8.
    returns = [-100, -10, -10, -10, -10, -10, -10, -10, -10]
    curve = LearningCurve(range(0, 90, 10), returns)
    smoothed = smooth(returns)
    # Smoothed: -100, -55, -40, -32.5, -28, -10 (from the sixth evaluation on).
    np.testing.assert_allclose(smoothed[:6], [-100, -55, -40, -32.5, -28, -10])
    assert peak_return(curve) == -10.0
    assert time_to_peak(curve, init_return=-100.0, budget=100) == pytest.approx(0.5)


def test_consistency_score_by_hand():
    scratch = LearningCurve([0, 1, 2], [-100, -20, -20])  # smoothed -100, -60, -46.67 -> R = -46.67
    adapted = LearningCurve([0, 1, 2], [-30, -30, -30])  # R = -30
    r_scratch = (-100 - 20 - 20) / 3
    expected = (-30 - -100) / (r_scratch - -100)
    assert consistency_score(adapted, scratch, init_return=-100.0) == pytest.approx(expected)
    # A flat (in-context) curve and a float return give the same score.
    assert consistency_score(-30.0, scratch, init_return=-100.0) == pytest.approx(expected)
    assert consistency_score(LearningCurve.flat(-30.0, 2), scratch, -100.0) == pytest.approx(expected)
    # Worse than untrained: negative score.
    assert consistency_score(-150.0, scratch, -100.0) < 0


def test_consistency_score_is_nan_when_scratch_learnt_nothing():
    scratch = LearningCurve([0, 1], [5.0, 5.0])
    assert math.isnan(consistency_score(7.0, scratch, init_return=5.0))


def test_rate_is_nan_when_scratch_learnt_nothing():
    # Scratch stays at R_init: t_scratch = 0, which made the rate 0 ("negative transfer"); it is undefined.
    scratch = LearningCurve([0, 50, 100], [5.0, 5.0, 5.0])
    adapted = LearningCurve([0, 50, 100], [5.0, 9.0, 9.0])
    assert math.isnan(consistency_rate(adapted, scratch, init_return=5.0, budget=100))


def test_improvement_within_tolerance_is_learnt_nothing():
    # R_scratch - R_init = 5e-9 gave 0.8 / 5e-9 = 1.6e8. The tolerance is 1e-3 * max(1, |-10|, |-10 + 5e-9|) = 0.01.
    assert math.isnan(consistency_score(-9.2, -10.0 + 5e-9, init_return=-10.0))
    scratch = LearningCurve([0, 50, 100], [-10.0, -10.0 + 5e-9, -10.0 + 5e-9])
    adapted = LearningCurve([0, 50, 100], [-10.0, -9.2, -9.2])
    assert math.isnan(consistency_score(adapted, scratch, -10.0))
    assert math.isnan(consistency_rate(adapted, scratch, -10.0, budget=100))
    assert improvement_noise(-10.0 + 5e-9, -10.0) == pytest.approx(0.01)
    assert learnt_nothing(-10.0 + 5e-9, -10.0)
    # Near 0 (sparse rewards) the tolerance is 1e-3 * 1: 5e-4 is no learning, 2e-3 is.
    assert learnt_nothing(5e-4, 0.0) and not learnt_nothing(2e-3, 0.0)
    assert consistency_score(1e-3, 2e-3, 0.0) == pytest.approx(0.5)


def test_improvement_within_the_init_standard_error_is_learnt_nothing():
    # Smoothed scratch: -10, (-10 - 8.8) / 2 = -9.4, (-10 - 8.8 - 8.8) / 3 = -9.2: an improvement of 0.8.
    frames, returns = [0, 50, 100], [-10.0, -8.8, -8.8]
    adapted = LearningCurve(frames, [-9.6, -9.6, -9.6])
    noisy = LearningCurve(frames, returns, stderrs=[1.0, 0.5, 0.5])  # frame-0 standard error 1.0 > 0.8
    assert improvement_noise(noisy, -10.0) == 1.0 and learnt_nothing(noisy, -10.0)
    assert math.isnan(consistency_score(adapted, noisy, -10.0))
    assert math.isnan(consistency_rate(adapted, noisy, -10.0, budget=100))
    precise = LearningCurve(frames, returns, stderrs=[0.5, 0.5, 0.5])  # 0.8 > 0.5: the baseline learnt
    assert improvement_noise(precise, -10.0) == 0.5
    assert consistency_score(adapted, precise, -10.0) == pytest.approx(0.4 / 0.8)
    # A standard error of 0 (an exactly repeatable evaluation) falls back on the relative tolerance, 1e-3 * 10.
    exact = LearningCurve(frames, returns, stderrs=[0.0, 0.0, 0.0])
    assert improvement_noise(exact, -10.0) == pytest.approx(0.01)
    assert consistency_score(adapted, exact, -10.0) == pytest.approx(0.5)


def test_time_past_the_budget_counts_as_the_budget():
    # The last evaluation lands at frame 1017 of a budget of 1000: t_scratch was 1.017 and the rate 1.017 / 0.01.
    scratch = LearningCurve([0, 500, 1017], [0.0, 0.0, 100.0])  # smoothed 0, 0, 33.3: the peak is the last point
    adapted = LearningCurve([0, 500, 1017], [50.0, 50.0, 50.0])
    assert time_to_peak(scratch, 0.0, budget=1000) == 1.0
    assert consistency_rate(adapted, scratch, 0.0, budget=1000) == pytest.approx(1.0 / 0.01)


def test_flags_by_hand():
    # Never above R_init = -10: flat at it, or below it; one evaluation above it is enough to rise.
    assert never_above_init(LearningCurve([0, 1, 2], [-10.0, -10.0, -10.0]), -10.0)
    assert never_above_init(LearningCurve([0, 1, 2], [-12.0, -10.0, -11.0]), -10.0)
    assert not never_above_init(LearningCurve([0, 1, 2], [-12.0, -9.9, -14.0]), -10.0)
    assert never_above_init(-10.5, -10.0) and not never_above_init(-9.5, -10.0)
    # Score <= 0 with rate > 1, as "score 0.00, rate 75".
    assert fast_without_gain(0.0, 75.0) and fast_without_gain(-0.2, 1.5)
    assert not fast_without_gain(0.1, 75.0) and not fast_without_gain(-0.2, 1.0)
    assert not fast_without_gain(math.nan, 75.0) and not fast_without_gain(0.0, math.nan)


def test_consistency_rate_by_hand():
    budget = 100
    # Scratch reaches its peak at frame 50 (smoothed 0, 10, 20, 30, 40, 60 >= 0.98*60); adapted at once (frame 0).
    scratch = LearningCurve([0, 10, 20, 30, 40, 50], [0, 20, 40, 60, 80, 100])
    smoothed = smooth(scratch.returns)
    np.testing.assert_allclose(smoothed, [0, 10, 20, 30, 40, 60])
    adapted = LearningCurve([0, 10, 20, 30, 40, 50], [90, 90, 90, 90, 90, 90])
    assert time_to_peak(scratch, 0.0, budget) == pytest.approx(0.5)
    assert time_to_peak(adapted, 0.0, budget) == 0.0
    assert consistency_rate(adapted, scratch, 0.0, budget) == pytest.approx(0.5 / 0.01)  # = 50
    # The most it can be: scratch at the budget's end, adapted at once.
    late = LearningCurve([0, 100], [0, 100])
    assert consistency_rate(adapted, late, 0.0, budget) == pytest.approx(100.0)
    # Slower than scratch: rate below 1.
    assert consistency_rate(scratch, adapted, 0.0, budget) == pytest.approx(0.0 / 0.51)


def test_learning_curve_validation_and_round_trip():
    curve = LearningCurve([0, 5], [1.0, 2.0])
    assert LearningCurve.from_dict(curve.to_dict()) == curve
    assert len(curve) == 2
    with_errors = LearningCurve([0, 5], [1.0, 2.0], stderrs=[0.5, 0.25])
    assert with_errors.to_dict()["stderrs"] == [0.5, 0.25] and "stderrs" not in curve.to_dict()
    assert LearningCurve.from_dict(with_errors.to_dict()) == with_errors
    with pytest.raises(ValueError, match="one finite, non-negative value per return"):
        LearningCurve([0, 5], [1.0, 2.0], stderrs=[0.5])
    with pytest.raises(ValueError, match="one finite, non-negative value per return"):
        LearningCurve([0, 5], [1.0, 2.0], stderrs=[0.5, -1.0])
    with pytest.raises(ValueError, match="as many frames as returns"):
        LearningCurve([0, 1], [1.0])
    with pytest.raises(ValueError, match="as many frames as returns"):
        LearningCurve([], [])
    with pytest.raises(ValueError, match="non-decreasing"):
        LearningCurve([5, 1], [0, 0])
    with pytest.raises(ValueError, match="finite"):
        LearningCurve([0, 1], [0, math.nan])
    with pytest.raises(ValueError, match="budget must be positive"):
        time_to_peak(curve, 0.0, 0)


def test_summarize():
    summary = summarize([1.0, 2.0, 3.0, math.nan])
    assert summary.mean == pytest.approx(2.0)
    assert summary.n == 3 and summary.n_undefined == 1
    assert 1.0 <= summary.low <= 2.0 <= summary.high <= 3.0
    single = summarize([4.0])
    assert (single.mean, single.n) == (4.0, 1) and math.isnan(single.low) and math.isnan(single.high)
    empty = summarize([math.nan])
    assert math.isnan(empty.mean) and empty.n_undefined == 1
