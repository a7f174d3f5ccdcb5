"""How saturated a policy's actions are on a task: the trap of gradient adaptation whose samples are clipped."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.evaluation import common_random_numbers
from sb3_meta.envs import describe_meta_vec_env, get_action_mask, make_meta_vec_env


class ActionSaturation(NamedTuple):
    """
    The policy's Gaussian against the action bounds, over the steps of its deterministic trials on a task.

    :param clipped_fraction: the expected fraction of sampled action components beyond the bounds, which the env
        clips: where it is near 1 the policy gradient of the clipped dimensions nearly vanishes
    :param mean_margin: the mean over steps and dimensions of the distance from the mean to the nearer bound, in units
        of the bound's half-width; negative when the mean lies beyond the bound
    """

    clipped_fraction: float
    mean_margin: float


def _normal_cdf(values: th.Tensor) -> th.Tensor:
    return 0.5 * (1.0 + th.erf(values / math.sqrt(2.0)))


def action_saturation(model: Any, env: VecEnv, n_trials: int = 4, seed: int | None = None) -> ActionSaturation:
    """
    Run ``n_trials`` trials (episodes for MAML) on the tasks of ``env`` with the mean actions, as an evaluation does,
    and measure the Gaussian of every step against the action bounds. The weights are not changed.

    :param model: an sb3-meta algorithm (its ``policy`` has ``get_distribution``; RL² and VariBAD's is recurrent)
    :param env: an env made by ``make_meta_vec_env``, usually pinned to the test task
    :param n_trials: trials (or episodes) to run, stepped together
    :param seed: run on common random numbers: the same trials at every call
    :return: the expected clipped fraction of samples and the mean's margin to the bounds
    """
    policy = model.policy
    policy.set_training_mode(False)
    trial_env = make_meta_vec_env(**describe_meta_vec_env(env), n_envs=int(n_trials), seed=seed)
    low = th.as_tensor(trial_env.action_space.low, dtype=th.float32)
    high = th.as_tensor(trial_env.action_space.high, dtype=th.float32)
    centre, half_width = (high + low) / 2, (high - low) / 2
    mask = get_action_mask(trial_env)
    keep = th.ones_like(low, dtype=th.bool) if mask is None else th.as_tensor(mask, dtype=th.bool)
    recurrent = hasattr(policy, "initial_state")
    clipped, margins = [], []
    with common_random_numbers(trial_env, seed), th.no_grad():
        obs = trial_env.reset()
        state = policy.initial_state(n_trials) if recurrent else None
        starts = th.ones(n_trials, device=policy.device)
        running = np.ones(n_trials, dtype=bool)
        while running.any():
            obs_tensor = th.as_tensor(obs, dtype=th.float32, device=policy.device)
            if recurrent:
                distribution, state = policy.get_distribution(obs_tensor, state, starts)
            else:
                distribution = policy.get_distribution(obs_tensor)
            normal = distribution.distribution
            mean, std = normal.mean.cpu()[:, keep], normal.stddev.expand_as(normal.mean).cpu()[:, keep]
            beyond = _normal_cdf((low[keep] - mean) / std) + 1.0 - _normal_cdf((high[keep] - mean) / std)
            margin = 1.0 - (mean - centre[keep]).abs() / half_width[keep]
            clipped.append(beyond[th.as_tensor(running)])
            margins.append(margin[th.as_tensor(running)])
            actions = np.clip(normal.mean.cpu().numpy(), trial_env.action_space.low, trial_env.action_space.high)
            obs, _, dones, _ = trial_env.step(actions)
            running &= ~dones
            starts = th.as_tensor(dones, dtype=th.float32, device=policy.device)
    trial_env.close()
    return ActionSaturation(float(th.cat(clipped).mean()), float(th.cat(margins).mean()))
