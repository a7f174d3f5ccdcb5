"""
Distribution shift between a train and a test split, measured without adapting: task-space Wasserstein distances and
VariBAD's negative-ELBO ratio, and their rank correlations with score and rate.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import gymnasium as gym
import numpy as np
import scipy.stats
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist, pdist
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.evaluation import record_trials
from sb3_meta.consistency.study.jobs import Condition
from sb3_meta.envs import Arc, DiscreteChoice, GoalSet, Interval, TaskSpace, unwrapped_meta_env

if TYPE_CHECKING:
    # The learned shift is given its model (the study loads it): these measures import no algorithm.
    from sb3_meta.varibad import VariBAD
    from sb3_meta.varibad.vae import ELBOTerms

#: Goals per arc in the discretised W1 between arcs (``ARC_QUANTILES x ARC_QUANTILES`` assignment, a few ms).
ARC_QUANTILES = 256
#: Trials per split of the learned shift: 10 is the studies' smallest evaluation (``n_eval_trials``).
ELBO_TRIALS = 10


def _mean_abs_linear(start: float, end: float) -> float:
    """The mean of ``|f|`` over ``[0, 1]`` for ``f`` linear from ``start`` to ``end``."""
    if start * end >= 0:
        return (abs(start) + abs(end)) / 2
    return (start * start + end * end) / (2 * (abs(start) + abs(end)))


def _quantile_pieces(space: TaskSpace) -> list[tuple[float, float, float, float]]:
    """The quantile function of a scalar task space as linear pieces ``(u_start, u_end, value_start, value_end)``."""
    if isinstance(space, Interval):
        return [(0.0, 1.0, space.low, space.high)]
    if isinstance(space, DiscreteChoice):
        values, count = sorted(space.values), len(space.values)
        return [(index / count, (index + 1) / count, value, value) for index, value in enumerate(values)]
    raise ValueError(f"{space!r} is not a scalar task space; accepted: Interval, DiscreteChoice")


def _quantile_on(pieces: list[tuple[float, float, float, float]], start: float, end: float) -> tuple[float, float]:
    """The values at ``start`` and ``end`` of the piece that holds ``[start, end]`` (limits from inside)."""
    middle = (start + end) / 2
    u_start, u_end, value_start, value_end = next(piece for piece in pieces if piece[0] <= middle <= piece[1])
    slope = (value_end - value_start) / (u_end - u_start)
    return value_start + slope * (start - u_start), value_start + slope * (end - u_start)


def scalar_wasserstein(train: TaskSpace, test: TaskSpace) -> float:
    """
    Exact ``W1`` between two scalar task spaces: ``integral_0^1 |F_P^-1(u) - F_Q^-1(u)| du``, piece by piece.

    :param train: an ``Interval`` or ``DiscreteChoice``
    :param test: an ``Interval`` or ``DiscreteChoice``
    """
    train_pieces, test_pieces = _quantile_pieces(train), _quantile_pieces(test)
    edges = sorted({edge for piece in train_pieces + test_pieces for edge in piece[:2]})
    total = 0.0
    for start, end in itertools.pairwise(edges):
        train_start, train_end = _quantile_on(train_pieces, start, end)
        test_start, test_end = _quantile_on(test_pieces, start, end)
        total += (end - start) * _mean_abs_linear(train_start - test_start, train_end - test_end)
    return total


def arc_quantiles(space: Arc, n_points: int = ARC_QUANTILES) -> np.ndarray:
    """:return: ``(n_points, 2)`` the goals at the arc's quantiles, angles ``low + (i + 1/2) (high - low) / n``"""
    if n_points < 1:
        raise ValueError(f"n_points must be at least 1, got {n_points}")
    angles = space.low + (np.arange(n_points) + 0.5) * (space.high - space.low) / n_points
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def wasserstein(train: TaskSpace, test: TaskSpace, n_points: int = ARC_QUANTILES) -> float:
    """
    ``W1`` between the task distributions of two splits (the module docstring gives the formulas and accuracy).

    :param train: the train split's task space
    :param test: the test split's task space, of the same kind (both scalar, or both arcs)
    :param n_points: goals per arc in the discretised W1 between arcs
    """
    if isinstance(train, Arc) and isinstance(test, Arc):
        return _assignment_w1(arc_quantiles(train, n_points), arc_quantiles(test, n_points))
    if isinstance(train, GoalSet) and isinstance(test, GoalSet):
        return goal_set_wasserstein(train, test)
    if isinstance(train, Arc | GoalSet) or isinstance(test, Arc | GoalSet):
        raise ValueError(
            f"No common task space for {train!r} and {test!r}: W1 needs two arcs, two goal sets or two scalar spaces"
        )
    return scalar_wasserstein(train, test)


def goal_set_wasserstein(train: GoalSet, test: GoalSet) -> float:
    """
    Exact ``W1`` between two finite task sets of equal weights (Euclidean distance between task vectors: Meta-World's
    goal positions; for ML10 the family index is one coordinate too): the optimal assignment between the sets, each
    repeated to their sizes' least common multiple.

    :param train: the train split's goals
    :param test: the test split's goals, vectors of the same size
    """
    if train.shape != test.shape:
        raise ValueError(f"No common task space for {train!r} and {test!r}: their tasks differ in size")
    size = math.lcm(len(train.vectors), len(test.vectors))
    first = np.repeat(train.vectors, size // len(train.vectors), axis=0)
    second = np.repeat(test.vectors, size // len(test.vectors), axis=0)
    return _assignment_w1(first, second)


def _assignment_w1(first: np.ndarray, second: np.ndarray) -> float:
    """:return: ``W1`` between two equally weighted point sets of one size: the mean cost of their optimal assignment"""
    costs = cdist(first, second)
    rows, columns = linear_sum_assignment(costs)
    return float(costs[rows, columns].mean())


def outside_support(train: TaskSpace, test: TaskSpace, n_points: int = ARC_QUANTILES) -> float:
    """
    The fraction of the test split's tasks outside the train split: exact for a ``DiscreteChoice`` test split, on its
    ``n_points`` quantiles otherwise.

    :param train: the train split's task space
    :param test: the test split's task space
    :param n_points: quantiles of a continuous test split
    """
    if isinstance(test, DiscreteChoice):
        tasks = np.array(test.values)[:, None]
    elif isinstance(test, GoalSet):
        tasks = test.vectors
    elif isinstance(test, Arc):
        tasks = arc_quantiles(test, n_points)
    elif isinstance(test, Interval):
        tasks = (test.low + (np.arange(n_points) + 0.5) * (test.high - test.low) / n_points)[:, None]
    else:
        raise ValueError(f"Unknown task space {test!r}; accepted: Interval, Arc, DiscreteChoice, GoalSet")
    return float(np.mean([not train.contains(task) for task in tasks]))


def diameter(spaces: Sequence[TaskSpace], n_points: int = ARC_QUANTILES) -> float:
    """
    The largest distance between two tasks of the union of ``spaces``: exact for scalar spaces and goal sets, over
    ``n_points + 1`` goals per arc (its ends included) for arcs.

    :param spaces: task spaces of one kind
    :param n_points: intervals of the grid of each arc
    """
    if all(isinstance(space, Arc) for space in spaces):
        angles = [np.linspace(space.low, space.high, n_points + 1) for space in spaces]
        goals = np.concatenate([np.stack([np.cos(a), np.sin(a)], axis=1) for a in angles])
        return float(pdist(goals).max())
    if all(isinstance(space, GoalSet) for space in spaces):
        return float(pdist(np.concatenate([space.vectors for space in spaces])).max())  # type: ignore[attr-defined]
    ends = [value for space in spaces for piece in _quantile_pieces(space) for value in piece[2:]]
    return max(ends) - min(ends)


@functools.cache
def _named_splits(env_id: str, split: str) -> tuple[TaskSpace, ...]:
    # The env of the split: an ML1 env's named splits are its family's.
    env = gym.make(env_id, split=split)
    splits = tuple(unwrapped_meta_env(env).splits.values())
    env.close()
    return splits


class TaskShift(NamedTuple):
    """The task-space shift of a train -> test pair (module docstring); NaN across envs."""

    wasserstein: float
    normalised: float
    outside_support: float


def task_shift(train: Condition, test: Condition) -> TaskShift:
    """
    The task-space shift from a train condition to a test condition: ``W1``, ``W1`` over the diameter of the env's
    named splits, and the fraction of test tasks outside the train split.

    :param train: the meta-training condition
    :param test: the test condition
    :return: the three values; NaN when the conditions are of different envs
    """
    if train.env_id != test.env_id:
        return TaskShift(math.nan, math.nan, math.nan)
    train_space, test_space = train.task_space(), test.task_space()
    distance = wasserstein(train_space, test_space)
    scale = diameter(_named_splits(train.env_id, train.split))
    return TaskShift(distance, distance / scale, outside_support(train_space, test_space))


class ELBOShift(NamedTuple):
    """
    The learned shift of a train -> test pair: the mean negative ELBO and reward-reconstruction term of a
    meta-trained VariBAD on trials of each split.
    """

    train_loss: float
    test_loss: float
    train_reward_error: float
    test_reward_error: float

    @property
    def elbo_ratio(self) -> float:
        """Test over train negative ELBO: 1 when the test tasks are as well explained as the training tasks."""
        return self.test_loss / self.train_loss

    @property
    def reward_error_ratio(self) -> float:
        """Test over train reward-reconstruction error."""
        return self.test_reward_error / self.train_reward_error


def elbo_shifts(
    model: VariBAD,
    train_env: VecEnv,
    test_envs: Sequence[VecEnv],
    n_trials: int = ELBO_TRIALS,
    seed: int = 0,
) -> list[ELBOShift]:
    """
    The learned shift (module docstring) to each test split: the meta-trained agent runs ``n_trials`` trials on the
    train split and on each test split, on common random numbers from ``seed``, and its VAE scores them
    (``VariBAD.trial_elbo``). A test env equal to the train env gives ratios of exactly 1.

    :param model: a VariBAD meta-trained on the train split
    :param train_env: a VecEnv of trials of the train split
    :param test_envs: VecEnvs of trials of the test splits (the model's observation and action spaces)
    :param n_trials: trials per split
    :param seed: seed of the trials and of the ELBO's samples
    :return: one ``ELBOShift`` per test env
    """

    def loss(env: VecEnv) -> ELBOTerms:
        record = record_trials(model, env, n_trials, seed)
        return model.trial_elbo(record.observations, record.inner_terminals, seed=seed)

    train = loss(train_env)
    shifts = []
    for test_env in test_envs:
        test = loss(test_env)
        losses = (train.loss, test.loss, train.reward_reconstruction, test.reward_reconstruction)
        shifts.append(ELBOShift(*(float(value) for value in losses)))
    return shifts


class Correlation(NamedTuple):
    """Spearman's rank correlation ``rho`` with its two-sided p-value over the ``n`` pairs where both are defined."""

    rho: float
    p_value: float
    n: int


def spearman(shift: Sequence[float], metric: Sequence[float]) -> Correlation:
    """
    Spearman's rank correlation of a metric with a shift measure, over the pairs where both are defined (not NaN).

    :param shift: the shift of each pair
    :param metric: the metric of each pair (score or rate)
    :return: ``rho``, its p-value and ``n``; NaN ``rho`` and p-value with fewer than 3 defined pairs or when either
        side is constant over them (no ranks to correlate)
    """
    x, y = np.asarray(shift, dtype=np.float64), np.asarray(metric, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"shift and metric need one value per pair, got shapes {x.shape} and {y.shape}")
    defined = ~(np.isnan(x) | np.isnan(y))
    x, y, n = x[defined], y[defined], int(defined.sum())
    if n < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return Correlation(math.nan, math.nan, n)
    result = scipy.stats.spearmanr(x, y)
    return Correlation(float(result.statistic), float(result.pvalue), n)
