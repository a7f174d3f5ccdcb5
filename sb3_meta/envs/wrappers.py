"""Trials (BAMDP episodes) and observation/action padding for transfer between bodies."""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_meta.envs.meta_env import KEEP_TASK


class TrialObsLayout(NamedTuple):
    """
    Where each part of a trial observation ``[obs, previous action, previous reward, done flag]`` lies.

    :param obs_dim: size of the env observation
    :param action_dim: size of the (possibly padded) action
    """

    obs_dim: int
    action_dim: int

    @property
    def obs(self) -> slice:
        return slice(0, self.obs_dim)

    @property
    def action(self) -> slice:
        return slice(self.obs_dim, self.obs_dim + self.action_dim)

    @property
    def reward(self) -> int:
        return self.obs_dim + self.action_dim

    @property
    def done(self) -> int:
        return self.obs_dim + self.action_dim + 1

    @property
    def size(self) -> int:
        return self.obs_dim + self.action_dim + 2

    @classmethod
    def from_spaces(cls, observation_space: spaces.Space, action_space: spaces.Space) -> TrialObsLayout:
        """Recover the layout from a trial env's spaces (the action space is the env's own)."""
        action_dim = flat_box(action_space, "action").shape[0]
        obs_dim = flat_box(observation_space, "observation").shape[0] - action_dim - 2
        if obs_dim < 1:
            raise ValueError(f"{observation_space} is too small to be a trial observation for actions {action_space}")
        return cls(obs_dim, action_dim)


def flat_box(space: spaces.Space, what: str) -> spaces.Box:
    """:return: ``space`` if it is a flat ``Box``; ``ValueError`` naming it otherwise"""
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"Trials need a flat Box {what} space, got {space}")
    return space


def trial_observation_space(observation_space: spaces.Space, action_space: spaces.Space) -> spaces.Box:
    """The observation space of a trial env built on an env with these spaces."""
    obs_box, action_box = flat_box(observation_space, "observation"), flat_box(action_space, "action")
    low = np.concatenate([obs_box.low, action_box.low, [-np.inf, 0.0]]).astype(np.float32)
    high = np.concatenate([obs_box.high, action_box.high, [np.inf, 1.0]]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


class TrialWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Make one episode of ``episodes_per_trial`` inner episodes on one task: a trial, or BAMDP episode.

    The task is drawn once per trial (at ``reset()``); inner episode ends start the next inner episode on the same task
    and are not terminals: the trial ends (``terminated=True``) after the last inner episode, as in the VariBAD
    reference code, so returns and GAE run over the whole trial.

    The observation is ``[obs, previous action, previous reward, done]`` (see ``TrialObsLayout``), where ``done`` is 1
    when the previous step ended an inner episode (on the first observation of the next inner episode, and in the
    terminal observations below), and the previous action and reward are zero at trial start. A padded action's
    meaningless dimensions are zeroed.

    Infos: at each inner episode end ``info["inner_episode"] = {"r", "l", "index", "truncated"}`` (``truncated``: the
    episode ended by its time limit, not by a termination); at an inner end within the
    trial, ``info["inner_terminal_observation"]``, the episode's last observation (the returned one starts the next
    episode); at trial end ``info["trial_episode_returns"]``, the list of per-episode returns. An env that reports
    ``info["is_success"]`` at its episodes' ends (SB3's convention; Meta-World's envs do) has it in
    ``info["inner_episode"]["is_success"]`` too, and at trial end ``info["trial_episode_successes"]`` and
    ``info["is_success"]``, whether the last episode succeeded. Wrap the result in ``Monitor`` so that SB3's
    ``ep_rew_mean`` and ``evaluate_policy`` count whole trials.

    ``gym.make(env_id, episodes_per_trial=...)`` builds it over the suite's ids. Its constructor arguments are recorded
    (``gym.utils.RecordConstructorArgs``), so that ``gym.make(env.spec)`` rebuilds an env wrapped by hand too.

    :param env: the meta-env, with the time limit of its episodes (a trial ends only when its episodes do)
    :param episodes_per_trial: inner episodes per trial
    """

    def __init__(self, env: gym.Env, episodes_per_trial: int) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, episodes_per_trial=episodes_per_trial)
        gym.Wrapper.__init__(self, env)
        if not isinstance(episodes_per_trial, int | np.integer) or episodes_per_trial < 1:
            raise ValueError(f"episodes_per_trial must be a positive integer, got {episodes_per_trial!r}")
        self.episodes_per_trial = int(episodes_per_trial)
        self.observation_space = trial_observation_space(env.observation_space, env.action_space)
        self.layout = TrialObsLayout.from_spaces(self.observation_space, env.action_space)
        try:
            mask = env.get_wrapper_attr("action_mask")
        except AttributeError:
            mask = None
        self._action_scale = None if mask is None else np.asarray(mask, dtype=np.float32)
        self._episode_index = 0
        self._episode_return = 0.0
        self._episode_length = 0
        self._episode_returns: list[float] = []
        self._episode_successes: list[bool] = []

    def _trial_obs(self, obs: np.ndarray, action: np.ndarray | None, reward: float, done: bool) -> np.ndarray:
        trial_obs = np.zeros(self.layout.size, dtype=np.float32)
        trial_obs[self.layout.obs] = obs
        if action is not None:
            trial_obs[self.layout.action] = action if self._action_scale is None else action * self._action_scale
        trial_obs[self.layout.reward] = reward
        trial_obs[self.layout.done] = float(done)
        return trial_obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode_index = 0
        self._episode_return = 0.0
        self._episode_length = 0
        self._episode_returns = []
        self._episode_successes = []
        return self._trial_obs(obs, None, 0.0, False), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        reward = float(reward)
        self._episode_return += reward
        self._episode_length += 1
        if not (terminated or truncated):
            return self._trial_obs(obs, np.asarray(action), reward, False), reward, False, False, info
        info["inner_episode"] = {
            "r": self._episode_return,
            "l": self._episode_length,
            "index": self._episode_index,
            "truncated": bool(truncated and not terminated),
        }
        self._episode_returns.append(self._episode_return)
        if "is_success" in info:
            info["inner_episode"]["is_success"] = bool(info["is_success"])
            self._episode_successes.append(bool(info["is_success"]))
        self._episode_index += 1
        self._episode_return = 0.0
        self._episode_length = 0
        if self._episode_index == self.episodes_per_trial:
            info["trial_episode_returns"] = list(self._episode_returns)
            if len(self._episode_successes) == self.episodes_per_trial:
                info["trial_episode_successes"] = list(self._episode_successes)
            return self._trial_obs(obs, np.asarray(action), reward, True), reward, True, False, info
        # The last observation of the inner episode, as SB3 keeps "terminal_observation" at an episode end.
        info["inner_terminal_observation"] = self._trial_obs(obs, np.asarray(action), reward, True)
        obs, reset_info = self.env.reset(options={KEEP_TASK: True})
        info["inner_reset_info"] = reset_info
        return self._trial_obs(obs, np.asarray(action), reward, True), reward, False, False, info


class PadObservationAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """
    Pad the observation with zeros and widen the action space, so that bodies of different sizes share one policy
    (cheetah <-> ant transfer, paper section 4.1). Only the first ``n`` action dimensions reach the simulator;
    ``action_mask`` marks them, for algorithms to count log-probability and entropy over those dimensions only.
    ``gym.make(env_id, pad_to=...)`` builds it over the suite's ids; its constructor arguments are recorded in the spec.

    :param env: an env with flat Box observation and action spaces
    :param obs_size: padded observation size (at least the env's)
    :param action_size: widened action size (at least the env's)
    """

    def __init__(self, env: gym.Env, obs_size: int, action_size: int) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, obs_size=obs_size, action_size=action_size)
        gym.Wrapper.__init__(self, env)
        obs_space, action_space = env.observation_space, env.action_space
        if not (isinstance(obs_space, spaces.Box) and isinstance(action_space, spaces.Box)):
            raise ValueError(f"Padding needs Box spaces, got {obs_space} and {action_space}")
        self._obs_dim, self._action_dim = obs_space.shape[0], action_space.shape[0]
        if obs_size < self._obs_dim or action_size < self._action_dim:
            raise ValueError(
                f"Cannot pad observation {self._obs_dim} -> {obs_size} and action {self._action_dim} -> {action_size}: "
                "padded sizes must be at least the env's"
            )
        # Padding dimensions get unbounded ranges like the MuJoCo bodies' own, so that the padded spaces of two
        # bodies are equal and a checkpoint of one loads on the other.
        extra_obs = obs_size - self._obs_dim
        low = np.concatenate([obs_space.low, np.full(extra_obs, -np.inf)]).astype(obs_space.dtype)
        high = np.concatenate([obs_space.high, np.full(extra_obs, np.inf)]).astype(obs_space.dtype)
        self.observation_space = spaces.Box(low, high, dtype=obs_space.dtype)
        self._padded_obs_size = obs_size
        # Dimensions that reach no simulator keep the body's common range [-1, 1] so policies see one box.
        extra = action_size - self._action_dim
        self.action_space = spaces.Box(
            np.concatenate([action_space.low, -np.ones(extra)]).astype(action_space.dtype),
            np.concatenate([action_space.high, np.ones(extra)]).astype(action_space.dtype),
            dtype=action_space.dtype,
        )
        self.action_mask = np.arange(action_size) < self._action_dim

    def _pad(self, obs: np.ndarray) -> np.ndarray:
        padded = np.zeros(self._padded_obs_size, dtype=self.observation_space.dtype)
        padded[: self._obs_dim] = obs
        return padded

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        return self._pad(obs), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action)[: self._action_dim])
        return self._pad(obs), float(reward), terminated, truncated, info
