"""
``ReturnScaler``: rewards of the RL loss divided by the running deviation of the discounted return, as the VariBAD
reference code does for RL² and VariBAD.
"""

from __future__ import annotations

import numpy as np


class ReturnScaler:
    """
    Divide rewards by the running standard deviation of the discounted return, then clip them.

    :param gamma: discount of the return whose deviation is tracked
    :param clip: rewards are clipped to ``[-clip, clip]`` after scaling
    :param epsilon: added to the variance before the square root
    """

    def __init__(self, gamma: float, clip: float = 10.0, epsilon: float = 1e-8) -> None:
        self.gamma, self.clip, self.epsilon = gamma, clip, epsilon
        # Running count, mean and variance of the discounted returns, as Python floats: this runs at every step.
        self.count, self.mean, self.var = 0, 0.0, 1.0
        self._returns: np.ndarray | None = None

    def __call__(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """
        Update the statistics with one step of every env and scale its rewards.

        :param rewards: ``(n_envs,)`` raw rewards
        :param dones: ``(n_envs,)`` SB3 episode (trial) ends, where the discounted return restarts
        :return: the scaled rewards, float32
        """
        if self._returns is None or self._returns.shape != rewards.shape:
            self._returns = np.zeros(rewards.shape)
        self._returns = self._returns * self.gamma + rewards
        self._update(float(self._returns.mean()), float(np.square(self._returns - self._returns.mean()).mean()))
        self._returns[dones] = 0.0
        scaled = rewards / np.sqrt(self.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def _update(self, batch_mean: float, batch_var: float) -> None:
        # Merge the moments of a batch of n_envs returns (Chan et al.'s parallel variance).
        batch_count = len(self._returns)  # type: ignore[arg-type]
        total = self.count + batch_count
        delta = batch_mean - self.mean
        merged = self.var * self.count + batch_var * batch_count + delta * delta * self.count * batch_count / total
        self.mean += delta * batch_count / total
        self.var = merged / total
        self.count = total
