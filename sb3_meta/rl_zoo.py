"""
RL², VariBAD and MAML in rl-baselines3-zoo: importing this module registers them, their hyper-parameter samplers
and the meta-envs.
"""

from __future__ import annotations

import os
import runpy
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import optuna
import rl_zoo3
import rl_zoo3.exp_manager
import rl_zoo3.train
import yaml
from rl_zoo3.enjoy import enjoy
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

import sb3_meta.envs  # noqa: F401  (registers the env ids)
from sb3_meta.common.presets import ZOO_CONFIG_DIR, algorithm_class
from sb3_meta.registry import ALGORITHMS


#: rl-zoo's scripts that run with the algorithms registered.
def record_video() -> None:
    """rl-zoo's ``record_video`` script, whose body runs only as ``__main__``: a video of a trained agent."""
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=False)


SCRIPTS: dict[str, Callable[[], None]] = {"train": rl_zoo3.train.train, "enjoy": enjoy, "record-video": record_video}

#: Rollout lengths per env and update of the context-based algorithms: the reference code uses 200 to 800 steps,
#: one to two trials of navigation (3 x 100 steps) or MuJoCo (2 x 200 steps).
N_STEPS_CHOICES = [200, 400, 600, 800]
#: Whole env rollouts per minibatch (``batch_size = n_steps * envs_per_minibatch``): the reference code's 4 and 8
#: minibatches of 16 envs are 4 and 2.
ENVS_PER_MINIBATCH_CHOICES = [1, 2, 4, 8]
#: MAML's inner learning rates: the grid the paper tunes it on per domain.
FAST_LR_CHOICES = [0.1, 0.05, 0.02, 0.01]


def _sample_trial_ppo_params(trial: optuna.Trial, n_envs: int) -> dict[str, Any]:
    """The PPO settings that RL² and VariBAD share, as raw suggestions (``convert_trial_ppo_params`` reads them)."""
    return {
        "learning_rate": trial.suggest_float("learning_rate", 1e-4, 3e-3, log=True),
        "n_steps": trial.suggest_categorical("n_steps", N_STEPS_CHOICES),
        # A minibatch cannot hold more rollouts than there are envs.
        "envs_per_minibatch": trial.suggest_categorical(
            "envs_per_minibatch", [k for k in ENVS_PER_MINIBATCH_CHOICES if k <= n_envs]
        ),
        "gae_lambda": trial.suggest_categorical("gae_lambda", [0.8, 0.9, 0.95, 0.98, 1.0]),
        "ent_coef": trial.suggest_float("ent_coef", 1e-5, 1e-1, log=True),
    }


def convert_trial_ppo_params(sampled: dict[str, Any]) -> dict[str, Any]:
    """
    Raw suggestions of the RL² or VariBAD sampler made into constructor arguments: ``envs_per_minibatch`` into
    ``batch_size`` (in steps), ``hidden_size`` into RL²'s ``policy_kwargs``.

    :param sampled: the trial's parameters (``optuna.Trial.params``)
    """
    hyperparams = dict(sampled)
    hyperparams["batch_size"] = hyperparams["n_steps"] * hyperparams.pop("envs_per_minibatch")
    if "hidden_size" in hyperparams:
        hyperparams["policy_kwargs"] = {"hidden_size": hyperparams.pop("hidden_size")}
    return hyperparams


def sample_rl2_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    rl-zoo's sampler of RL²: learning rate, rollout length, minibatch size, GAE lambda, entropy coefficient and the
    recurrent net's size (``RL2Policy``'s ``hidden_size``, 128 in the reference code).

    :param trial: the optuna trial
    :param n_actions: action size (unused)
    :param n_envs: number of training envs, which bounds the rollouts per minibatch
    :param additional_args: rl-zoo's extra arguments (unused)
    """
    sampled = _sample_trial_ppo_params(trial, n_envs)
    sampled["hidden_size"] = trial.suggest_categorical("hidden_size", [64, 128, 256])
    return convert_trial_ppo_params(sampled)


def sample_varibad_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    rl-zoo's sampler of VariBAD: the PPO settings of ``sample_rl2_params``, the VAE's learning rate and the ELBO's KL
    weight (1.0 and 0.1 in the reference code). No network sizes: rl-zoo replaces the entry's whole ``policy_kwargs``
    with a sampled one, which would drop the MuJoCo entries' ``vae_kwargs``.

    :param trial: the optuna trial
    :param n_actions: action size (unused)
    :param n_envs: number of training envs, which bounds the rollouts per minibatch
    :param additional_args: rl-zoo's extra arguments (unused)
    """
    sampled = _sample_trial_ppo_params(trial, n_envs)
    sampled["vae_learning_rate"] = trial.suggest_float("vae_learning_rate", 1e-4, 1e-2, log=True)
    sampled["kl_weight"] = trial.suggest_categorical("kl_weight", [0.01, 0.1, 1.0])
    return convert_trial_ppo_params(sampled)


def sample_maml_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    rl-zoo's sampler of MAML: the inner learning rate on the paper's grid and the TRPO step's KL bound (0.01 in
    pytorch-maml-rl). The batch sizes stay the entry's: ``n_envs`` must equal ``meta_batch_size * fast_batch_size``.

    :param trial: the optuna trial
    :param n_actions: action size (unused)
    :param n_envs: number of training envs (unused)
    :param additional_args: rl-zoo's extra arguments (unused)
    """
    return {
        "fast_lr": trial.suggest_categorical("fast_lr", FAST_LR_CHOICES),
        "target_kl": trial.suggest_categorical("target_kl", [0.005, 0.01, 0.02, 0.05]),
    }


#: Per algorithm: rl-zoo's sampler of its hyper-parameters and the converter of a trial's raw parameters.
SAMPLERS: dict[str, tuple[Callable[..., dict[str, Any]], Callable[[dict[str, Any]], dict[str, Any]]]] = {
    "rl2": (sample_rl2_params, convert_trial_ppo_params),
    "varibad": (sample_varibad_params, convert_trial_ppo_params),
    "maml": (sample_maml_params, dict),
}


class MetaExperimentManager(rl_zoo3.exp_manager.ExperimentManager):
    """
    rl-zoo's experiment manager, whose evaluation envs (``EvalCallback``'s and ``-optimize``'s) are made as the
    training envs unless ``--eval-env-kwargs`` says otherwise, as rl-zoo intends: rl_zoo3 2.9 binds them to the
    command line's ``--env-kwargs`` before it reads the entry's ``env_kwargs``, so that an entry's trials
    (``env_kwargs: {episodes_per_trial: 3}``) reached the training envs only.
    """

    def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> tuple[Any, ...]:
        # Overridden where the entry's env_kwargs become the training envs' kwargs: the evaluation envs follow.
        processed = super()._preprocess_hyperparams(hyperparams)
        if self._eval_env_kwargs_args is None:
            self.eval_env_kwargs = self.env_kwargs
        return processed


def register_algorithms() -> None:
    """
    Register the algorithms, samplers and converters with rl-zoo, and ``MetaExperimentManager`` as its train
    script's experiment manager (done on import; calling again is harmless).
    """
    for name in ALGORITHMS:
        rl_zoo3.ALGOS[name] = algorithm_class(name)
        HYPERPARAMS_SAMPLER[name], HYPERPARAMS_CONVERTER[name] = SAMPLERS[name]
    rl_zoo3.train.ExperimentManager = MetaExperimentManager  # type: ignore[misc]


class TrainedRun(NamedTuple):
    """What rl-zoo's logs folder says of a model it trained."""

    #: the algorithm's key in ``rl_zoo3.ALGOS`` (``--algo``)
    algorithm: str
    #: the env id (``--env``)
    env_id: str
    #: the entry it trained with (``ENV/config.yml``), whose ``env_kwargs`` are those the envs were made with
    hyperparams: dict[str, Any]


class ZooLoader(yaml.SafeLoader):
    """
    yaml's safe loader, plus the one Python object rl-zoo writes in ``args.yml`` and ``config.yml``: an
    ``OrderedDict``, read as a dict. Any other Python tag is refused, where rl-zoo's own unsafe loader would run it.
    """


def _ordered_dict(loader: ZooLoader, node: yaml.SequenceNode) -> dict[Any, Any]:
    # yaml writes an OrderedDict as the arguments of its constructor: one list of [key, value] pairs.
    (pairs,) = loader.construct_sequence(node, deep=True) or [[]]
    return {key: value for key, value in pairs}


ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def read_zoo_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """
    Read one of the files rl-zoo saves beside a run (``args.yml``, ``config.yml``) as data (``ZooLoader``).

    :param path: the file
    :return: its mapping
    """
    with open(path) as file:
        try:
            data = yaml.load(file, Loader=ZooLoader)  # a safe loader: it builds no Python object but a dict
        except yaml.constructor.ConstructorError as error:
            raise ValueError(
                f"{path} holds {error.problem.split(' ')[-1] if error.problem else 'a Python object'}, which "
                "sb3-meta does not build: rl-zoo's files are read as data (mappings, lists, numbers, strings)"
            ) from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a mapping of rl-zoo's options (got {type(data).__name__})")
    return data


def trained_run(model_path: str | os.PathLike) -> TrainedRun:
    """
    Read the run of a model in rl-zoo's logs layout, ``LOGS/ALGO/ENV_N/{MODEL.zip, ENV/config.yml, ENV/args.yml}``,
    as ``rl_zoo3.enjoy`` reads it: the hyper-parameters from ``config.yml``, whose ``env_kwargs`` the command line's
    ``--env-kwargs`` (in ``args.yml``) replace.

    :param model_path: a model of the run, e.g. ``logs/rl2/sb3_meta-PointNav-v0_1/best_model.zip``
    """
    run_folder = Path(model_path).parent
    args_files = sorted(run_folder.glob("*/args.yml"))
    if len(args_files) != 1:
        raise FileNotFoundError(
            f"{model_path} is not in an rl-zoo logs folder LOGS/ALGO/ENV_N/ with one ENV/args.yml (found "
            f"{len(args_files)} in {run_folder}); give --algo and --env"
        )
    train_args = read_zoo_yaml(args_files[0])
    config = args_files[0].parent / "config.yml"
    hyperparams = read_zoo_yaml(config) if config.is_file() else {}
    if train_args.get("env_kwargs") is not None:
        hyperparams["env_kwargs"] = train_args["env_kwargs"]
    return TrainedRun(train_args["algo"], train_args["env"], dict(hyperparams))


def with_default_config(argv: Sequence[str]) -> list[str]:
    """
    :return: ``argv`` of rl-zoo's train script with ``-conf`` set to the packaged reference presets of an sb3-meta
        algorithm when it names none (rl-zoo would look for ``rl_zoo3/hyperparams/ALGO.yml``, which has no entry
        for these algorithms)
    """
    argv = list(argv)
    if "-conf" in argv or "--conf-file" in argv or any(arg.startswith("--conf-file=") for arg in argv):
        return argv
    algo = next((argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == "--algo"), None)
    algo = algo or next((arg.split("=", 1)[1] for arg in argv if arg.startswith("--algo=")), None)
    if algo in ALGORITHMS:
        argv += ["-conf", str(ZOO_CONFIG_DIR / ALGORITHMS[algo].zoo_file)]
    return argv


def run(script: str, argv: Sequence[str], prog: str | None = None) -> None:
    """
    Run rl-zoo's ``train`` or ``enjoy`` script on ``argv``, with the algorithms registered. rl-zoo's scripts read
    ``sys.argv``: it is swapped for the call and restored after.

    :param script: ``"train"``, ``"enjoy"`` or ``"record-video"``
    :param argv: the script's arguments, e.g. ``["--algo", "rl2", "--env", "sb3_meta/PointNav-v0"]``
    :param prog: the program name in the script's usage and help (default ``rl_zoo3 SCRIPT``)
    """
    if script not in SCRIPTS:
        raise ValueError(f"Unknown rl-zoo script {script!r}; accepted: {', '.join(SCRIPTS)}")
    register_algorithms()
    if script == "train":
        argv = with_default_config(argv)
    saved_argv = sys.argv
    sys.argv = [prog or f"rl_zoo3 {script}", *argv]
    try:
        SCRIPTS[script]()
    finally:
        sys.argv = saved_argv


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m sb3_meta.rl_zoo train|enjoy ARGS``: rl-zoo's script with sb3-meta's algorithms."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in SCRIPTS:
        sys.exit(f"usage: python -m sb3_meta.rl_zoo {{{','.join(SCRIPTS)}}} ARGS (rl-zoo's arguments, with --help)")
    run(argv[0], argv[1:], prog=f"python -m sb3_meta.rl_zoo {argv[0]}")


register_algorithms()

if __name__ == "__main__":
    main()
