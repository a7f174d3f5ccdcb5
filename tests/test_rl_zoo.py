"""rl-baselines3-zoo with sb3-meta's algorithms: training from zoo_configs/, its logs read both ways, -optimize."""

from __future__ import annotations

import argparse
import inspect
import subprocess
import sys
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import rl_zoo3
import yaml
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

from sb3_meta import rl_zoo
from sb3_meta.cli import main
from sb3_meta.common.presets import algorithm_class, load_zoo_hyperparams
from sb3_meta.registry import ALGORITHMS, ENVS
from tests.helpers import TINY

REPO = Path(__file__).resolve().parents[1]
NAV = "sb3_meta/PointNav-v0"
#: rl-zoo's folder name of NAV.
NAV_NAME = "sb3_meta-PointNav-v0"
#: What rl-zoo writes in a run's ENV folder.
RUN_FILES = ("config.yml", "args.yml", "command.txt")
#: Frames of each tiny training: two updates of RL² and VariBAD, one meta-iteration of MAML (2 x 2 episodes, before
#: and after the inner step).
FRAMES = {"rl2": 400, "varibad": 200, "maml": 800}
#: Steps of an evaluation episode: a trial of the entry's 3 navigation episodes for RL² and VariBAD, one for MAML.
EVAL_LENGTH = {"rl2": 300, "varibad": 300, "maml": 100}


def train_arguments(
    algo: str, logs: Path, *extra: str, params: Sequence[str] | None = None, frames: int | None = None
) -> list[str]:
    """rl-zoo's train arguments of a tiny run of ``algo`` on NAV from its zoo file, evaluated once at the end."""
    frames = frames or FRAMES[algo]
    return [
        *("--algo", algo, "--env", NAV, "-conf", str(REPO / "zoo_configs" / ALGORITHMS[algo].zoo_file)),
        *("-params", *(TINY[algo] if params is None else params)),
        *("-n", str(frames), "--eval-freq", str(frames), "--eval-episodes", "1"),
        *("--seed", "0", "-f", str(logs), "--verbose", "0", *extra),
    ]


def constructor_parameters(cls: type) -> set[str]:
    """Named parameters of a class's constructor, following ``**kwargs`` up the MRO to the ``__init__`` they reach."""
    names: set[str] = set()
    for klass in cls.__mro__:
        parameters = inspect.signature(klass.__init__).parameters
        names |= {name for name, p in parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind is p.VAR_KEYWORD for p in parameters.values()):
            return names - {"self"}
    raise AssertionError(f"{cls.__name__}'s constructor takes any keyword")


def test_algorithms_are_registered():
    assert {name: rl_zoo3.ALGOS[name] for name in ALGORITHMS} == {name: algorithm_class(name) for name in ALGORITHMS}
    assert set(ALGORITHMS) <= set(HYPERPARAMS_SAMPLER) & set(HYPERPARAMS_CONVERTER)


@pytest.mark.parametrize("env_id", sorted(ENVS))
@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_zoo_entries_are_what_rl_zoo_reads(algo, env_id, capsys):
    # rl-zoo passes every key its preprocessing leaves to the algorithm's constructor: each must be a parameter.
    config = str(REPO / "zoo_configs" / ALGORITHMS[algo].zoo_file)
    manager = ExperimentManager(argparse.Namespace(), algo, env_id, "logs", config=config)
    hyperparams, _ = manager.read_hyperparameters()
    kwargs, *_ = manager._preprocess_hyperparams(hyperparams)
    parameters = constructor_parameters(algorithm_class(algo))
    assert set(kwargs) <= set(parameters) - {"env", "seed", "verbose", "device", "tensorboard_log"}
    assert isinstance(kwargs.get("policy_kwargs", {}), dict)
    # The trials are an env option; the study reads the same entry.
    expected_trials = None if algo == "maml" else ENVS[env_id].episodes_per_trial
    assert manager.env_kwargs.get("episodes_per_trial") == expected_trials
    assert load_zoo_hyperparams(config, env_id).get("env_kwargs", {}).get("episodes_per_trial") == expected_trials


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_rl_zoo_trains_and_sb3_meta_enjoys(algo, tmp_path, capsys):
    logs = tmp_path / "logs"
    rl_zoo.run("train", train_arguments(algo, logs))
    run = logs / algo / f"{NAV_NAME}_1"
    for name in (
        "best_model.zip",
        "evaluations.npz",
        f"{NAV_NAME}.zip",
        f"{NAV_NAME}/config.yml",
        f"{NAV_NAME}/args.yml",
    ):
        assert (run / name).exists(), name
    # The evaluation envs run the entry's trials too (env_kwargs: {episodes_per_trial: 3}).
    assert np.load(run / "evaluations.npz")["ep_lengths"].tolist() == [[EVAL_LENGTH[algo]]]
    trained = rl_zoo.trained_run(run / "best_model.zip")
    assert trained.algorithm == algo and trained.env_id == NAV
    assert trained.hyperparams["n_envs"] == int(TINY[algo][0].split(":")[1])
    model = algorithm_class(algo).load(run / f"{NAV_NAME}.zip")
    assert model.meta_env["env_id"] == NAV and model.meta_env["episodes_per_trial"] == (3 if algo != "maml" else None)
    capsys.readouterr()
    assert (
        main(["enjoy", "--algo", algo, "--env", NAV, "-f", str(logs), "--no-render", "-n", str(EVAL_LENGTH[algo])]) == 0
    )
    out = capsys.readouterr().out
    assert "1 Episodes" in out and f"Mean episode length: {EVAL_LENGTH[algo]:.2f}" in out


def test_sb3_meta_trains_and_rl_zoo_enjoys(tmp_path, capsys):
    logs = tmp_path / "logs"
    assert main(["train", *train_arguments("rl2", logs, "--env-kwargs", "split:'left'", "episodes_per_trial:1")]) == 0
    assert (logs / "rl2" / f"{NAV_NAME}_1" / "best_model.zip").exists()
    # A fresh interpreter: rl_zoo3's enjoy script through the module's entry point, nothing registered beforehand.
    command = [sys.executable, "-m", "sb3_meta.rl_zoo", "enjoy", "--algo", "rl2", "--env", NAV, "-f", str(logs)]
    result = subprocess.run(
        [*command, "--load-best", "--no-render", "-n", "200"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert "2 Episodes" in result.stdout and "Mean episode length: 100.00" in result.stdout


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_optimize_two_trials(algo, tmp_path):
    logs = tmp_path / "logs"
    options = ["-optimize", "--n-trials", "2", "--n-evaluations", "1", "--no-optim-plots"]
    if algo == "maml":
        arguments = train_arguments(algo, logs, *options)
    else:
        # One env of one-episode trials keeps a trial to one rollout: the sampler draws n_steps >= 200.
        params = ["n_envs:1", *(item for item in TINY[algo] if not item.startswith("n_envs"))]
        extra = [*options, "--env-kwargs", "episodes_per_trial:1"]
        arguments = train_arguments(algo, logs, *extra, params=params, frames=200)
    rl_zoo.run("train", arguments)
    (report,) = (logs / algo).glob("report_*.csv")
    trials = pd.read_csv(report)
    assert len(trials) == 2 and set(trials["state"]) == {"COMPLETE"}


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_samplers_give_constructor_arguments(algo):
    sampler, converter = HYPERPARAMS_SAMPLER[algo], HYPERPARAMS_CONVERTER[algo]
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    sampled = sampler(trial, 2, 16, {})
    parameters = constructor_parameters(algorithm_class(algo))
    assert set(sampled) <= set(parameters)
    # A trial reloaded from its parameters (--trial-id) gives the same arguments.
    assert converter(trial.params) == sampled
    if algo == "maml":
        assert sampled["fast_lr"] in rl_zoo.FAST_LR_CHOICES
    else:
        assert sampled["batch_size"] % sampled["n_steps"] == 0 and sampled["batch_size"] <= 16 * sampled["n_steps"]


def test_trained_run_needs_rl_zoo_logs(tmp_path):
    model = tmp_path / "model.zip"
    model.write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="is not in an rl-zoo logs folder"):
        rl_zoo.trained_run(model)


@pytest.mark.parametrize("algo", ["rl2", "maml"])
def test_rl_zoo_trains_on_subprocess_envs(algo, tmp_path):
    # --vec-env subproc: the envs live in worker processes, which attribute lookups must not kill.
    logs = tmp_path / "logs"
    rl_zoo.run("train", [*train_arguments(algo, logs), "--vec-env", "subproc"])
    model = algorithm_class(algo).load(logs / algo / f"{NAV_NAME}_1" / f"{NAV_NAME}.zip")
    assert model.meta_env["env_id"] == NAV and model.num_timesteps > 0


def test_record_video_of_a_navigation_agent(tmp_path):
    # PointNav draws rgb_array frames, so rl-zoo's record_video saves an animation of a trained agent. rl-zoo's
    # record_video reads only the command line's env kwargs (not the entry's), so the trials are given again.
    logs = tmp_path / "logs"
    rl_zoo.run("train", train_arguments("rl2", logs))
    videos = tmp_path / "videos"
    options = ["-f", str(logs), "-n", "50", "-o", str(videos), "--env-kwargs", "episodes_per_trial:3"]
    assert main(["record-video", "--algo", "rl2", "--env", NAV, *options]) == 0
    assert [path.suffix for path in videos.glob("*")] == [".mp4"]


def test_rl_zoo_files_are_read_as_data(tmp_path):
    # rl-zoo writes its options as OrderedDicts (yaml's python/object/apply tag): read as dicts, nested too.
    options = {"algo": "rl2", "env_kwargs": OrderedDict(episodes_per_trial=3), "hyperparams": None, "seed": [1, 2]}
    path = tmp_path / "args.yml"
    path.write_text(yaml.dump(OrderedDict(options)))
    assert "python/object/apply:collections.OrderedDict" in path.read_text()
    assert rl_zoo.read_zoo_yaml(path) == {**options, "env_kwargs": {"episodes_per_trial": 3}}
    # Any other Python object is refused before it is built: nothing in the file runs.
    marker = tmp_path / "ran"
    path.write_text(f"algo: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ValueError, match=r"python/object/apply:os.system.*read as data"):
        rl_zoo.read_zoo_yaml(path)
    assert not marker.exists()
