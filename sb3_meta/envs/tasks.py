"""Task spaces and the named train/test splits of the paper's task suites (paper section 4.1)."""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence

import numpy as np


class TaskSpace(ABC):
    """A set of tasks a meta-env can be set to; each task is a float64 array of shape ``shape``."""

    shape: tuple[int, ...]

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """
        Draw one task.

        :param rng: the random generator to draw with (a meta-env passes its ``np_random``)
        :return: the task, a read-only float64 array of shape ``self.shape``
        """

    @abstractmethod
    def contains(self, task: np.ndarray | Sequence[float]) -> bool:
        """Whether ``task`` lies in this space (up to floating-point tolerance)."""


def _frozen(values: Sequence[float] | np.ndarray) -> np.ndarray:
    # Tasks are shared between a meta-env, its infos and its vectorised twin: read-only keeps them from drifting.
    array = np.array(values, dtype=np.float64)
    array.flags.writeable = False
    return array


class Interval(TaskSpace):
    """
    A scalar task drawn uniformly from ``[low, high]`` (for example a goal velocity).

    :param low: lower end of the interval
    :param high: upper end of the interval
    """

    shape = (1,)

    def __init__(self, low: float, high: float) -> None:
        if not (math.isfinite(low) and math.isfinite(high)) or low > high:
            raise ValueError(f"Interval needs finite low <= high, got [{low}, {high}]")
        self.low, self.high = float(low), float(high)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return _frozen([rng.uniform(self.low, self.high)])

    def contains(self, task: np.ndarray | Sequence[float]) -> bool:
        value = np.asarray(task, dtype=np.float64).reshape(-1)
        return value.shape == (1,) and self.low - 1e-9 <= value[0] <= self.high + 1e-9

    def __repr__(self) -> str:
        return f"Interval([{self.low:g}, {self.high:g}])"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Interval) and (self.low, self.high) == (other.low, other.high)

    def __hash__(self) -> int:
        return hash((Interval, self.low, self.high))


class Arc(TaskSpace):
    """
    A goal position ``(cos(angle), sin(angle))`` on the unit circle, with the angle uniform in ``[low, high]`` radians.

    :param low: first angle of the arc, in radians
    :param high: last angle of the arc, in radians (``high - low`` at most ``2 pi``)
    """

    shape = (2,)

    def __init__(self, low: float, high: float) -> None:
        if not (math.isfinite(low) and math.isfinite(high)) or low > high or high - low > 2 * math.pi + 1e-12:
            raise ValueError(f"Arc needs finite angles with low <= high <= low + 2 pi, got [{low}, {high}]")
        self.low, self.high = float(low), float(high)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        angle = rng.uniform(self.low, self.high)
        return _frozen([math.cos(angle), math.sin(angle)])

    def contains(self, task: np.ndarray | Sequence[float]) -> bool:
        goal = np.asarray(task, dtype=np.float64).reshape(-1)
        if goal.shape != (2,) or abs(math.hypot(goal[0], goal[1]) - 1.0) > 1e-6:
            return False
        # Angle measured from the start of the arc, in [0, 2 pi).
        offset = (math.atan2(goal[1], goal[0]) - self.low) % (2 * math.pi)
        return offset <= self.high - self.low + 1e-9 or offset >= 2 * math.pi - 1e-9

    def __repr__(self) -> str:
        return f"Arc([{self.low / math.pi:g} pi, {self.high / math.pi:g} pi])"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Arc) and (self.low, self.high) == (other.low, other.high)

    def __hash__(self) -> int:
        return hash((Arc, self.low, self.high))


class DiscreteChoice(TaskSpace):
    """
    A scalar task drawn uniformly from a finite set of values (for example a running direction in {-1, +1}).

    :param values: the values to choose from
    """

    shape = (1,)

    def __init__(self, values: Sequence[float]) -> None:
        if len(values) == 0:
            raise ValueError("DiscreteChoice needs at least one value")
        self.values = tuple(float(value) for value in values)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return _frozen([self.values[rng.integers(len(self.values))]])

    def contains(self, task: np.ndarray | Sequence[float]) -> bool:
        value = np.asarray(task, dtype=np.float64).reshape(-1)
        return value.shape == (1,) and any(abs(value[0] - choice) <= 1e-9 for choice in self.values)

    def __repr__(self) -> str:
        return f"DiscreteChoice({list(self.values)})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DiscreteChoice) and self.values == other.values

    def __hash__(self) -> int:
        return hash((DiscreteChoice, self.values))


class GoalSet(TaskSpace):
    """
    A task drawn uniformly from a finite set of task vectors (for example the goals of a Meta-World split).

    :param name: what the set is, for its repr (e.g. ``"reach-v3:train"``)
    :param vectors: ``(n_tasks, task_size)`` the tasks
    """

    def __init__(self, name: str, vectors: np.ndarray | Sequence[Sequence[float]]) -> None:
        array = np.array(vectors, dtype=np.float64)
        if array.ndim != 2 or len(array) == 0 or not np.all(np.isfinite(array)):
            raise ValueError(f"GoalSet needs an (n_tasks, task_size) array of finite tasks, got shape {array.shape}")
        array.flags.writeable = False
        self.name, self.vectors = name, array
        self.shape = (array.shape[1],)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return _frozen(self.vectors[rng.integers(len(self.vectors))])

    def contains(self, task: np.ndarray | Sequence[float]) -> bool:
        value = np.asarray(task, dtype=np.float64).reshape(-1)
        return value.shape == self.shape and bool(np.any(np.all(np.abs(self.vectors - value) <= 1e-9, axis=1)))

    def __repr__(self) -> str:
        return f"GoalSet({self.name}, {len(self.vectors)} tasks)"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, GoalSet) and self.name == other.name and np.array_equal(self.vectors, other.vectors)

    def __hash__(self) -> int:
        return hash((GoalSet, self.name, self.vectors.tobytes()))


_PI = math.pi
#: Goal-angle splits of 2D navigation (paper section 4.1).
NAVIGATION_SPLITS: dict[str, TaskSpace] = {
    "right": Arc(-_PI / 4, _PI / 4),
    "up": Arc(_PI / 4, 3 * _PI / 4),
    "left": Arc(3 * _PI / 4, 5 * _PI / 4),
    "bottom": Arc(5 * _PI / 4, 7 * _PI / 4),
    "all": Arc(0.0, 2 * _PI),
}
#: Goal-velocity splits of cheetah velocity, the paper's six intervals.
VELOCITY_SPLITS: dict[str, TaskSpace] = {f"[{low},{low + 1}]": Interval(low, low + 1) for low in range(-3, 3)}
#: Running-direction splits of cheetah direction and ant direction.
DIRECTION_SPLITS: dict[str, TaskSpace] = {
    "forward": DiscreteChoice([1.0]),
    "backward": DiscreteChoice([-1.0]),
    "both": DiscreteChoice([-1.0, 1.0]),
}

_RANGE = re.compile(r"^\s*\[\s*([-+]?[0-9.eE+-]+)\s*,\s*([-+]?[0-9.eE+-]+)\s*\]\s*$")


def parse_split(
    split: str | TaskSpace,
    named: Mapping[str, TaskSpace],
    range_space: type[Interval] | type[Arc] | None,
    env_name: str,
) -> TaskSpace:
    """
    Turn a split name or explicit range into a task space.

    :param split: a name from ``named``, an explicit range ``"[low,high]"`` (when ``range_space`` is given), or a
        ``TaskSpace`` used as it is
    :param named: the env's named splits
    :param range_space: the task-space class an explicit range builds (``None``: ranges are not accepted)
    :param env_name: the env's name, for error messages
    :return: the task space of the split
    """
    if isinstance(split, TaskSpace):
        return split
    if not isinstance(split, str):
        raise TypeError(f"split must be a str or TaskSpace, got {type(split).__name__} ({split!r})")
    compact = split.replace(" ", "")
    if compact in named:
        return named[compact]
    match = _RANGE.match(split)
    if range_space is not None and match is not None:
        try:
            return range_space(float(match.group(1)), float(match.group(2)))
        except ValueError as error:
            raise ValueError(f"Malformed range split {split!r} for {env_name}: {error}") from None
    accepted = ", ".join(repr(name) for name in named)
    if range_space is not None:
        unit = "radians" if range_space is Arc else "units of the task"
        accepted += f", or an explicit range such as '[0.5,1.5]' ({unit})"
    raise ValueError(f"Unknown split {split!r} for {env_name}; accepted: {accepted}")
