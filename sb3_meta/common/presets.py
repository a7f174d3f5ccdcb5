"""
The reference hyper-parameters of every algorithm and env (rl-baselines3-zoo files shipped with the package), and the
one way sb3-meta builds a model from such an entry: ``preset``, ``check_hyperparams``, ``make_env``, ``make_model``
(``Algorithm.from_preset``, the study's jobs, the command line and the benchmarks all go through them).
"""

from __future__ import annotations

import ast
import copy
import functools
import importlib
import inspect
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import yaml
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.files import SafeLoader
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.registry import algorithm_entry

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
    entries = _zoo_file(*_file_version(path))
    if env_id not in entries:
        raise ValueError(f"No hyper-parameters for {env_id!r} in {path}; it has: {', '.join(map(str, entries))}")
    return copy.deepcopy(entries[env_id])


def _file_version(path: str | os.PathLike) -> tuple[str, int, int]:
    """:return: the file's resolved path, modification time and size: a file edited since is read again"""
    resolved = Path(path).resolve()
    status = resolved.stat()
    return str(resolved), status.st_mtime_ns, status.st_size


@functools.lru_cache(maxsize=64)
def _zoo_file(path: str, mtime_ns: int, size: int) -> dict[str, Any]:
    """A zoo file's entries, parsed once per version of the file (a study reads each file for every algorithm)."""
    with open(path) as file:
        return yaml.load(file, Loader=SafeLoader) or {}


def preset(algorithm: str, env_id: str, zoo_dir: str | os.PathLike = ZOO_CONFIG_DIR) -> dict[str, Any]:
    """
    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param env_id: the env id whose entry to read
    :param zoo_dir: a folder of zoo files (default: the packaged presets)
    :return: a copy of the algorithm's rl-zoo entry for ``env_id`` (``load_zoo_hyperparams`` of its zoo file)
    """
    return load_zoo_hyperparams(Path(zoo_dir) / algorithm_entry(algorithm).zoo_file, env_id)


#: Where a ``policy_kwargs`` string may take classes from, by the dotted prefix it names them with, and which classes.
_CLASS_SOURCES: dict[str, tuple[Any, type]] = {
    "nn": (torch.nn, torch.nn.Module),
    "th.nn": (torch.nn, torch.nn.Module),
    "torch.nn": (torch.nn, torch.nn.Module),
    "th.optim": (torch.optim, torch.optim.Optimizer),
    "torch.optim": (torch.optim, torch.optim.Optimizer),
}


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """
    Read an rl-zoo ``policy_kwargs`` string such as ``"dict(net_arch=[64, 64], activation_fn=nn.Tanh)"`` as data:
    literals (numbers, strings, booleans, ``None``, lists, tuples, dicts), ``dict(key=value, ...)``, and torch classes
    named as rl-zoo's files name them (``nn.Tanh``, ``th.nn.ReLU``, ``th.optim.Adam``). Anything else, a call or a
    name of another kind, is refused with a ``ValueError``: unlike rl-zoo, which evaluates the string, nothing in it
    runs.

    :param text: the expression
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as error:
        raise ValueError(f"policy_kwargs {text!r} is not a valid expression: {error.msg}") from None
    value = _policy_kwargs_value(tree.body, text)
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs {text!r} must give a dict, got {type(value).__name__}")
    return value


def _policy_kwargs_value(node: ast.expr, text: str) -> Any:
    """:return: the value of one node of a ``policy_kwargs`` expression (see ``parse_policy_kwargs``)"""
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        operand = _policy_kwargs_value(node.operand, text)
        if isinstance(operand, (int, float)) and not isinstance(operand, bool):
            return -operand if isinstance(node.op, ast.USub) else operand
    elif isinstance(node, (ast.List, ast.Tuple)):
        items = [_policy_kwargs_value(item, text) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    elif isinstance(node, ast.Dict) and all(key is not None for key in node.keys):
        return {
            _policy_kwargs_value(key, text): _policy_kwargs_value(value, text)  # type: ignore[arg-type]
            for key, value in zip(node.keys, node.values, strict=True)
        }
    elif (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "dict"
        and not node.args
        and all(keyword.arg is not None for keyword in node.keywords)
    ):
        return {keyword.arg: _policy_kwargs_value(keyword.value, text) for keyword in node.keywords}
    elif isinstance(node, ast.Attribute):
        prefix, name = ast.unparse(node.value), node.attr
        if prefix in _CLASS_SOURCES and not name.startswith("_"):
            module, base = _CLASS_SOURCES[prefix]
            found = getattr(module, name, None)
            if isinstance(found, type) and issubclass(found, base):
                return found
    accepted = "literals, dict(...), and torch.nn module or torch.optim optimizer classes such as nn.Tanh"
    raise ValueError(f"policy_kwargs {text!r}: {ast.unparse(node)!r} is not allowed; accepted: {accepted}")


def algorithm_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """:return: the constructor arguments of an rl-zoo entry (env and zoo keys left out, ``policy_kwargs`` parsed)"""
    kwargs = {key: value for key, value in hyperparams.items() if key not in ENV_KEYS + ZOO_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = parse_policy_kwargs(kwargs["policy_kwargs"])
    return kwargs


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


def constructor_parameters(cls: type) -> dict[str, inspect.Parameter]:
    """
    :return: the named constructor parameters of an algorithm class, following ``**kwargs`` up its base classes (RL2
        passes them to TrialRecurrentPPO, and so on); a name takes the parameter of the first class that names it
    """
    found: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        parameters = inspect.signature(init).parameters.values()
        for p in parameters:
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
                found.setdefault(p.name, p)
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return found


def accepted_hyperparams(cls: type) -> set[str]:
    """:return: the constructor arguments of an algorithm class (``constructor_parameters``) but ``policy``, ``env``"""
    return set(constructor_parameters(cls)) - {"self", "policy", "env"}


def check_hyperparams(algorithm: str | type, hyperparams: Mapping[str, Any]) -> None:
    """
    Check an rl-zoo entry before anything is built from it: every key one the algorithm's constructor or the envs
    take, a ``policy``, ``n_envs`` a positive integer, ``env_kwargs`` a mapping and ``policy_kwargs`` readable.

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``) or its class
    :param hyperparams: the rl-zoo entry
    :raises ValueError: naming the bad key or value and what is accepted
    """
    cls = algorithm if isinstance(algorithm, type) else algorithm_class(algorithm)
    unknown = sorted(set(hyperparams) - accepted_hyperparams(cls) - set(ENV_KEYS) - set(ZOO_KEYS))
    if unknown:
        accepted = ", ".join(sorted(accepted_hyperparams(cls) | set(ENV_KEYS) | set(ZOO_KEYS)))
        raise ValueError(f"Unknown {cls.__name__} hyper-parameter(s) {', '.join(unknown)}; accepted: {accepted}")
    if "policy" not in hyperparams:
        raise ValueError("the entry names no policy (rl-zoo's key policy, e.g. MlpPolicy)")
    n_envs = hyperparams.get("n_envs", 1)
    if isinstance(n_envs, bool) or not isinstance(n_envs, int) or n_envs < 1:
        raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}")
    env_kwargs = hyperparams.get("env_kwargs")
    if env_kwargs is not None and not isinstance(env_kwargs, Mapping):
        raise ValueError(f"env_kwargs must be a mapping of env options, got {env_kwargs!r}")
    algorithm_kwargs(dict(hyperparams))  # parses policy_kwargs: a ValueError names what it cannot read


def make_model(
    algorithm: str | type, hyperparams: Mapping[str, Any], env: VecEnv, seed: int | None, verbose: int = 0
) -> Any:
    """
    A freshly initialised model from an rl-zoo entry (checked by ``check_hyperparams``): ``policy`` and the
    algorithm's arguments (env keys left out).

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``) or its class
    :param hyperparams: the rl-zoo entry
    :param env: the env to train on
    :param seed: the model's seed
    :param verbose: SB3 verbosity, unless the entry sets it
    """
    cls = algorithm if isinstance(algorithm, type) else algorithm_class(algorithm)
    check_hyperparams(cls, hyperparams)
    kwargs = {"verbose": verbose, **algorithm_kwargs(dict(hyperparams))}
    return cls(hyperparams["policy"], env, seed=seed, **kwargs)
