"""2D point navigation to a goal on the unit circle, dense and sparse (paper section 4.1)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_meta.envs.meta_env import MetaEnv
from sb3_meta.envs.rendering import Canvas
from sb3_meta.envs.tasks import NAVIGATION_SPLITS, Arc, TaskSpace
from sb3_meta.envs.wrappers import TrialObsLayout, TrialWrapper, trial_observation_space

#: Step size: the position moves by ``STEP_SIZE * clip(action, -1, 1)``.
STEP_SIZE = 0.1
#: Sparse navigation pays a reward only within this distance of the goal.
GOAL_RADIUS = 0.2
#: Episode length of both navigation tasks.
MAX_EPISODE_STEPS = 100

#: Colours of the rendered frames: the goal, the sparse reward zone around it, the unit circle, the split's arc of
#: goals, the path of the episode and the point.
GOAL_COLOUR = (214, 39, 40)
REWARD_ZONE_COLOUR = (250, 214, 214)
CIRCLE_COLOUR = (200, 200, 200)
ARC_COLOUR = (31, 119, 180)
PATH_COLOUR = (90, 90, 90)
AGENT_COLOUR = (0, 0, 0)


def navigation_reward(position: np.ndarray, goal: np.ndarray, sparse: bool) -> np.ndarray:
    """
    Reward of 2D navigation for positions and goals of shape ``(..., 2)``.

    Dense: ``-||s - g||``. Sparse: ``1 - ||s - g||`` within ``GOAL_RADIUS`` of the goal, else 0.
    One formula serves the gymnasium env and the vectorised env, so both give bit-identical rewards.
    """
    delta = position - goal
    distance = np.sqrt(delta[..., 0] * delta[..., 0] + delta[..., 1] * delta[..., 1])
    if sparse:
        return np.where(distance <= GOAL_RADIUS, 1.0 - distance, 0.0)
    return -distance


def _move(position: np.ndarray, action: np.ndarray) -> np.ndarray:
    return position + STEP_SIZE * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)


class PointNavEnv(MetaEnv, gym.Env):
    """
    A point starts at the origin and moves towards an unknown goal on the unit circle; the task is the goal ``(x, y)``.

    Observation: the position (2). Action: a step direction in ``[-1, 1]^2``, scaled by ``STEP_SIZE``. Reward: minus
    the distance to the goal after the move. The episode never terminates; its entry point adds the 100-step time limit.

    ``render_mode="rgb_array"``: ``render()`` gives a ``FRAME_SIZE x FRAME_SIZE x 3`` uint8 frame of the goal, the
    arc of goals of the split (the task space) and the point's path since the episode began.

    :param split: goal-angle split: ``"right"``, ``"up"``, ``"left"``, ``"bottom"``, ``"all"``, an explicit angle
        range ``"[low,high]"`` in radians, or a ``TaskSpace``
    :param task: pin the env to this goal (a single-task env); ``None`` draws a goal from the split at each reset
    :param render_mode: ``None`` or ``"rgb_array"``
    """

    # 20 frames a second show a 100-step episode in 5 seconds.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    splits = NAVIGATION_SPLITS
    range_space = Arc
    sparse = False

    def __init__(
        self,
        split: str | TaskSpace = "all",
        task: Sequence[float] | np.ndarray | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"Unknown render_mode {render_mode!r} for {type(self).__name__}; accepted: None, "
                + ", ".join(repr(mode) for mode in self.metadata["render_modes"])
            )
        self._init_task(split, task)
        self.render_mode = render_mode
        self.observation_space: spaces.Box = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space: spaces.Box = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._position = np.zeros(2)
        # The positions of the episode so far, kept only when rendering.
        self._path: list[np.ndarray] | None = None
        self._background: Canvas | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._reset_task(options)
        self._position = np.zeros(2)
        if self.render_mode is not None:
            self._path = [self._position]
        return self._position.astype(np.float32), {"task": self._task.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._position = _move(self._position, action)
        if self._path is not None:
            self._path.append(self._position)
        reward = float(navigation_reward(self._position, self._task, self.sparse))
        return self._position.astype(np.float32), reward, False, False, {"task": self._task.copy()}

    def render(self) -> np.ndarray | None:
        """:return: the frame of the current step (``render_mode="rgb_array"``), else ``None``"""
        if self.render_mode is None:
            gym.logger.warn(
                f"render() of {type(self).__name__} without a render mode draws nothing: "
                'make the env with render_mode="rgb_array"'
            )
            return None
        if self._background is None:
            self._background = Canvas()
            self._background.ring(np.zeros(2), 1.0, 1, CIRCLE_COLOUR)
            if isinstance(self.task_space, Arc):
                angles = (self.task_space.low, self.task_space.high)
                self._background.ring(np.zeros(2), 1.0, 5, ARC_COLOUR, angles)
        canvas = self._background.copy()
        if self.sparse:
            canvas.disc(self._task, GOAL_RADIUS, REWARD_ZONE_COLOUR)
        canvas.polyline(np.array(self._path if self._path else [self._position]), 2, PATH_COLOUR)
        canvas.disc(self._task, 0.05, GOAL_COLOUR)
        canvas.disc(self._position, 0.035, AGENT_COLOUR)
        return canvas.frame


class SparsePointNavEnv(PointNavEnv):
    """
    2D navigation with a sparse reward: ``1 - ||s - g||`` within ``GOAL_RADIUS`` of the goal, 0 elsewhere
    (the reward of VariBAD's sparse point robot). Parameters as ``PointNavEnv``.
    """

    sparse = True


class _TaskView:
    """The per-env face of ``PointNavVecEnv`` that ``get_attr`` and ``env_method`` reach, like one meta-env's."""

    def __init__(self, vec_env: PointNavVecEnv, index: int) -> None:
        self._vec_env, self._index = vec_env, index
        self.task_space = vec_env.task_space
        self.split = vec_env.split
        self.env_id = vec_env.env_id
        self.episodes_per_trial = vec_env.episodes_per_trial
        self.render_mode = None

    def get_task(self) -> np.ndarray:
        return self._vec_env._tasks[self._index]

    def set_task(self, task: Sequence[float] | np.ndarray) -> None:
        self._vec_env._set_task(self._index, self._vec_env._prototype._check_task(task))

    def fix_task(self, task: Sequence[float] | np.ndarray | None) -> None:
        checked = None if task is None else self._vec_env._prototype._check_task(task)
        self._vec_env._fixed_tasks[self._index] = checked
        if checked is not None:
            self._vec_env._set_task(self._index, checked)

    @property
    def fixed_task(self) -> np.ndarray | None:
        return self._vec_env._fixed_tasks[self._index]


class PointNavVecEnv(VecEnv):
    """
    ``n_envs`` navigation envs stepped as one numpy computation: all positions and goals live in arrays.

    Behaves exactly like ``DummyVecEnv`` over ``n_envs`` copies of ``Monitor(TrialWrapper(PointNav))`` (or
    ``Monitor(PointNav)`` without trials) made by ``make_meta_vec_env``: the same seeds and actions give the same
    observations, rewards, dones and infos (``"t"`` in the Monitor info aside, which is wall time). Every episode
    lasts ``max_episode_steps`` and all envs reset together, so the envs stay in step and share one clock.

    :param n_envs: number of envs
    :param split: goal split, as for ``PointNavEnv``
    :param sparse: sparse reward (``SparsePointNav``) instead of the dense one
    :param episodes_per_trial: inner episodes per trial; ``None`` for plain 100-step episodes
    :param task: pin every env to this goal
    :param max_episode_steps: inner episode length
    """

    def __init__(
        self,
        n_envs: int,
        split: str | TaskSpace = "all",
        sparse: bool = False,
        episodes_per_trial: int | None = None,
        task: Sequence[float] | np.ndarray | None = None,
        max_episode_steps: int = MAX_EPISODE_STEPS,
    ) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be at least 1, got {n_envs}")
        if episodes_per_trial is not None and episodes_per_trial < 1:
            raise ValueError(f"episodes_per_trial must be a positive integer or None, got {episodes_per_trial!r}")
        self._prototype = (SparsePointNavEnv if sparse else PointNavEnv)(split=split, task=task)
        self.task_space, self.split, self.sparse = self._prototype.task_space, self._prototype.split, sparse
        self.env_id = "sb3_meta/SparsePointNav-v0" if sparse else "sb3_meta/PointNav-v0"
        self.episodes_per_trial = episodes_per_trial
        self.max_episode_steps = max_episode_steps
        action_space = self._prototype.action_space
        self.layout = TrialObsLayout(2, 2) if episodes_per_trial else None
        observation_space: spaces.Box = (
            trial_observation_space(self._prototype.observation_space, action_space)
            if episodes_per_trial
            else self._prototype.observation_space
        )
        self._views = [_TaskView(self, index) for index in range(n_envs)]
        super().__init__(n_envs, observation_space, action_space)
        self._rngs: list[np.random.Generator | None] = [None] * n_envs
        self._fixed_tasks: list[np.ndarray | None] = [self._prototype.fixed_task] * n_envs
        # Read-only task arrays, one per env, replaced (never written) when a task changes: infos can share them.
        self._tasks = [self._prototype.get_task()] * n_envs
        self._goals = np.array(self._tasks, dtype=np.float64)  # (n_envs, 2)
        self._positions = np.zeros((n_envs, 2))
        self._delta = np.zeros((n_envs, 2))
        self._distance = np.zeros(n_envs)
        self._obs = np.zeros((n_envs, observation_space.shape[0]), dtype=np.float32)
        self._step_in_episode = 0
        self._episode_index = 0
        self._episode_returns = np.zeros(n_envs)
        self._trial_returns: list[list[float]] = [[] for _ in range(n_envs)]
        self._monitor_returns = np.zeros(n_envs)
        self._monitor_start = time.time()
        self._actions = np.zeros((n_envs, 2), dtype=np.float32)

    def _set_task(self, index: int, task: np.ndarray) -> None:
        self._tasks[index] = task
        self._goals[index] = task

    def _draw_task(self, index: int) -> None:
        fixed = self._fixed_tasks[index]
        if fixed is not None:
            self._set_task(index, fixed)
            return
        rng = self._rngs[index]
        if rng is None:
            # As gymnasium does for an env reset without a seed: a generator from fresh entropy.
            rng = self._rngs[index] = np.random.default_rng()
        self._set_task(index, self.task_space.sample(rng))

    def _start_trials(self) -> None:
        for index in range(self.num_envs):
            self._draw_task(index)
            self.reset_infos[index] = {"task": self._tasks[index]}
        self._positions[:] = 0.0
        self._obs[:] = 0.0
        self._step_in_episode = 0
        self._episode_index = 0
        self._episode_returns[:] = 0.0
        self._trial_returns = [[] for _ in range(self.num_envs)]
        self._monitor_returns[:] = 0.0
        self._monitor_start = time.time()

    def reset(self) -> VecEnvObs:
        for index, seed in enumerate(self._seeds):
            if seed is not None:
                self._rngs[index] = np.random.default_rng(seed)
        self._start_trials()
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 2)

    def step_wait(self) -> VecEnvStepReturn:
        # In place, but the same floating-point operations as PointNavEnv.step and navigation_reward.
        move = np.clip(self._actions, -1.0, 1.0, dtype=np.float64)
        move *= STEP_SIZE
        self._positions += move
        np.subtract(self._positions, self._goals, out=self._delta)
        np.multiply(self._delta, self._delta, out=self._delta)
        distance = np.add(self._delta[:, 0], self._delta[:, 1], out=self._distance)
        np.sqrt(distance, out=distance)
        rewards = np.where(distance <= GOAL_RADIUS, 1.0 - distance, 0.0) if self.sparse else -distance
        self._episode_returns += rewards
        self._monitor_returns += rewards
        obs = self._obs
        obs[:, :2] = self._positions
        if self.episodes_per_trial:
            obs[:, 2:4] = self._actions
            obs[:, 4] = rewards
            obs[:, 5] = 0.0
        # DummyVecEnv adds "TimeLimit.truncated" to every info.
        infos: list[dict[str, Any]] = [{"task": task, "TimeLimit.truncated": False} for task in self._tasks]
        self._step_in_episode += 1
        if self._step_in_episode < self.max_episode_steps:
            return obs.copy(), rewards.astype(np.float32), np.zeros(self.num_envs, dtype=bool), infos
        trial_end = self._end_episodes(infos)
        return obs.copy(), rewards.astype(np.float32), np.full(self.num_envs, trial_end), infos

    def _end_episodes(self, infos: list[dict[str, Any]]) -> bool:
        """Book-keeping of the envs' inner episode end; returns whether the SB3 episodes (trials) ended."""
        length = self._step_in_episode
        self._step_in_episode = 0
        if self.episodes_per_trial:
            for index, info in enumerate(infos):
                episode_return = float(self._episode_returns[index])
                # Navigation never terminates: every episode ends at its time limit.
                info["inner_episode"] = {
                    "r": episode_return,
                    "l": length,
                    "index": self._episode_index,
                    "truncated": True,
                }
                self._trial_returns[index].append(episode_return)
            self._episode_returns[:] = 0.0
            self._episode_index += 1
            self._obs[:, 5] = 1.0
            if self._episode_index < self.episodes_per_trial:
                for index, info in enumerate(infos):
                    info["inner_terminal_observation"] = self._obs[index].copy()
                    info["inner_reset_info"] = {"task": self._tasks[index]}
                # Next inner episode on the same task: back to the origin.
                self._positions[:] = 0.0
                self._obs[:, :2] = 0.0
                return False
        wall_time = round(time.time() - self._monitor_start, 6)
        for index, info in enumerate(infos):
            info["TimeLimit.truncated"] = not self.episodes_per_trial
            info["episode"] = {
                "r": round(float(self._monitor_returns[index]), 6),
                "l": length * (self.episodes_per_trial or 1),
                "t": wall_time,
            }
            if self.episodes_per_trial:
                info["trial_episode_returns"] = self._trial_returns[index]
            info["terminal_observation"] = self._obs[index].copy()
        self._start_trials()
        return True

    def close(self) -> None:
        return None

    def _views_at(self, indices: VecEnvIndices) -> list[_TaskView]:
        return [self._views[index] for index in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(view, attr_name) for view in self._views_at(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"PointNavVecEnv does not support setting {attr_name!r}; use env_method('set_task', ...)")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list:
        return [getattr(view, method_name)(*method_args, **method_kwargs) for view in self._views_at(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        # It emits what Monitor (and TrialWrapper, with trials) would, so SB3's evaluate_policy reads its infos.
        emulated: tuple[type[gym.Wrapper], ...] = (Monitor, TrialWrapper) if self.episodes_per_trial else (Monitor,)
        return [issubclass(wrapper_class, emulated)] * len(list(self._get_indices(indices)))

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs


__all__ = ["GOAL_RADIUS", "MAX_EPISODE_STEPS", "PointNavEnv", "PointNavVecEnv", "SparsePointNavEnv"]
