"""Aggregates over seeds x pairs with rliable: mean, IQM, stratified-bootstrap intervals, probability of improvement;
and the matrices a study's pair values give them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_meta.consistency.report.render import summary_markdown
from sb3_meta.consistency.report.summary import summary_rows
from sb3_meta.consistency.report.values import PairValue, paired_matrices, value_matrix
from sb3_meta.consistency.study.jobs import Condition
from sb3_meta.metrics import aggregate, complete_pairs, performance_profile, probability_of_improvement

NAV = "sb3_meta/PointNav-v0"
PAIRS = [(Condition(NAV, a), Condition(NAV, b)) for a, b in [("left", "right"), ("right", "left"), ("up", "left")]]


def values(matrix, mode="gradient", rate=1.0, flagged=False):
    """PairValues of a seeds x pairs matrix of scores."""
    return [
        PairValue("rl2", mode, *PAIRS[j], seed, float(score), rate, 0.0, 0.0, 0.0, 1, flagged, False)
        for seed, row in enumerate(matrix)
        for j, score in enumerate(row)
    ]


def test_mean_iqm_and_intervals():
    matrix = np.array([[0.1, 0.5, 0.9], [0.2, 0.6, 1.0], [0.3, 0.4, 0.8], [0.0, 0.7, 1.1]])
    result = aggregate(matrix)
    assert result.mean == pytest.approx(matrix.mean()) and (result.n_seeds, result.n_pairs) == (4, 3)
    middle = np.sort(matrix.ravel())[3:9]  # the IQM drops the lowest and highest quarter of the 12 values
    assert result.iqm == pytest.approx(middle.mean())
    assert result.mean_low < result.mean < result.mean_high and result.iqm_low <= result.iqm <= result.iqm_high
    # Reproducible, and numpy's global generator is left as it was.
    state = np.random.get_state()[1].copy()
    assert aggregate(matrix) == result
    assert np.array_equal(np.random.get_state()[1], state)
    assert aggregate(matrix, seed=1) != result


def test_one_seed_has_no_interval():
    result = aggregate(np.array([[0.2, 0.4, 0.6]]))
    assert result.mean == pytest.approx(0.4) and math.isnan(result.mean_low) and math.isnan(result.iqm_high)


def test_a_pair_undefined_in_one_seed_is_left_out():
    matrix = np.array([[0.1, math.nan, 0.9], [0.2, 0.6, 1.0]])
    kept, left_out = complete_pairs(matrix)
    assert left_out == 1 and kept.tolist() == [[0.1, 0.9], [0.2, 1.0]]
    result = aggregate(matrix)
    assert result.mean == pytest.approx(np.mean([0.1, 0.9, 0.2, 1.0])) and result.n_left_out == 1
    assert math.isnan(aggregate(np.full((2, 3), math.nan)).mean)


def test_not_a_matrix_is_refused():
    with pytest.raises(ValueError, match="seeds x pairs"):
        aggregate(np.ones(3))
    with pytest.raises(ValueError, match="one shape"):
        probability_of_improvement(np.ones((2, 3)), np.ones((2, 2)))


def test_probability_of_improvement():
    better, worse = np.full((3, 3), 0.9), np.full((3, 3), 0.1)
    improvement = probability_of_improvement(better, worse, resamples=200)
    assert improvement.probability == 1.0 and improvement.n_pairs == 3
    assert improvement.low == improvement.high == 1.0  # every resample agrees
    assert probability_of_improvement(better, better.copy(), resamples=200).probability == 0.5
    # A pair undefined on either side is left out of both.
    worse[1, 0] = math.nan
    assert probability_of_improvement(better, worse, resamples=200).n_pairs == 2
    with pytest.raises(ValueError, match="resamples must be an integer of at least 2, got 1"):
        probability_of_improvement(better, worse, resamples=1)


def test_performance_profile():
    matrix = np.array([[0.0, 0.5, 1.0], [0.2, 0.7, 1.2]])
    profile, low, high = performance_profile(matrix, np.array([-1.0, 0.5, 2.0]))
    assert profile.tolist() == [1.0, 0.5, 0.0]  # above 0.5: 0.7, 1.0 and 1.2
    assert np.all(low <= profile + 1e-12) and np.all(profile <= high + 1e-12)


def test_pair_values_as_matrices():
    matrix = np.array([[0.1, 0.5, 0.9], [0.2, 0.6, 1.0]])
    # Seeds in order, pairs in the order of their text, NaN where a value is missing.
    by_text = sorted(range(3), key=lambda j: str(PAIRS[j]))
    assert value_matrix(values(matrix), "score").tolist() == matrix[:, by_text].tolist()
    missing = value_matrix(values(matrix)[:-1], "score")
    assert math.isnan(missing[1, by_text.index(2)])
    # The rate of a flagged pair is left out of the means: NaN in the matrix; its score stays.
    assert np.isnan(value_matrix(values(matrix, flagged=True), "rate")).all()
    assert not np.isnan(value_matrix(values(matrix, flagged=True), "score")).any()
    # Two methods on the seeds and pairs both have.
    first, second = paired_matrices(values(matrix), values(matrix[:1, :2], mode="in_context"), "score")
    assert first.shape == second.shape == (1, 2)
    empty = paired_matrices(values(matrix), [], "score")
    assert empty[0].shape == (0, 0) and math.isnan(probability_of_improvement(*empty).probability)


def test_a_report_written_before_a_seed_ends_says_what_its_means_leave_out():
    # Seed 1 has run two of the three pairs: the means take those two, in both seeds.
    pair_values = values([[0.1, 0.5, 0.9], [0.2, 0.6, math.nan]])
    pair_values = [value for value in pair_values if not (value.seed == 1 and math.isnan(value.score))]
    (score,) = [row for row in summary_rows(pair_values, [("rl2", "gradient")], resamples=50) if row.metric == "score"]
    assert (score.n_seeds, score.n_pairs, score.n_missing, score.n_pairs_in_means) == (2, 3, 1, 2)
    assert score.mean == pytest.approx(np.mean([0.1, 0.5, 0.2, 0.6]))
    text = summary_markdown("study", [score], brief=True)
    assert "Not run yet: pair values (pairs x seeds) of RL²-GA 1 of 6 (its means take 2 pairs)" in text
    whole = summary_rows(values([[0.1, 0.5, 0.9], [0.2, 0.6, 1.0]]), [("rl2", "gradient")], resamples=50)
    assert whole[0].n_missing == 0 and "Not run yet" not in summary_markdown("study", whole, brief=True)
