"""Aggregates over OOD pairs with rliable: mean, IQM, stratified-bootstrap intervals, probability of improvement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb3_meta.consistency.aggregates import aggregate, performance_profile, probability_of_improvement, value_matrix
from sb3_meta.consistency.jobs import Condition
from sb3_meta.consistency.values import PairValue

NAV = "sb3_meta/PointNav-v0"
PAIRS = [(Condition(NAV, a), Condition(NAV, b)) for a, b in [("left", "right"), ("right", "left"), ("up", "left")]]


def values(matrix, mode="gradient", rate=1.0):
    """PairValues of a seeds x pairs matrix of scores."""
    return [
        PairValue("rl2", mode, *PAIRS[j], seed, float(score), rate, 0.0, 0.0, 0.0, 1, False, False)
        for seed, row in enumerate(matrix)
        for j, score in enumerate(row)
    ]


def test_mean_iqm_and_intervals():
    matrix = np.array([[0.1, 0.5, 0.9], [0.2, 0.6, 1.0], [0.3, 0.4, 0.8], [0.0, 0.7, 1.1]])
    result = aggregate(values(matrix), "score")
    assert result.mean == pytest.approx(matrix.mean()) and (result.n_seeds, result.n_pairs) == (4, 3)
    middle = np.sort(matrix.ravel())[3:9]  # the IQM drops the lowest and highest quarter of the 12 values
    assert result.iqm == pytest.approx(middle.mean())
    assert result.mean_low < result.mean < result.mean_high and result.iqm_low <= result.iqm <= result.iqm_high
    # Reproducible, and numpy's global generator is left as it was.
    state = np.random.get_state()[1].copy()
    assert aggregate(values(matrix), "score") == result
    assert np.array_equal(np.random.get_state()[1], state)


def test_one_seed_has_no_interval():
    result = aggregate(values([[0.2, 0.4, 0.6]]), "score")
    assert result.mean == pytest.approx(0.4) and math.isnan(result.mean_low) and math.isnan(result.iqm_high)


def test_a_pair_undefined_in_one_seed_is_left_out():
    matrix = np.array([[0.1, math.nan, 0.9], [0.2, 0.6, 1.0]])
    kept, left_out = value_matrix(values(matrix), "score")
    assert left_out == 1 and kept.shape == (2, 2)
    result = aggregate(values(matrix), "score")
    assert result.mean == pytest.approx(np.mean([0.1, 0.9, 0.2, 1.0])) and result.n_left_out == 1


def test_probability_of_improvement():
    better = values(np.full((3, 3), 0.9))
    worse = values(np.full((3, 3), 0.1), mode="in_context")
    improvement = probability_of_improvement(better, worse)
    assert improvement.probability == 1.0 and improvement.n_pairs == 3
    same = probability_of_improvement(better, values(np.full((3, 3), 0.9), mode="in_context"))
    assert same.probability == 0.5


def test_performance_profile():
    matrix = np.array([[0.0, 0.5, 1.0], [0.2, 0.7, 1.2]])
    profile, low, high = performance_profile(values(matrix), np.array([-1.0, 0.5, 2.0]))
    assert profile.tolist() == [1.0, 0.5, 0.0]  # above 0.5: 0.7, 1.0 and 1.2
    assert np.all(low <= profile + 1e-12) and np.all(profile <= high + 1e-12)
