"""
Callbacks every algorithm shares: ``TrialLoggerCallback`` (trial returns in SB3's logger) and ``CheckFinite`` (an
error when training turns non-finite).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback


class NonFiniteError(FloatingPointError):
    """Training turned non-finite: the message names the quantity (a loss, a parameter or its gradient) and frame."""


class CheckFinite(BaseCallback):
    """
    Stop training with ``NonFiniteError`` as soon as an update leaves a non-finite training loss (the ``train/``
    losses of SB3's logger; not ``explained_variance``, NaN whenever the returns are constant), parameter or gradient
    of the policy (the VAE included): checked after each update, at the start of the next rollout, and at the end of
    training. A diverged run fails where it diverged, instead of producing a curve of NaN that a report would average.

    :param verbose: verbosity level
    """

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        self.check()

    def _on_training_end(self) -> None:
        self.check()

    def check(self) -> None:
        """Raise ``NonFiniteError`` naming the first non-finite quantity and the frame."""
        frame = self.model.num_timesteps
        for key, value in self.model.logger.name_to_value.items():
            loss = key.startswith("train/") and "loss" in key
            if loss and isinstance(value, int | float) and not math.isfinite(value):
                raise NonFiniteError(f"The training loss {key} is {value} at frame {frame}")
        parameters = [(name, p) for name, p in self.model.policy.named_parameters()]
        for what, tensors in (
            ("parameter", [(name, p.detach()) for name, p in parameters]),
            ("gradient of", [(name, p.grad) for name, p in parameters if p.grad is not None]),
        ):
            # One check of all tensors at once; the culprit is looked for only when there is one.
            if tensors and not th.isfinite(th.cat([tensor.reshape(-1) for _, tensor in tensors])).all():
                name = next(name for name, tensor in tensors if not th.isfinite(tensor).all())
                raise NonFiniteError(f"The {what} {name} is non-finite at frame {frame}")


class TrialLoggerCallback(BaseCallback):
    """
    Record the mean trial return and the mean return of each episode index within a trial.

    :param stats_window_size: trials to average over (``None``: the model's ``_stats_window_size``)
    :param verbose: verbosity level
    """

    def __init__(self, stats_window_size: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.stats_window_size = stats_window_size
        self.trial_returns: deque[list[float]] = deque()

    def _init_callback(self) -> None:
        window = self.stats_window_size or getattr(self.model, "_stats_window_size", 100)
        self.trial_returns = deque(self.trial_returns, maxlen=window)

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            returns = info.get("trial_episode_returns")
            if returns is not None:
                self.trial_returns.append(returns)
        return True

    def _on_rollout_end(self) -> None:
        if not self.trial_returns:
            return
        n_episodes = min(len(returns) for returns in self.trial_returns)
        per_episode = np.array([returns[:n_episodes] for returns in self.trial_returns])  # (n_trials, n_episodes)
        self.logger.record("rollout/trial_return_mean", float(np.mean([sum(r) for r in self.trial_returns])))
        for index, value in enumerate(per_episode.mean(axis=0)):
            self.logger.record(f"rollout/episode_{index}_return_mean", float(value))
