"""``OODCalibration``: the OOD detector of ``mode="auto"`` calibrated on held-in tasks, as a checkpoint stores it."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class OODCalibration:
    """
    The calibration of the OOD detector on held-in tasks, stored on the model (``set_ood_calibration``) as a dict.

    :param algorithm: the algorithm's class name
    :param statistic_names: the algorithm's ``ood_statistic_names``
    :param center: per statistic, the held-in median
    :param scale: per statistic, the held-in robust scale
    :param threshold: the sequential test's threshold on ``D``
    :param false_alarm_rate: the rate it was calibrated for
    :param min_trials: the first trial after which the test may switch
    :param max_trials: trials of the in-context phase
    :param held_in_maxima: per held-in task, the largest ``D`` over the test's trials
    :param env_id: the env of the held-in tasks
    :param split: the split they were drawn from
    :param seed: the seed of the calibration
    """

    algorithm: str
    statistic_names: tuple[str, ...]
    center: tuple[float, ...]
    scale: tuple[float, ...]
    threshold: float
    false_alarm_rate: float
    min_trials: int
    max_trials: int
    held_in_maxima: tuple[float, ...]
    env_id: str
    split: str
    seed: int | None

    def standardize(self, values: np.ndarray) -> np.ndarray:
        """:return: ``(values - center) / scale`` for ``(n_trials, n_statistics)`` values"""
        return (np.asarray(values, dtype=np.float64) - np.array(self.center)) / np.array(self.scale)

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        for key in ("statistic_names", "center", "scale", "held_in_maxima"):
            data[key] = list(data[key])
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> OODCalibration:
        fields = dict(data)
        for key in ("statistic_names", "center", "scale", "held_in_maxima"):
            fields[key] = tuple(fields[key])
        return cls(**fields)
