"""A checkpoint knows its env: load it anywhere and adapt it by naming a split, with no env built by hand."""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile

import numpy as np
import pytest

from sb3_meta.adaptation import adaptation_env
from sb3_meta.common.checkpoints import checkpoint_algorithm
from sb3_meta.envs import make_meta_vec_env, pinned_task
from tests.helpers import SMALL

NAV = "sb3_meta/PointNav-v0"


def _trained(algorithm: str, tmp_path, **env_kwargs):
    cls, policy, kwargs = SMALL[algorithm]
    trials = {} if algorithm == "maml" else {"episodes_per_trial": 2}
    env = make_meta_vec_env(env_kwargs.pop("env_id", NAV), n_envs=4, seed=0, **trials, **env_kwargs)
    model = cls(policy, env, seed=0, **kwargs)
    path = tmp_path / f"{algorithm}.zip"
    model.save(path)
    return cls, path


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_the_checkpoint_records_its_env(algorithm, tmp_path):
    cls, path = _trained(algorithm, tmp_path, split="left")
    loaded = cls.load(path)  # no env
    trials = None if algorithm == "maml" else 2
    assert loaded.meta_env == {"env_id": NAV, "split": "left", "episodes_per_trial": trials, "pad_to": None}


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_adapt_by_naming_a_split(algorithm, tmp_path):
    cls, path = _trained(algorithm, tmp_path, split="left")
    loaded = cls.load(path)
    options = {"total_timesteps": 400, "split": "right", "n_eval_trials": 2, "seed": 1}
    result = loaded.adapt_ood(mode="gradient", eval_freq=400, **options)
    assert result.split == "right" and result.mode == "gradient" and len(result.curve) >= 2
    # The drawn task is one of the split's (right: goals on the arc of angles [-pi/4, pi/4]) and depends on the seed.
    angle = np.arctan2(result.task[1], result.task[0])
    assert abs(angle) <= np.pi / 4 + 1e-9
    again = cls.load(path).adapt_ood(mode="gradient", **options)
    assert again.task == result.task
    in_context = cls.load(path).adapt_ood(mode="in_context", total_timesteps=400, n_eval_trials=2)
    assert in_context.split == "left" and in_context.task is None  # the meta-training split by default


def test_adaptation_env_pins_a_given_task_and_keeps_the_trials(tmp_path):
    cls, path = _trained("rl2", tmp_path, split="left")
    env = adaptation_env(cls.load(path), "in_context", split="up", task=[0.0, 1.0])
    assert env.num_envs == 4 and env.get_attr("episodes_per_trial", indices=[0]) == [2]
    assert np.array_equal(pinned_task(env), [0.0, 1.0])


def test_another_body_through_the_recorded_padding(tmp_path):
    cls, path = _trained(
        "rl2", tmp_path, env_id="sb3_meta/HalfCheetahDir-v0", split="both", pad_to="sb3_meta/AntDir-v1"
    )
    loaded = cls.load(path)
    assert loaded.meta_env["pad_to"] is not None
    env = adaptation_env(loaded, "gradient", env_id="sb3_meta/AntDir-v1", split="forward")
    assert env.observation_space == loaded.observation_space and np.array_equal(pinned_task(env), [1.0])


def test_errors(tmp_path):
    cls, path = _trained("rl2", tmp_path, split="left")
    loaded = cls.load(path)
    env = make_meta_vec_env(NAV, n_envs=4, episodes_per_trial=2, task=[1.0, 0.0])
    with pytest.raises(ValueError, match="either env or split"):
        loaded.adapt_ood(env, "gradient", 400, split="right")
    with pytest.raises(TypeError, match="needs a mode and total_timesteps"):
        loaded.adapt_ood(split="right")
    with pytest.raises(ValueError, match="Unknown split"):
        loaded.adapt_ood(mode="in_context", total_timesteps=400, split="sideways")
    loaded.meta_training_env = None  # as a checkpoint of an older version
    with pytest.raises(ValueError, match="does not record the env"):
        loaded.adapt_ood(mode="in_context", total_timesteps=400, split="right")


def test_a_checkpoint_of_a_retired_env_is_refused(tmp_path):
    # Models of sb3_meta/AntDir-v0 observed 105 numbers where AntDir-v1 observes the reference's 27.
    cls, path = _trained("rl2", tmp_path, split="left")
    loaded = cls.load(path)
    loaded.meta_training_env = {**loaded.meta_env, "env_id": "sb3_meta/AntDir-v0", "split": "both"}
    with pytest.raises(ValueError, match="'sb3_meta/AntDir-v0' is retired: it observed 105 numbers"):
        loaded.adapt_ood(mode="gradient", total_timesteps=400, split="forward")


def test_the_algorithm_of_a_checkpoint_is_read_without_unpickling(tmp_path):
    # SB3 stores what JSON cannot hold as base64 cloudpickle in the "data" member: reading the algorithm's name must
    # not unpickle it (a pickle runs code as it loads).
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    data = {
        "meta_algorithm": "RL2",
        "policy_class": {":type:": "x", ":serialized:": base64.b64encode(pickle.dumps(Payload())).decode()},
    }
    path = tmp_path / "checkpoint.zip"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
    assert checkpoint_algorithm(path) == "RL2" and not marker.exists()
    with open(path, "rb") as file:
        file.seek(3)
        assert checkpoint_algorithm(file) == "RL2" and file.tell() == 3  # a file object is left where it was
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("other", "{}")
    with pytest.raises(ValueError, match="no 'data' member"):
        checkpoint_algorithm(path)
