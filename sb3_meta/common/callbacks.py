"""``TrialLoggerCallback``: the trial return and the return of each episode index within a trial, in SB3's logger."""

from __future__ import annotations

from collections import deque

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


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
