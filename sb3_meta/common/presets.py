"""The reference hyper-parameters of every algorithm and env: rl-baselines3-zoo files shipped with the package."""

from __future__ import annotations

import ast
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
