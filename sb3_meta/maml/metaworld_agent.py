"""MAML as the agent of Meta-World's meta-learning evaluator (``sb3_meta.adaptation.metaworld_evaluator``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_meta.maml.policies import FunctionalActor, Params, batched_actor_forward


class MAMLAgent:
    """
    Meta-World's ``MetaLearningAgent`` for MAML: in every env (one task each) the meta-learned policy samples the
    adaptation episodes, ``adapt()`` takes the inner step on each env's episodes (``MAML.adapt_on_episodes``, the
    inner step of meta-training), and the adapted policies act with their mean actions in the evaluation episodes.
    Each further ``adapt()`` (the evaluator's ``adaptation_steps``) steps on from the last adapted weights, on the
    episodes since.

    :param model: the meta-trained MAML (``sb3_meta.maml.MAML``, which names this class its ``metaworld_agent_class``)
    :param num_envs: the evaluator's number of envs
    """

    #: whether the agent's envs give trial observations (``metaworld_eval_envs`` reads it): MAML's episodes have none
    reads_trials = False

    def __init__(self, model: Any, num_envs: int) -> None:
        self.model = model
        self.num_envs = int(num_envs)
        self.actor = FunctionalActor(model.policy)
        self.init()

    def init(self) -> None:
        """New tasks: every env starts again from the meta-learned weights."""
        theta = {name: param.detach() for name, param in self.actor.parameter_dict().items()}
        self._params: Params = {
            name: value.expand(self.num_envs, *value.shape).clone() for name, value in theta.items()
        }
        self._clear_episodes()

    def _clear_episodes(self) -> None:
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def _forward(self, observations: np.ndarray) -> tuple[th.Tensor, th.Tensor]:
        obs = th.as_tensor(np.asarray(observations), dtype=th.float32, device=self.model.device)
        with th.no_grad():
            return batched_actor_forward(self.actor, self._params, obs.view(self.num_envs, 1, -1))

    def adapt_action(self, observations: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:return: actions sampled from each env's current policy (clipped to the bounds), with the samples as drawn"""
        mean, log_std = self._forward(observations)
        sample = (mean + th.exp(log_std).unsqueeze(1) * th.randn_like(mean)).view(self.num_envs, -1).cpu().numpy()
        space = self.model.action_space
        self._pending = (np.asarray(observations, dtype=np.float32), sample)
        return np.clip(sample, space.low, space.high), {"sampled_action": sample}

    def step(self, timestep: Any) -> None:
        """Keep each env's step for its inner step."""
        observations, sample = self._pending
        done = np.logical_or(timestep.terminated, timestep.truncated)
        self._steps.append((observations, sample, np.asarray(timestep.reward, dtype=np.float32), done))

    def adapt(self) -> None:
        """One inner step per env on its adaptation episodes since the last ``adapt()``."""
        if not self._steps:
            return
        observations, actions, rewards, dones = (np.stack(column, axis=1) for column in zip(*self._steps, strict=True))
        adapted = []
        for index in range(self.num_envs):
            # The env's steps cut into its episodes at their ends (an unfinished last one counts as it stands).
            ends = [*(np.flatnonzero(dones[index]) + 1), len(dones[index])]
            starts = [0, *ends[:-1]]
            episodes = [
                (observations[index, start:end], actions[index, start:end], rewards[index, start:end])
                for start, end in zip(starts, ends, strict=True)
                if end > start
            ]
            params = {name: value[index] for name, value in self._params.items()}
            adapted.append(self.model.adapt_on_episodes(episodes, params))
        self._params = {name: th.stack([params[name] for params in adapted]) for name in self._params}
        self._clear_episodes()

    def reset(self, env_mask: np.ndarray) -> None:
        """Nothing to do: an evaluation episode's end changes no weights."""

    def eval_action(self, observations: np.ndarray) -> np.ndarray:
        """:return: the adapted policies' mean actions, clipped to the bounds"""
        mean, _ = self._forward(observations)
        space = self.model.action_space
        return np.clip(mean.view(self.num_envs, -1).cpu().numpy(), space.low, space.high)
