"""``make_trial_env``: how RL² and VariBAD get their trial env from an env id, a trial env or a gymnasium meta-env."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.envs import TrialWrapper, make_meta_vec_env, unwrapped_meta_env
from sb3_meta.registry import ENVS, env_entry


def episodes_per_trial_of(env: VecEnv | gym.Env) -> int | None:
    """:return: the inner episodes per trial of a trial env (vectorised or not), ``None`` for an env without trials"""
    if isinstance(env, VecEnv):
        if not env.env_is_wrapped(TrialWrapper)[0]:
            return None
        return env.get_attr("episodes_per_trial", indices=[0])[0]
    return env.get_wrapper_attr("episodes_per_trial") if is_wrapped(env, TrialWrapper) else None


def make_trial_env(
    env: str | gym.Env | VecEnv,
    episodes_per_trial: int | None = None,
    n_envs: int = 16,
    seed: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> gym.Env | VecEnv:
    """
    Get a trial env for a context-based algorithm.

    :param env: an env id of the suite, a gymnasium meta-env (with or without trials) or a VecEnv of trials
    :param episodes_per_trial: inner episodes per trial; ``None``: the env's own, or its registry entry's
        (``sb3_meta.registry.ENVS``) for an env id or an env without trials
    :param n_envs: number of envs to build from an env id
    :param seed: seed of the envs built from an env id
    :param env_kwargs: keyword arguments of ``make_meta_vec_env`` for an env id (``split``, ``task``...)
    :return: the env, with trials of ``episodes_per_trial`` inner episodes
    """
    if isinstance(env, str):
        if episodes_per_trial is None:
            episodes_per_trial = env_entry(env).episodes_per_trial
        return make_meta_vec_env(
            env, n_envs=n_envs, seed=seed, episodes_per_trial=episodes_per_trial, **(env_kwargs or {})
        )
    if env_kwargs:
        raise ValueError(f"env_kwargs {env_kwargs!r} only apply when env is an env id, got {env!r}")
    current = episodes_per_trial_of(env)
    if current is not None:
        if episodes_per_trial is not None and episodes_per_trial != current:
            raise ValueError(
                f"The env already runs trials of {current} episodes, but episodes_per_trial={episodes_per_trial!r}: "
                "pass episodes_per_trial=None or an env without trials"
            )
        return env
    if isinstance(env, VecEnv):
        raise ValueError(
            f"{type(env).__name__} does not run trials and a VecEnv cannot be wrapped in TrialWrapper: build it with "
            "make_meta_vec_env(env_id, episodes_per_trial=...) or make_vec_env(env_id, env_kwargs={'episodes_per_trial'"
            ": N}) (rl-zoo: env_kwargs: {episodes_per_trial: N}, or --env-kwargs episodes_per_trial:N), or pass the id"
        )
    unwrapped_meta_env(env)
    if episodes_per_trial is None:
        env_id = env.spec.id if env.spec is not None else None
        if env_id is None or env_id not in ENVS:
            raise ValueError(
                f"Pass episodes_per_trial for an env without trials and without a known id ({env_id!r}); the known "
                f"ids have a default: {', '.join(ENVS)}"
            )
        episodes_per_trial = ENVS[env_id].episodes_per_trial
    return Monitor(TrialWrapper(env, episodes_per_trial))
