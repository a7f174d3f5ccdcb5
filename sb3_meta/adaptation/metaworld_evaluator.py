"""
sb3-meta models in Meta-World's own meta-learning evaluator (``metaworld.evaluation.metalearning_evaluation``), so
that their numbers compare with other libraries' on the same evaluator, and ``evaluate_metaworld``, the same protocol
with the success counted per env beside the evaluator's own count.

The evaluator runs, on each of its envs (one task each), ``adaptation_episodes`` episodes that the agent may learn
from (10 by default, Meta-World 3.1.1's), calls ``adapt()``, then ``evaluation_episodes`` episodes (3) whose success
and return it reports, ``num_evals`` times (10). A context-based model (RL², VariBAD) reads all of them as one
trial: its recurrent state carries on from the adaptation episodes into the evaluation ones, past its trials' length
where that is shorter (the presets' trials of 10 episodes, as Meta-World's own RL² trains them and is evaluated on
10 + 3). MAML takes its inner step on the adaptation episodes, at ``adapt()``.

    envs = metaworld_eval_envs(model, "reach-v3", split="test")
    result = evaluate_metaworld(metaworld_agent(model, envs.num_envs), envs)
    result.success, result.corrected_success
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_meta.envs.metaworld import BENCHMARK_SEED, import_metaworld
from sb3_meta.envs.wrappers import TrialObsLayout

#: Meta-World 3.1.1's ``metalearning_evaluation`` defaults: adaptation episodes, evaluation episodes, evaluations.
ADAPTATION_EPISODES, EVALUATION_EPISODES, NUM_EVALS = 10, 3, 10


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


@dataclass(frozen=True)
class MetaWorldEvaluation:
    """
    Meta-World's meta-learning evaluation, counted two ways over the same episodes.

    The evaluator's own count (``success``, ``mean_return``, ``success_per_task``) takes, per task name, the first
    ``evaluation_episodes`` evaluation episodes to end under that name anywhere in the batch: in ML1 every env has the
    same name, so only the first few episodes to end count, and with episodes that end on success those are mostly
    the successful ones. The corrected count takes each env's own ``evaluation_episodes`` evaluation episodes.

    :param success: the evaluator's success rate (its ``metalearning_evaluation``'s first value)
    :param mean_return: the evaluator's mean return per episode
    :param success_per_task: the evaluator's success rate per task name
    :param corrected_success: the success rate over every env's evaluation episodes
    :param corrected_return: the mean return over every env's evaluation episodes
    :param success_per_env: each env's success rate over its evaluation episodes, averaged over the evaluations
    """

    success: float
    mean_return: float
    success_per_task: dict[str, float]
    corrected_success: float
    corrected_return: float
    success_per_env: list[float]

    def to_dict(self) -> dict[str, Any]:
        return {
            "success": self.success,
            "mean_return": self.mean_return,
            "success_per_task": dict(self.success_per_task),
            "corrected_success": self.corrected_success,
            "corrected_return": self.corrected_return,
            "success_per_env": list(self.success_per_env),
        }


def evaluate_metaworld(
    agent: Any,
    envs: Any,
    num_evals: int = NUM_EVALS,
    adaptation_episodes: int = ADAPTATION_EPISODES,
    evaluation_episodes: int = EVALUATION_EPISODES,
) -> MetaWorldEvaluation:
    """
    Meta-World's meta-learning evaluation (its ``metalearning_evaluation``, one adaptation step) with the success
    counted as the evaluator counts it and per env (``MetaWorldEvaluation``). The evaluator's count comes out as
    ``metalearning_evaluation`` gives it on the same agent and envs: the episodes it reads are the first ones of this
    evaluation, which runs on until every env has ended its evaluation episodes.

    :param agent: a Meta-World ``MetaLearningAgent`` (``metaworld_agent``)
    :param envs: the evaluator's envs (``metaworld_eval_envs``)
    :param num_evals: evaluations, each on newly sampled tasks
    :param adaptation_episodes: episodes per env the agent adapts on, before ``adapt()``
    :param evaluation_episodes: episodes per env that are scored
    """
    counts = {
        "num_evals": num_evals,
        "adaptation_episodes": adaptation_episodes,
        "evaluation_episodes": evaluation_episodes,
    }
    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    names = _task_names(envs)
    envs.call("toggle_sample_tasks_on_reset", False)
    envs.call("toggle_terminate_on_success", False)
    official, corrected = [], []
    for _ in range(num_evals):
        envs.call("sample_tasks")
        agent.init()
        _adaptation_episodes(agent, envs, adaptation_episodes)
        agent.adapt()
        episodes = _evaluation_episodes(agent, envs, evaluation_episodes)
        official.append(_count_by_name(episodes, names, evaluation_episodes))
        corrected.append(_count_by_env(episodes, envs.num_envs, evaluation_episodes))
    per_task = {name: float(np.mean([run[0][name] for run in official])) for name in official[0][0]}
    per_env = np.mean([run[0] for run in corrected], axis=0)
    return MetaWorldEvaluation(
        success=float(np.mean([np.mean(list(run[0].values())) for run in official])),
        mean_return=float(np.mean([run[1] for run in official])),
        success_per_task=per_task,
        corrected_success=float(np.mean(per_env)),
        corrected_return=float(np.mean([run[1] for run in corrected])),
        success_per_env=[float(rate) for rate in per_env],
    )


def _task_names(envs: Any) -> list[str]:
    """The task name of each env, as the evaluator names them (``reach-v3``, from the env's class)."""
    metaworld = import_metaworld()
    names = {cls.__name__: name for name, cls in metaworld.ALL_V3_ENVIRONMENTS.items()}
    return [names.get(name, name) for name in envs.get_attr("task_name")]


def _adaptation_episodes(agent: Any, envs: Any, episodes: int) -> None:
    from metaworld.evaluation import Timestep

    observations, _ = envs.reset()
    elapsed = np.zeros(envs.num_envs, dtype=np.int64)
    while (elapsed < episodes).any():
        actions, aux = agent.adapt_action(observations)
        next_observations, rewards, terminated, truncated, _ = envs.step(actions)
        agent.step(Timestep(observations, actions, rewards, terminated, truncated, aux))
        elapsed += np.logical_or(terminated, truncated)
        observations = next_observations


def _evaluation_episodes(agent: Any, envs: Any, episodes: int) -> list[tuple[int, float, bool]]:
    """
    :return: ``(env index, return, success)`` of every evaluation episode that ended, in the evaluator's order (by
        step, then by env index), until every env has ended ``episodes`` of them
    """
    terminate_on_success = bool(np.all(envs.get_attr("terminate_on_success")))
    envs.call("toggle_terminate_on_success", True)
    observations, _ = envs.reset()
    agent.reset(np.ones(envs.num_envs, dtype=bool))
    ended = np.zeros(envs.num_envs, dtype=np.int64)
    record: list[tuple[int, float, bool]] = []
    while (ended < episodes).any():
        actions = agent.eval_action(observations)
        observations, _, terminated, truncated, infos = envs.step(actions)
        dones = np.logical_or(terminated, truncated)
        agent.reset(dones)
        for index in np.flatnonzero(dones):
            final = infos["final_info"]
            record.append((int(index), float(final["episode"]["r"][index]), bool(final["success"][index])))
        ended += dones
    envs.call("toggle_terminate_on_success", terminate_on_success)
    return record


def _count_by_name(
    episodes: list[tuple[int, float, bool]], names: list[str], per_name: int
) -> tuple[dict[str, float], float]:
    """:return: the evaluator's count: per task name, the success rate of its first ``per_name`` episodes; the mean
    return of those episodes"""
    successes: dict[str, list[bool]] = {name: [] for name in dict.fromkeys(names)}
    returns: dict[str, list[float]] = {name: [] for name in successes}
    for index, episode_return, success in episodes:
        name = names[index]
        if len(successes[name]) < per_name:
            successes[name].append(success)
            returns[name].append(episode_return)
    rates = {name: sum(values) / per_name for name, values in successes.items()}
    return rates, float(np.mean([returns[name] for name in returns]))


def _count_by_env(episodes: list[tuple[int, float, bool]], num_envs: int, per_env: int) -> tuple[np.ndarray, float]:
    """:return: the corrected count: each env's success rate over its first ``per_env`` episodes; their mean return"""
    successes: list[list[bool]] = [[] for _ in range(num_envs)]
    returns: list[list[float]] = [[] for _ in range(num_envs)]
    for index, episode_return, success in episodes:
        if len(successes[index]) < per_env:
            successes[index].append(success)
            returns[index].append(episode_return)
    return np.array([np.mean(values) for values in successes]), float(np.mean(returns))
