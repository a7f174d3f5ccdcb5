"""``Adaptable``: what ``adapt_ood`` and its callbacks need of a model."""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.adaptation.calibration import OODCalibration
from sb3_meta.common.evaluation import Evaluation, OODStatistics


class Adaptable(Protocol):
    """
    What ``adapt_ood`` and its callbacks need of a model: an SB3 algorithm (its spaces and seeding) with the hooks of
    ``MetaAlgorithmMixin``, whose docstrings say what each must do.
    """

    adaptation_modes: ClassVar[tuple[str, ...]]
    observation_space: spaces.Space
    action_space: spaces.Space
    n_envs: int

    ood_statistic_names: ClassVar[tuple[str, ...]]

    @property
    def meta_env(self) -> dict[str, Any] | None: ...

    @property
    def ood_calibration(self) -> dict[str, Any] | None: ...

    def set_ood_calibration(self, calibration: OODCalibration | None) -> None: ...

    def ood_statistics(self, env: VecEnv, n_trials: int, seed: int | None = None) -> OODStatistics: ...

    def set_random_seed(self, seed: int | None = None) -> None: ...

    def prepare_adaptation(self, env: VecEnv, mode: str) -> None: ...

    def adaptation_learn(
        self,
        total_timesteps: int,
        callback: list[BaseCallback],
        progress_bar: bool,
        mode: str,
        reset_num_timesteps: bool = True,
    ) -> None: ...

    def evaluate_return(
        self, env: VecEnv, n_eval_trials: int, meta_test: bool = True, seed: int | None = None
    ) -> Evaluation: ...
