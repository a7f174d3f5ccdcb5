"""
``evaluate_meta``: the return of each episode index within a trial, the measure of in-context adaptation.

It works with any model whose ``predict(obs, state, episode_start, deterministic)`` follows SB3's recurrent
convention (RL², VariBAD; a feed-forward SB3 model ignores the state) and any trial VecEnv, and reads the
per-episode returns from ``info["trial_episode_returns"]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.env_util import episodes_per_trial_of


def evaluate_meta(
    model: Any,
    env: VecEnv,
    n_trials: int = 10,
    deterministic: bool = True,
    return_trial_returns: bool = False,
) -> tuple[np.ndarray, np.ndarray] | np.ndarray:
    """
    Run ``n_trials`` trials and measure the return of each episode index within a trial.

    The env is reset first; the recurrent state starts at zero and is reset at every trial start. As SB3's
    ``evaluate_policy``, env ``i`` of ``n`` runs ``(n_trials + i) // n`` trials, so that no env's trials are
    over-represented.

    :param model: an object with ``predict(observation, state, episode_start, deterministic)``
    :param env: a VecEnv of trials (see ``sb3_meta.envs.make_meta_vec_env``)
    :param n_trials: number of trials
    :param deterministic: use deterministic actions
    :param return_trial_returns: return the ``(n_trials, episodes_per_trial)`` array of returns instead
    :return: mean and standard deviation over trials of the return of each episode index, each
        ``(episodes_per_trial,)``
    """
    if not isinstance(env, VecEnv):
        raise TypeError(f"evaluate_meta needs a VecEnv of trials, got {type(env).__name__}")
    if not isinstance(n_trials, int | np.integer) or n_trials < 1:
        raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
    if episodes_per_trial_of(env) is None:
        raise ValueError("evaluate_meta needs an env of trials: make_meta_vec_env(env_id, episodes_per_trial=...)")
    n_envs = env.num_envs
    targets = np.array([(n_trials + index) // n_envs for index in range(n_envs)])
    counts = np.zeros(n_envs, dtype=int)
    returns: list[list[float]] = []
    observations = env.reset()
    states = None
    episode_starts = np.ones(n_envs, dtype=bool)
    while (counts < targets).any():
        actions, states = model.predict(
            observations, state=states, episode_start=episode_starts, deterministic=deterministic
        )
        observations, _, dones, infos = env.step(actions)
        for index in np.flatnonzero(dones):
            if counts[index] < targets[index]:
                returns.append(list(infos[index]["trial_episode_returns"]))
                counts[index] += 1
        episode_starts = dones
    trial_returns = np.array(returns)
    if return_trial_returns:
        return trial_returns
    return trial_returns.mean(axis=0), trial_returns.std(axis=0)
