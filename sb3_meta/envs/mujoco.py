"""MuJoCo meta-envs on gymnasium's v5 bodies: cheetah velocity, cheetah direction, ant direction."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from gymnasium.envs.mujoco.ant_v5 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

from sb3_meta.envs.meta_env import MetaEnv
from sb3_meta.envs.tasks import DIRECTION_SPLITS, VELOCITY_SPLITS, Interval, TaskSpace

#: MuJoCo warnings known to be harmless here: MuJoCo 4 deprecates the ``settotalmass`` compiler attribute of
#: gymnasium's v5 XML files, and says so each time a body is built (once per env and per worker); the masses are the
#: same either way.
HARMLESS_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def _forward_mujoco_warning(message: str) -> None:
    if any(known in message for known in HARMLESS_MUJOCO_WARNINGS):
        return
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


# Without a handler MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory; as Python warnings they
# can be filtered and are shown once per place. The known harmless one is dropped, every other one is forwarded.
if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_forward_mujoco_warning)


class _MujocoMetaEnv(MetaEnv):
    """Task handling shared by the MuJoCo meta-envs: the task is drawn after the body is reset."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)  # type: ignore[misc]
        self._reset_task(options)
        info["task"] = self._task.copy()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.float64, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)  # type: ignore[misc]
        info["task"] = self._task.copy()
        return obs, reward, terminated, truncated, info

    # Pickled whole, the simulator's state included, where gymnasium's EzPickle would build a fresh env from the
    # constructor's arguments: a training snapshot (sb3_meta.common.snapshots) continues the running episodes.
    def __getstate__(self) -> dict[str, Any]:
        return self.__dict__.copy()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


class HalfCheetahVelEnv(_MujocoMetaEnv, HalfCheetahEnv):
    """
    Run at a goal velocity ``v*``: reward ``-|v_x - v*| - 0.05 * sum(a^2)``; the task is ``[v*]``.

    :param split: goal-velocity split: ``"[-3,-2]"`` ... ``"[2,3]"``, an explicit range such as ``"[0.5,1.5]"``, or a
        ``TaskSpace``
    :param task: pin the env to this goal velocity
    :param kwargs: passed to gymnasium's ``HalfCheetahEnv`` (v5)
    """

    splits = VELOCITY_SPLITS
    range_space = Interval

    def __init__(
        self, split: str | TaskSpace = "[0,1]", task: Sequence[float] | np.ndarray | None = None, **kwargs: Any
    ) -> None:
        self._init_task(split, task)
        kwargs.setdefault("ctrl_cost_weight", 0.05)
        HalfCheetahEnv.__init__(self, **kwargs)

    def _get_rew(self, x_velocity: float, action: np.ndarray) -> tuple[float, dict[str, float]]:
        forward_reward = -abs(x_velocity - self._task[0])
        ctrl_cost = self.control_cost(action)
        return forward_reward - ctrl_cost, {"reward_forward": forward_reward, "reward_ctrl": -ctrl_cost}


class HalfCheetahDirEnv(_MujocoMetaEnv, HalfCheetahEnv):
    """
    Run as fast as possible in direction ``d`` in {-1, +1}: reward ``d * v_x - 0.05 * sum(a^2)``; the task is ``[d]``.

    :param split: ``"forward"``, ``"backward"``, ``"both"``, or a ``TaskSpace``
    :param task: pin the env to this direction
    :param kwargs: passed to gymnasium's ``HalfCheetahEnv`` (v5)
    """

    splits = DIRECTION_SPLITS

    def __init__(
        self, split: str | TaskSpace = "both", task: Sequence[float] | np.ndarray | None = None, **kwargs: Any
    ) -> None:
        self._init_task(split, task)
        kwargs.setdefault("ctrl_cost_weight", 0.05)
        HalfCheetahEnv.__init__(self, **kwargs)

    def _get_rew(self, x_velocity: float, action: np.ndarray) -> tuple[float, dict[str, float]]:
        forward_reward = self._task[0] * x_velocity
        ctrl_cost = self.control_cost(action)
        return forward_reward - ctrl_cost, {"reward_forward": forward_reward, "reward_ctrl": -ctrl_cost}


class AntDirEnv(_MujocoMetaEnv, AntEnv):
    """
    Walk along ``d * x`` for ``d`` in {-1, +1}, with Ant-v5's costs: reward ``d * v_x + 1 - 0.5 * sum(a^2)
    - 5e-4 * sum(clip(cfrc_ext, -1, 1)^2)``; terminates when the torso height leaves ``[0.2, 1.0]``. The task is
    ``[d]`` (not an angle: the reference code's ``(cos d, sin d)`` is a quirk not repeated).

    It observes what the VariBAD reference code's ant observes, ``qpos[2:]`` and ``qvel`` (27 numbers): Ant-v5's
    contact forces (78 more) are left out of the observation, and still enter the reward's contact cost.

    :param split: ``"forward"``, ``"backward"``, ``"both"``, or a ``TaskSpace``
    :param task: pin the env to this direction
    :param kwargs: passed to gymnasium's ``AntEnv`` (v5)
    """

    splits = DIRECTION_SPLITS

    def __init__(
        self, split: str | TaskSpace = "both", task: Sequence[float] | np.ndarray | None = None, **kwargs: Any
    ) -> None:
        self._init_task(split, task)
        kwargs.setdefault("include_cfrc_ext_in_observation", False)
        AntEnv.__init__(self, **kwargs)

    def _get_rew(self, x_velocity: float, action: np.ndarray) -> tuple[float, dict[str, float]]:
        forward_reward = self._task[0] * x_velocity
        ctrl_cost = self.control_cost(action)
        contact_cost = self.contact_cost
        reward = forward_reward + self.healthy_reward - ctrl_cost - contact_cost
        return reward, {
            "reward_forward": forward_reward,
            "reward_ctrl": -ctrl_cost,
            "reward_contact": -contact_cost,
            "reward_survive": self.healthy_reward,
        }
