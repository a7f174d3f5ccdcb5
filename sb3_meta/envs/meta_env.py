"""The meta-env protocol: a gymnasium env with a task space, a current task, and a task drawn at every reset."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from sb3_meta.envs.tasks import Arc, Interval, TaskSpace, _frozen, parse_split

#: ``reset(options={KEEP_TASK: True})`` starts a new episode on the current task (used inside a trial).
KEEP_TASK = "keep_task"


class MetaEnv:
    """
    Mixin for gymnasium envs whose reward or dynamics depend on a task.

    The task is drawn from ``task_space`` (the env's split) at every ``reset()``, unless the env is pinned to one task
    (``task=`` at construction or ``fix_task()``), or ``reset(options={"keep_task": True})`` is used.
    ``info["task"]`` carries the task at reset and at every step.

    Subclasses set ``splits`` (named task spaces) and ``range_space`` (the class an explicit ``"[low,high]"`` split
    builds, or ``None``), call ``_init_task()`` in ``__init__`` and ``_reset_task()`` in ``reset()``.
    """

    splits: ClassVar[dict[str, TaskSpace]] = {}
    range_space: ClassVar[type[Interval] | type[Arc] | None] = None
    np_random: np.random.Generator

    def _init_task(self, split: str | TaskSpace, task: np.ndarray | Sequence[float] | None) -> None:
        self.split = split if isinstance(split, str) else repr(split)
        self.task_space = parse_split(split, self.splits, self.range_space, type(self).__name__)
        self._fixed_task = None if task is None else self._check_task(task)
        # Until the first reset the task is the fixed one or the split's first sample from a fixed generator, so
        # that a freshly made env is well defined.
        first = self._fixed_task if self._fixed_task is not None else self.task_space.sample(np.random.default_rng(0))
        self._task = first

    def _check_task(self, task: np.ndarray | Sequence[float]) -> np.ndarray:
        array = np.asarray(task, dtype=np.float64).reshape(-1)
        if array.shape != self.task_space.shape or not np.all(np.isfinite(array)):
            raise ValueError(
                f"Task {task!r} for {type(self).__name__} must be {self.task_space.shape[0]} finite number(s), "
                f"as drawn from {self.task_space!r}"
            )
        return _frozen(array)

    def _reset_task(self, options: dict[str, Any] | None) -> None:
        if options and options.get(KEEP_TASK):
            return
        self._task = self._fixed_task if self._fixed_task is not None else self.task_space.sample(self.np_random)

    def get_task(self) -> np.ndarray:
        """:return: the current task (read-only float64 array)"""
        return self._task

    def set_task(self, task: np.ndarray | Sequence[float]) -> None:
        """
        Set the current task, effective at once; the next ``reset()`` draws again unless the env is pinned.
        Tasks outside the split are allowed: that is what out-of-distribution evaluation needs.

        :param task: the task, shaped as ``task_space.shape``
        """
        self._task = self._check_task(task)

    def fix_task(self, task: np.ndarray | Sequence[float] | None) -> None:
        """
        Pin the env to one task for every following reset (a single-task env), or unpin it with ``None``.

        :param task: the task to keep, or ``None`` to draw from the split again
        """
        self._fixed_task = None if task is None else self._check_task(task)
        if self._fixed_task is not None:
            self._task = self._fixed_task

    @property
    def fixed_task(self) -> np.ndarray | None:
        """The pinned task, or ``None`` when a task is drawn from the split at every reset."""
        return self._fixed_task
