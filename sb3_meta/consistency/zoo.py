"""rl-zoo hyper-parameter entries made into models and envs, for the study and the CLI alike."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping, Sequence
from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.presets import ENV_KEYS, ZOO_KEYS, algorithm_kwargs
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.registry import algorithm_entry


def algorithm_class(name: str) -> type[Any]:
    """
    :param name: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :return: its class, imported from its entry's ``class_path``; ``ValueError`` naming the accepted names
    """
    module, class_name = algorithm_entry(name).class_path.split(":")
    return getattr(importlib.import_module(module), class_name)


def make_env(
    hyperparams: Mapping[str, Any],
    env_id: str,
    split: str | None = None,
    seed: int | None = None,
    task: Sequence[float] | None = None,
    pad_to: str | None = None,
) -> VecEnv:
    """
    Build the vectorised env of an rl-zoo entry (``n_envs``, ``env_kwargs`` with ``episodes_per_trial`` for trials).

    :param hyperparams: the rl-zoo entry
    :param env_id: the env id
    :param split: the task split (``None``: the env's default split)
    :param seed: seed of the envs
    :param task: pin every env to this task (a single-task env)
    :param pad_to: pad observations and actions to those of this env id
    """
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    if task is not None:
        env_kwargs["task"] = list(task)
    return make_meta_vec_env(
        env_id,
        split=split,
        n_envs=hyperparams.get("n_envs", 1),
        seed=seed,
        pad_to=pad_to,
        **env_kwargs,
    )


def accepted_hyperparams(cls: type) -> set[str]:
    """
    :return: the constructor arguments of an algorithm class, following ``**kwargs`` up its base classes (RL2 passes
        them to TrialRecurrentPPO, and so on), less ``policy`` and ``env``
    """
    accepted: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        parameters = inspect.signature(init).parameters.values()
        accepted |= {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return accepted - {"self", "policy", "env", "_init_setup_model"}


def check_hyperparams(algorithm: str, hyperparams: Mapping[str, Any]) -> None:
    """
    Check an rl-zoo entry before anything is built from it: every key one the algorithm's constructor or the envs
    take, a ``policy``, ``n_envs`` a positive integer, ``env_kwargs`` a mapping and ``policy_kwargs`` readable.

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param hyperparams: the rl-zoo entry
    :raises ValueError: naming the bad key or value and what is accepted
    """
    cls = algorithm_class(algorithm)
    unknown = sorted(set(hyperparams) - accepted_hyperparams(cls) - set(ENV_KEYS) - set(ZOO_KEYS))
    if unknown:
        accepted = ", ".join(sorted(accepted_hyperparams(cls) | set(ENV_KEYS) | set(ZOO_KEYS)))
        raise ValueError(f"Unknown {cls.__name__} hyper-parameter(s) {', '.join(unknown)}; accepted: {accepted}")
    if "policy" not in hyperparams:
        raise ValueError(
            f"the entry names no policy (rl-zoo's key policy, as in {algorithm_entry(algorithm).zoo_file})"
        )
    n_envs = hyperparams.get("n_envs", 1)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    env_kwargs = hyperparams.get("env_kwargs")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(f"env_kwargs must be a mapping of env options, got {env_kwargs!r}")
    algorithm_kwargs(dict(hyperparams))  # parses policy_kwargs: a ValueError names what it cannot read


def make_model(algorithm: str, hyperparams: Mapping[str, Any], env: VecEnv, seed: int, verbose: int = 0) -> Any:
    """
    A freshly initialised model from an rl-zoo entry: ``policy`` and the algorithm's arguments (env keys left out).

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param hyperparams: the rl-zoo entry
    :param env: the env to train on
    :param seed: the model's seed
    :param verbose: SB3 verbosity
    """
    cls = algorithm_class(algorithm)
    check_hyperparams(algorithm, hyperparams)
    return cls(hyperparams["policy"], env, seed=seed, verbose=verbose, **algorithm_kwargs(dict(hyperparams)))
