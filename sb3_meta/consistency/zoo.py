"""
rl-baselines3-zoo hyper-parameter entries made into models and envs, for the study and the CLI alike.

A zoo file (``zoo_configs/ALGO.yml``) maps env ids to entries: ``policy``, ``n_timesteps``, the env keys (``n_envs``,
``env_kwargs``: the meta-env's ``gym.make`` options, ``episodes_per_trial`` among them) and the algorithm's constructor
arguments. The algorithm's class comes from its registry entry (``sb3_meta.registry.ALGORITHMS``), imported here,
above the algorithms' layer.
"""

from __future__ import annotations

import copy
import importlib
import inspect
import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import yaml
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.registry import algorithm_entry

#: Keys of an rl-zoo hyper-parameter entry that describe the envs rather than the algorithm.
ENV_KEYS = ("n_envs", "env_kwargs")
#: Keys of an rl-zoo entry that neither the env nor the algorithm constructor takes.
ZOO_KEYS = ("n_timesteps", "policy")


def algorithm_class(name: str) -> type[Any]:
    """
    :param name: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :return: its class, imported from its entry's ``class_path``; ``ValueError`` naming the accepted names
    """
    module, class_name = algorithm_entry(name).class_path.split(":")
    return getattr(importlib.import_module(module), class_name)


def load_zoo_hyperparams(path: str | os.PathLike, env_id: str) -> dict[str, Any]:
    """
    Read the hyper-parameters of one env from an rl-baselines3-zoo format file (top-level keys are env ids).

    :param path: the YAML file, e.g. ``zoo_configs/rl2.yml``
    :param env_id: the env id whose entry to read
    :return: a copy of the entry (``n_timesteps``, ``policy``, ``n_envs``, ``env_kwargs``, algorithm arguments...)
    """
    with open(path) as file:
        entries = yaml.safe_load(file) or {}
    if env_id not in entries:
        raise ValueError(f"No hyper-parameters for {env_id!r} in {path}; it has: {', '.join(map(str, entries))}")
    return copy.deepcopy(entries[env_id])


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


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """
    Read an rl-zoo ``policy_kwargs`` string such as ``"dict(net_arch=[64, 64], activation_fn=nn.Tanh)"``: rl-zoo
    evaluates it as Python with ``torch.nn`` as ``nn``; so does this, with nothing else in scope.

    :param text: the expression
    """
    try:
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": torch.nn, "th": torch})
    except Exception as error:
        raise ValueError(f"policy_kwargs {text!r} is not a valid expression: {error}") from None
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs {text!r} must give a dict, got {type(value).__name__}")
    return value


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


def make_model(algorithm: str, hyperparams: Mapping[str, Any], env: VecEnv, seed: int, verbose: int = 0) -> Any:
    """
    A freshly initialised model from an rl-zoo entry: ``policy`` and the algorithm's arguments (env keys left out).

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param hyperparams: the rl-zoo entry
    :param env: the env to train on
    :param seed: the model's seed
    :param verbose: SB3 verbosity
    """
    kwargs = {k: v for k, v in hyperparams.items() if k not in ENV_KEYS + ZOO_KEYS}
    cls = algorithm_class(algorithm)
    unknown = sorted(set(kwargs) - accepted_hyperparams(cls))
    if unknown:
        accepted = ", ".join(sorted(accepted_hyperparams(cls) | set(ENV_KEYS) | set(ZOO_KEYS)))
        raise ValueError(f"Unknown {cls.__name__} hyper-parameter(s) {', '.join(unknown)}; accepted: {accepted}")
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = parse_policy_kwargs(kwargs["policy_kwargs"])
    return cls(hyperparams["policy"], env, seed=seed, verbose=verbose, **kwargs)
