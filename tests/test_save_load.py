"""Save/load round trips of every algorithm: the loaded model acts as the saved one, keeps its state and trains on."""

from __future__ import annotations

import operator
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_meta import MAML, RL2, VariBAD
from sb3_meta.envs import make_meta_vec_env
from tests.helpers import VARIBAD_SMALL as SMALL

NAV = "sb3_meta/PointNav-v0"


class Case(NamedTuple):
    """A small model of one algorithm, trained briefly before it is saved."""

    algorithm: type[BaseAlgorithm]
    policy: str
    episodes_per_trial: int | None  # None: no trials (MAML)
    n_envs: int
    kwargs: dict[str, Any]
    train_frames: int  # before saving
    iteration_frames: int  # frames of one iteration (rollout or meta-iteration)
    parameters: set[str]  # what get_parameters() lists, and so what save() writes as state dicts
    kept: tuple[str, ...]  # attributes (dotted) that load() restores, beyond the weights


CASES: dict[str, Case] = {
    "rl2": Case(
        RL2,
        "MlpRL2Policy",
        2,
        2,
        dict(n_steps=100, batch_size=300, policy_kwargs=dict(rnn_type="gru")),
        400,
        200,
        {"policy", "policy.optimizer"},
        ("policy.rnn_type", "n_steps", "reward_scaler.count", "reward_scaler.mean", "reward_scaler.var"),
    ),
    "varibad": Case(
        VariBAD,
        "MlpVariBADPolicy",
        2,
        4,
        SMALL,
        1400,  # whole trials (200 steps) reach the VAE buffer after 800 frames: then the VAE steps
        200,
        # VariBAD's VAE has its own optimiser, saved with it.
        {"policy", "vae", "policy.optimizer", "vae_optimizer"},
        ("kl_weight", "vae_batch_trials", "reward_scaler.count", "reward_scaler.mean", "reward_scaler.var"),
    ),
    "maml": Case(
        MAML,
        "MlpPolicy",
        None,
        4,
        dict(meta_batch_size=2, fast_batch_size=2, first_order=True),
        1600,
        800,  # 2 tasks x 2 episodes x 100 steps, before and after the inner step
        # TRPO sets the weights; the policy's own optimiser never steps and is not saved.
        {"policy"},
        ("meta_batch_size", "fast_batch_size", "first_order"),
    ),
}


def make_env(name: str, seed: int) -> Any:
    case = CASES[name]
    return make_meta_vec_env(NAV, n_envs=case.n_envs, seed=seed, episodes_per_trial=case.episodes_per_trial)


def make_model(name: str, seed: int) -> BaseAlgorithm:
    case = CASES[name]
    return case.algorithm(case.policy, make_env(name, seed), seed=seed, **case.kwargs)


def load(name: str, path: Path) -> BaseAlgorithm:
    return CASES[name].algorithm.load(path, env=make_env(name, seed=3))


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str], tuple[BaseAlgorithm, Path]]:
    """``saved(name)``: a model trained for ``train_frames`` and the path it was saved to (once per module)."""
    models: dict[str, tuple[BaseAlgorithm, Path]] = {}

    def get(name: str) -> tuple[BaseAlgorithm, Path]:
        if name not in models:
            model = make_model(name, seed=0)
            model.learn(CASES[name].train_frames)
            path = tmp_path_factory.mktemp(name) / name
            model.save(path)
            models[name] = model, path
        return models[name]

    return get


def assert_same_parameters(left: dict[str, dict], right: dict[str, dict]) -> None:
    """Module weights and optimiser states equal to the bit (optimisers' hyperparameters are settings, not state)."""
    assert left.keys() == right.keys()
    for name, params in left.items():
        if "state" in params:
            th.testing.assert_close(right[name]["state"], params["state"], rtol=0, atol=0, msg=name)
        else:
            assert params.keys() == right[name].keys(), name
            for key, tensor in params.items():
                th.testing.assert_close(right[name][key], tensor, rtol=0, atol=0, msg=f"{name}.{key}")


@pytest.mark.parametrize("name", list(CASES))
def test_loaded_model_acts_as_the_saved_one(name, saved):
    model, path = saved(name)
    loaded = load(name, path)
    assert type(loaded.policy) is type(model.policy)
    # 150 steps cross the end of the first inner episode, where recurrent policies keep their state.
    env = make_env(name, seed=1)
    obs, states, starts = env.reset(), (None, None), np.ones(env.num_envs, dtype=bool)
    for _ in range(150):
        action, state = model.predict(obs, state=states[0], episode_start=starts, deterministic=True)
        loaded_action, loaded_state = loaded.predict(obs, state=states[1], episode_start=starts, deterministic=True)
        np.testing.assert_array_equal(action, loaded_action)
        if state is not None:
            for tensor, loaded_tensor in zip(state, loaded_state, strict=True):
                np.testing.assert_array_equal(tensor, loaded_tensor)
        states = (state, loaded_state)
        obs, _, starts, _ = env.step(action)


@pytest.mark.parametrize("name", list(CASES))
def test_weights_optimiser_states_and_settings_round_trip(name, saved):
    model, path = saved(name)
    params = model.get_parameters()
    assert set(params) == CASES[name].parameters
    for optimizer in (group for group in params if "optimizer" in group):
        assert params[optimizer]["state"], f"{optimizer} has stepped, so that its state is compared"
    loaded = load(name, path)
    assert_same_parameters(params, loaded.get_parameters())
    for attribute in CASES[name].kept:
        value = operator.attrgetter(attribute)
        assert value(loaded) == value(model), attribute


@pytest.mark.parametrize("name", list(CASES))
def test_set_parameters_gives_another_model_the_weights(name, saved):
    model, _ = saved(name)
    params = model.get_parameters()
    other = make_model(name, seed=5)
    other.set_parameters(params)
    assert_same_parameters(params, other.get_parameters())


def test_varibad_lists_its_vae_weights_once(saved):
    # The VAE lives in the policy (which predicts with it) but trains with its own optimiser: its weights are listed
    # under "vae" alone.
    model, _ = saved("varibad")
    assert not any(key.startswith("vae.") for key in model.get_parameters()["policy"])


@pytest.mark.parametrize("name", list(CASES))
def test_loaded_model_trains_on(name, saved):
    model, path = saved(name)
    loaded = load(name, path)
    loaded.learn(CASES[name].iteration_frames, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps + CASES[name].iteration_frames
