"""The reference hyper-parameters of every algorithm and env: rl-baselines3-zoo files shipped with the package."""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any

import torch
import yaml

#: The packaged rl-zoo hyper-parameter files, one per algorithm (``rl2.yml``, ``varibad.yml``, ``maml.yml``).
ZOO_CONFIG_DIR = Path(__file__).resolve().parents[1] / "zoo_configs"
#: Keys of an rl-zoo hyper-parameter entry that describe the envs rather than the algorithm.
ENV_KEYS = ("n_envs", "env_kwargs")
#: Keys of an rl-zoo entry that neither the env nor the algorithm constructor takes.
ZOO_KEYS = ("n_timesteps", "policy")


def load_zoo_hyperparams(path: str | os.PathLike, env_id: str) -> dict[str, Any]:
    """
    Read the hyper-parameters of one env from an rl-baselines3-zoo format file (top-level keys are env ids).

    :param path: the YAML file, e.g. ``ZOO_CONFIG_DIR / "rl2.yml"``
    :param env_id: the env id whose entry to read
    :return: a copy of the entry (``n_timesteps``, ``policy``, ``n_envs``, ``env_kwargs``, algorithm arguments...)
    """
    with open(path) as file:
        entries = yaml.safe_load(file) or {}
    if env_id not in entries:
        raise ValueError(f"No hyper-parameters for {env_id!r} in {path}; it has: {', '.join(map(str, entries))}")
    return copy.deepcopy(entries[env_id])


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


def algorithm_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """:return: the constructor arguments of an rl-zoo entry (env and zoo keys left out, ``policy_kwargs`` parsed)"""
    kwargs = {key: value for key, value in hyperparams.items() if key not in ENV_KEYS + ZOO_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = parse_policy_kwargs(kwargs["policy_kwargs"])
    return kwargs
