"""Determinism on CPU: the same seed gives the same learning curve and the same weights, for every algorithm."""

from __future__ import annotations

from typing import Any

import pytest
import torch as th

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.adaptation import AdaptationCallback, adapt_ood
from sb3_meta.envs import make_meta_vec_env
from tests.helpers import VARIBAD_SMALL

NAV = "sb3_meta/PointNav-v0"

#: Small settings of each algorithm: (class, policy, episodes per trial, n_envs, keyword arguments).
SETTINGS: dict[str, tuple[type, str, int | None, int, dict[str, Any]]] = {
    "rl2": (RL2, "MlpRL2Policy", 2, 2, dict(n_steps=100, batch_size=100, policy_kwargs=dict(hidden_size=16))),
    "varibad": (VariBAD, "MlpVariBADPolicy", 2, 2, {**VARIBAD_SMALL, "n_steps": 100, "vae_batch_trials": 2}),
    "maml": (MAML, "MlpPolicy", None, 4, dict(meta_batch_size=2, fast_batch_size=2)),
}


def _env(name: str, seed: int, split: str = "left", **kwargs: Any) -> Any:
    _, _, episodes_per_trial, n_envs, _ = SETTINGS[name]
    return make_meta_vec_env(
        NAV, split=split, n_envs=n_envs, seed=seed, episodes_per_trial=episodes_per_trial, **kwargs
    )


def _meta_train(name: str, seed: int) -> tuple[Any, list[int], list[float]]:
    algorithm, policy, _, _, kwargs = SETTINGS[name]
    model = algorithm(policy, _env(name, seed), seed=seed, **kwargs)
    callback = AdaptationCallback(_env(name, seed + 1), eval_freq=400, n_eval_trials=2)
    # MAML's meta-iteration is 800 frames (2 tasks x 2 episodes, before and after the inner step): two of them.
    model.learn(1600 if name == "maml" else 800, callback=callback)
    return model, callback.frames, callback.returns


def _assert_same_weights(left: Any, right: Any) -> None:
    for (key, a), b in zip(left.policy.state_dict().items(), right.policy.state_dict().values(), strict=True):
        assert th.equal(a, b), key


@pytest.mark.parametrize("name", list(SETTINGS))
def test_same_seed_same_meta_training_curve(name):
    first, frames, returns = _meta_train(name, seed=3)
    second, frames_again, returns_again = _meta_train(name, seed=3)
    assert frames == frames_again and len(frames) >= 3
    assert returns == returns_again
    _assert_same_weights(first, second)
    _, _, other_returns = _meta_train(name, seed=4)
    assert other_returns != returns  # the seed matters: the check above could fail


@pytest.mark.parametrize("name", list(SETTINGS))
def test_same_seed_same_gradient_adaptation_curve(name, tmp_path):
    model, _, _ = _meta_train(name, seed=5)
    model.save(tmp_path / name)
    algorithm = SETTINGS[name][0]
    curves = []
    for _ in range(2):
        env = _env(name, seed=7, split="right", task=[1.0, 0.0])
        loaded = algorithm.load(tmp_path / name, env=env)
        result = adapt_ood(loaded, env, "gradient", 800, eval_freq=400, n_eval_trials=2, seed=7)
        curves.append(result.curve)
    assert curves[0] == curves[1]
