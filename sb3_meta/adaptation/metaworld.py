"""
sb3-meta models in Meta-World's own meta-learning evaluator (``metaworld.evaluation.metalearning_evaluation``), so
that their numbers compare with other libraries' on the same evaluator.

The evaluator runs, on each of its envs (one task each), ``adaptation_episodes`` episodes that the agent may learn
from, calls ``adapt()``, then ``evaluation_episodes`` episodes whose success and return it reports. A context-based
model (RL², VariBAD) reads all of them as one trial: its recurrent state carries on from the adaptation episodes into
the evaluation ones, as in a trial of ``adaptation_episodes + evaluation_episodes`` episodes, which should be the
model's ``episodes_per_trial`` (by default 7 + 3 for the Meta-World presets' trials of 10). MAML takes its inner step
on the adaptation episodes, at ``adapt()``.

    from metaworld.evaluation import metalearning_evaluation
    envs = metaworld_eval_envs(model, "ML10", meta_batch_size=5)
    success, mean_return, per_task = metalearning_evaluation(
        metaworld_agent(model, envs.num_envs), envs, adaptation_episodes=7, evaluation_episodes=3
    )
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_meta.envs.metaworld import BENCHMARK_SEED, import_metaworld
from sb3_meta.envs.wrappers import TrialObsLayout


def metaworld_agent(model: Any, num_envs: int) -> Any:
    """
    :param model: an sb3-meta model meta-trained on a Meta-World env (``sb3_meta/MetaWorldML1-v0``, ``...ML10-v0``)
    :param num_envs: the evaluator's number of envs (tasks evaluated at once)
    :return: the model as Meta-World's ``MetaLearningAgent`` (``model.metaworld_agent``)
    """
    return model.metaworld_agent(num_envs)


def metaworld_eval_envs(
    model: Any,
    benchmark: str,
    split: str = "test",
    meta_batch_size: int = 10,
    seed: int = BENCHMARK_SEED,
    **kwargs: Any,
) -> Any:
    """
    The vectorised envs of Meta-World's evaluator (``metaworld.make_ml_envs``) for ``model``: a context-based model's
    observations carry the previous action, reward and done flag (``recurrent_info_in_obs``, the reward unscaled), as
    its trials' do.

    :param model: the sb3-meta model to evaluate
    :param benchmark: an ML1 task family (``"reach-v3"``) or ``"ML10"``
    :param split: ``"train"`` or ``"test"``: the benchmark's split
    :param meta_batch_size: envs, a multiple of the benchmark's families in the split (one task family per group)
    :param seed: the benchmark's seed (the one sb3-meta's Meta-World envs draw their splits with, by default)
    :param kwargs: passed to ``metaworld.make_ml_envs``
    """
    metaworld = import_metaworld()
    in_context = model.metaworld_agent_class.reads_trials
    options = {"recurrent_info_in_obs": in_context, "normalize_reward_in_recurrent_info": False, **kwargs}
    return metaworld.make_ml_envs(
        benchmark, seed=seed, meta_batch_size=meta_batch_size, split=split, task_select="pseudorandom", **options
    )


class InContextAgent:
    """
    Meta-World's ``MetaLearningAgent`` for a recurrent model that adapts in context (RL², VariBAD): ``init()`` starts
    a trial in every env, and every episode after it continues that trial, the adaptation episodes and the evaluation
    ones alike, with the model's deterministic actions in evaluation and sampled ones in adaptation.

    Its envs must give trial observations, ``[obs, previous action, previous reward, done]``
    (``metaworld_eval_envs``: Meta-World's ``recurrent_info_in_obs``). Where Meta-World's wrapper starts an episode with
    zeros in them, the agent writes what the model's trials hold: the done flag, the last action and (in adaptation,
    where the evaluator passes rewards) the last reward; in evaluation episodes, whose rewards the evaluator keeps, a
    new episode's first previous reward is 0.

    :param model: a context-based sb3-meta model (``predict(observation, state, episode_start, deterministic)``)
    :param num_envs: the evaluator's number of envs
    """

    #: whether the agent's envs give trial observations (``metaworld_eval_envs`` reads it)
    reads_trials = True

    def __init__(self, model: Any, num_envs: int) -> None:
        self.model = model
        self.num_envs = int(num_envs)
        self.layout = TrialObsLayout.from_spaces(model.observation_space, model.action_space)
        self.init()

    def init(self) -> None:
        """Start a new trial in every env (the evaluator has set a new task on each)."""
        self._state: Any = None
        self._episode_start = np.ones(self.num_envs, dtype=bool)
        self._new_episode = np.zeros(self.num_envs, dtype=bool)
        self._last_action = np.zeros((self.num_envs, self.layout.action_dim), dtype=np.float32)
        self._last_reward = np.zeros(self.num_envs, dtype=np.float32)

    def trial_observations(self, observations: np.ndarray) -> np.ndarray:
        """
        :param observations: the evaluator's observations, with Meta-World's recurrent information
        :return: them as the model's trials give them: at an episode's start, the done flag, the last action and the
            last reward known
        """
        trial_obs = np.asarray(observations, dtype=np.float32).copy()
        if trial_obs.shape != (self.num_envs, self.layout.size):
            raise ValueError(
                f"{type(self).__name__} needs trial observations of shape ({self.num_envs}, {self.layout.size}), got "
                f"{trial_obs.shape}: make the evaluator's envs with metaworld_eval_envs (recurrent_info_in_obs)"
            )
        starts = self._new_episode
        trial_obs[starts, self.layout.action] = self._last_action[starts]
        trial_obs[starts, self.layout.reward] = self._last_reward[starts]
        trial_obs[starts, self.layout.done] = 1.0
        return trial_obs

    def _act(self, observations: np.ndarray, deterministic: bool) -> np.ndarray:
        trial_obs = self.trial_observations(observations)
        actions, self._state = self.model.predict(
            trial_obs, state=self._state, episode_start=self._episode_start, deterministic=deterministic
        )
        self._episode_start[:] = False
        self._new_episode[:] = False
        self._last_action = np.asarray(actions, dtype=np.float32)
        self._last_reward[:] = 0.0
        return actions

    def adapt_action(self, observations: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """:return: sampled actions in the adaptation episodes, and no auxiliary outputs"""
        return self._act(observations, deterministic=False), {}

    def step(self, timestep: Any) -> None:
        """An adaptation step: keep its reward and episode ends for the next trial observation."""
        self._last_reward = np.asarray(timestep.reward, dtype=np.float32)
        self._new_episode = np.logical_or(timestep.terminated, timestep.truncated)

    def adapt(self) -> None:
        """Nothing to do: the model adapts in its recurrent state."""

    def reset(self, env_mask: np.ndarray) -> None:
        """An evaluation episode ends (or all start) in the masked envs: their trials go on with a new episode."""
        if self._state is not None:  # before any action, a trial starts anyway
            self._new_episode = np.logical_or(self._new_episode, np.asarray(env_mask, dtype=bool))

    def eval_action(self, observations: np.ndarray) -> np.ndarray:
        """:return: the model's deterministic actions in the evaluation episodes"""
        return self._act(observations, deterministic=True)
