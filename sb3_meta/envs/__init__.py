"""
The paper's meta-env suite: task spaces and splits, meta-envs, trials, padding and vectorised envs, registered with
gymnasium on import.
"""

import importlib

from sb3_meta.envs.meta_env import KEEP_TASK, MetaEnv
from sb3_meta.envs.navigation import PointNavEnv, PointNavVecEnv, SparsePointNavEnv
from sb3_meta.envs.tasks import (
    DIRECTION_SPLITS,
    NAVIGATION_SPLITS,
    VELOCITY_SPLITS,
    Arc,
    DiscreteChoice,
    GoalSet,
    Interval,
    TaskSpace,
    parse_split,
)
from sb3_meta.envs.vec_env import (
    META_ENVS,
    MetaEnvEntryPoint,
    check_env_id,
    describe_meta_vec_env,
    env_sizes,
    get_action_mask,
    make_meta_env,
    make_meta_vec_env,
    pinned_task,
    unwrapped_meta_env,
)
from sb3_meta.envs.wrappers import PadObservationAction, TrialObsLayout, TrialWrapper, trial_observation_space
from sb3_meta.registry import register_envs

register_envs()

#: The MuJoCo and Meta-World meta-envs, imported when first named: MuJoCo loads its simulator only for them.
_LAZY_ENVS = {
    "AntDirEnv": "mujoco",
    "HalfCheetahDirEnv": "mujoco",
    "HalfCheetahVelEnv": "mujoco",
    "MetaWorldML1Env": "metaworld",
    "MetaWorldML10Env": "metaworld",
}


def __getattr__(name: str) -> type:
    if name in _LAZY_ENVS:
        module = importlib.import_module(f"sb3_meta.envs.{_LAZY_ENVS[name]}")
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DIRECTION_SPLITS",
    "KEEP_TASK",
    "META_ENVS",
    "NAVIGATION_SPLITS",
    "VELOCITY_SPLITS",
    "AntDirEnv",
    "Arc",
    "DiscreteChoice",
    "GoalSet",
    "HalfCheetahDirEnv",
    "HalfCheetahVelEnv",
    "Interval",
    "MetaEnv",
    "MetaEnvEntryPoint",
    "MetaWorldML1Env",
    "MetaWorldML10Env",
    "PadObservationAction",
    "PointNavEnv",
    "PointNavVecEnv",
    "SparsePointNavEnv",
    "TaskSpace",
    "TrialObsLayout",
    "TrialWrapper",
    "check_env_id",
    "describe_meta_vec_env",
    "env_sizes",
    "get_action_mask",
    "make_meta_env",
    "make_meta_vec_env",
    "parse_split",
    "pinned_task",
    "register_envs",
    "trial_observation_space",
    "unwrapped_meta_env",
]
