"""Discounted returns and GAE over MAML's episode batches, as pytorch-maml-rl computes them."""

from __future__ import annotations

import torch as th


def discounted_returns(rewards: th.Tensor, mask: th.Tensor, gamma: float) -> th.Tensor:
    """
    :param rewards: ``(n_tasks, n_steps, n_episodes)``
    :param mask: same shape, 1 on the steps of an episode
    :param gamma: discount factor
    :return: reward-to-go ``sum_k gamma^k r_{t+k}`` within each episode, same shape
    """
    returns = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    for step in reversed(range(rewards.shape[1])):
        running = (rewards[:, step] + gamma * running) * mask[:, step]
        returns[:, step] = running
    return returns


def gae_advantages(
    rewards: th.Tensor, values: th.Tensor, mask: th.Tensor, gamma: float, gae_lambda: float
) -> th.Tensor:
    """
    Generalised advantage estimation; an episode end is a terminal (the value after it is 0), as in pytorch-maml-rl.

    :param rewards: ``(n_tasks, n_steps, n_episodes)``
    :param values: baseline values, same shape
    :param mask: same shape, 1 on the steps of an episode
    :param gamma: discount factor
    :param gae_lambda: GAE lambda (1.0: return minus baseline)
    :return: advantages, same shape, 0 on masked-out steps
    """
    advantages = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    next_values = th.zeros_like(rewards[:, 0])
    for step in reversed(range(rewards.shape[1])):
        delta = rewards[:, step] + gamma * next_values - values[:, step]
        running = (delta + gamma * gae_lambda * running) * mask[:, step]
        advantages[:, step] = running
        next_values = values[:, step] * mask[:, step]
    return advantages
