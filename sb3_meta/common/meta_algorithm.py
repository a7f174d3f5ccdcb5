"""
``MetaAlgorithmMixin``: what every sb3-meta algorithm adds to its SB3 base class (``adapt_ood`` and its hooks, the
OOD calibration, ``from_preset``, checked loading); ``Adaptable``, the contract ``adapt_ood`` relies on.
"""

from __future__ import annotations

import io
import pathlib
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, Protocol

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.evaluation import Evaluation, common_random_numbers, evaluate_meta, standard_error
from sb3_meta.common.files import check_zip
from sb3_meta.common.presets import ZOO_CONFIG_DIR, algorithm_kwargs, load_zoo_hyperparams
from sb3_meta.envs import describe_meta_vec_env, make_meta_vec_env
from sb3_meta.registry import ADAPTATION_MODES, ALGORITHMS

if TYPE_CHECKING:
    from sb3_meta.adaptation import AdaptationResult
    from sb3_meta.adaptation.auto import OODCalibration

#: Key of the algorithm's class name in a saved checkpoint's data.
ALGORITHM_KEY = "meta_algorithm"
#: Key of the env a model was meta-trained on (``meta_env_record``) in a saved checkpoint's data.
ENV_KEY = "meta_training_env"
#: Key of the OOD calibration of ``mode="auto"`` (``calibrate_ood``) in a saved checkpoint's data.
CALIBRATION_KEY = "meta_ood_calibration"


class OODStatistics(NamedTuple):
    """
    Per-trial OOD statistics of a model on one task (``ood_statistics``), each oriented so that larger is more
    surprising for a model meta-trained on another distribution.

    :param values: ``(n_trials, n_statistics)``, in the order of the algorithm's ``ood_statistic_names``
    :param frames: ``(n_trials,)`` env steps each trial took
    """

    values: np.ndarray
    frames: np.ndarray


class TrialRecord(NamedTuple):
    """
    One trial per env of a trial VecEnv (``record_trials``), as the policy acted in it.

    :param observations: per trial, ``(steps + 1, obs_dim)`` trial observations from the first to the terminal one
    :param inner_terminals: per trial, ``(n_inner_ends, obs_dim)`` the trial observations that ended its inner episodes
    :param rewards: per trial, ``(steps,)`` the raw rewards
    :param values: per trial, ``(steps,)`` the critic's value before each step (in the units of the RL loss's rewards)
    :param episode_returns: ``(n_trials, episodes_per_trial)`` the return of each inner episode
    """

    observations: list[np.ndarray]
    inner_terminals: list[np.ndarray]
    rewards: list[np.ndarray]
    values: list[np.ndarray]
    episode_returns: np.ndarray


def discounted_return_to_go(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """
    ``G[t] = sum_k gamma^k rewards[t + k]`` over the rest of one trial (no bootstrap: the trial ends).

    :param rewards: ``(steps,)``
    :param gamma: the discount factor
    """
    returns = np.zeros(len(rewards))
    running = 0.0
    for step in range(len(rewards) - 1, -1, -1):
        running = rewards[step] + gamma * running
        returns[step] = running
    return returns


def record_trials(model: Any, env: VecEnv, n_trials: int, seed: int | None = None) -> TrialRecord:
    """
    Run ``n_trials`` trials on the tasks of ``env`` (one in each of ``n_trials`` new envs like it, stepped together)
    with the policy's stochastic actions, as it acts when it collects experience, and record them. The weights are
    not changed. Sampled rather than deterministic actions: on a deterministic env (navigation starts at the origin) the
    trials of one task would otherwise all be the same trial.

    :param model: an RL² or VariBAD model (a ``RecurrentTrialPolicy`` whose ``forward`` gives the values)
    :param env: a trial env made by ``make_meta_vec_env``, usually pinned to one task
    :param n_trials: trials to run
    :param seed: run on common random numbers (``sb3_meta.common.evaluation.common_random_numbers``): the same trials
        at every call
    """
    if not isinstance(n_trials, int | np.integer) or n_trials < 1:
        raise ValueError(f"n_trials must be a positive integer, got {n_trials!r}")
    policy = model.policy
    policy.set_training_mode(False)
    trial_env = make_meta_vec_env(**describe_meta_vec_env(env), n_envs=int(n_trials), seed=seed)
    low, high = trial_env.action_space.low, trial_env.action_space.high
    inner_terminals: list[list[np.ndarray]] = [[] for _ in range(n_trials)]
    rewards: list[list[float]] = [[] for _ in range(n_trials)]
    values: list[list[float]] = [[] for _ in range(n_trials)]
    episode_returns: list[list[float]] = [[] for _ in range(n_trials)]
    with common_random_numbers(trial_env, seed), th.no_grad():
        obs = trial_env.reset()
        observations: list[list[np.ndarray]] = [[item] for item in obs]
        state = policy.initial_state(n_trials)
        starts = th.ones(n_trials, device=policy.device)
        running = np.ones(n_trials, dtype=bool)
        while running.any():
            actions, value, _, state = policy.forward(
                th.as_tensor(obs, dtype=th.float32, device=policy.device), state, starts
            )
            obs, reward, dones, infos = trial_env.step(np.clip(actions.cpu().numpy(), low, high))
            for index in np.flatnonzero(running):
                rewards[index].append(float(reward[index]))
                values[index].append(float(value[index, 0]))
                if "inner_terminal_observation" in infos[index]:
                    inner_terminals[index].append(np.asarray(infos[index]["inner_terminal_observation"]))
                if dones[index]:
                    observations[index].append(np.asarray(infos[index]["terminal_observation"]))
                    episode_returns[index] = list(infos[index]["trial_episode_returns"])
                    running[index] = False
                else:
                    observations[index].append(obs[index])
            starts = th.as_tensor(dones, dtype=th.float32, device=policy.device)
    trial_env.close()
    obs_size = trial_env.observation_space.shape[0]
    return TrialRecord(
        [np.array(trial) for trial in observations],
        [np.array(ends).reshape(len(ends), obs_size) for ends in inner_terminals],
        [np.array(trial) for trial in rewards],
        [np.array(trial) for trial in values],
        np.array(episode_returns),
    )


def meta_env_record(env: VecEnv) -> dict[str, Any] | None:
    """
    What a checkpoint remembers of the env it was meta-trained on, so that it can build its adaptation envs alone:
    the env id, the split's name, the trials and the padding (JSON-safe).

    :param env: a VecEnv made by ``sb3_meta.envs.make_meta_vec_env``
    :return: ``{"env_id", "split", "episodes_per_trial", "pad_to"}``, or ``None`` for an env that is not of the suite
    """
    try:
        description = describe_meta_vec_env(env)
        split = env.get_attr("split", indices=[0])[0]
    except (AttributeError, ValueError):
        return None
    pad_to = description.get("pad_to")
    return {
        "env_id": description["env_id"],
        "split": split,
        "episodes_per_trial": description["episodes_per_trial"],
        "pad_to": None if pad_to is None else [int(size) for size in pad_to],
    }


class Adaptable(Protocol):
    """
    What ``adapt_ood`` and its callbacks need of a model: an SB3 algorithm (its spaces and seeding) with the hooks of
    ``MetaAlgorithmMixin``, whose docstrings say what each must do.
    """

    adaptation_modes: ClassVar[tuple[str, ...]]
    observation_space: spaces.Space
    action_space: spaces.Space
    n_envs: int

    ood_statistic_names: ClassVar[tuple[str, ...]]

    @property
    def meta_env(self) -> dict[str, Any] | None: ...

    @property
    def ood_calibration(self) -> dict[str, Any] | None: ...

    def set_ood_calibration(self, calibration: OODCalibration | None) -> None: ...

    def ood_statistics(self, env: VecEnv, n_trials: int, seed: int | None = None) -> OODStatistics: ...

    def set_random_seed(self, seed: int | None = None) -> None: ...

    def prepare_adaptation(self, env: VecEnv, mode: str) -> None: ...

    def adaptation_learn(
        self, total_timesteps: int, callback: list[BaseCallback], progress_bar: bool, mode: str
    ) -> None: ...

    def evaluate_return(
        self, env: VecEnv, n_eval_trials: int, meta_test: bool = True, seed: int | None = None
    ) -> Evaluation: ...


class MetaAlgorithmMixin:
    """
    Mixin for sb3-meta algorithms.

    ``adaptation_modes`` are the modes ``adapt_ood`` accepts: those of the algorithm's entry in ``sb3_meta.registry``
    (every mode, for each algorithm so far; a test holds the two equal), and ``"auto"`` (``sb3_meta.adaptation.auto``),
    which switches from the first to the second of the single-task modes.

    Each algorithm defines its OOD statistics for ``mode="auto"``: ``ood_statistic_names`` and ``ood_statistics(env,
    n_trials, seed)``, which runs ``n_trials`` interaction trials on the (pinned) task of ``env`` with the weights
    frozen and returns an ``OODStatistics``.
    """

    adaptation_modes: ClassVar[tuple[str, ...]] = ADAPTATION_MODES
    ood_statistic_names: ClassVar[tuple[str, ...]]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # Instance attributes, so that SB3's save() writes them with the rest of the data (load restores them over
        # what the load env would give).
        setattr(self, ALGORITHM_KEY, type(self).__name__)
        env = getattr(self, "env", None)
        setattr(self, ENV_KEY, None if env is None else meta_env_record(env))
        setattr(self, CALIBRATION_KEY, None)

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        # A model made without an env records the first env it trains on.
        if getattr(self, ENV_KEY, None) is None and getattr(self, "env", None) is not None:
            setattr(self, ENV_KEY, meta_env_record(self.env))  # type: ignore[attr-defined]
        return super()._setup_learn(*args, **kwargs)  # type: ignore[misc]

    @classmethod
    def from_preset(
        cls, env_id: str, env: VecEnv | None = None, split: str | None = None, seed: int | None = None, **kwargs: Any
    ) -> Any:
        """
        Build the algorithm with its reference hyper-parameters for ``env_id``: the packaged rl-zoo entry
        (``sb3_meta/zoo_configs``, ``docs/reference.md`` lists its sources), overridden by ``kwargs``.

        :param env_id: a meta-env id of the suite, e.g. ``"sb3_meta/HalfCheetahVel-v0"``
        :param env: the env to train on (``None``: built from the entry's ``n_envs`` and ``env_kwargs``)
        :param split: the task split of the env built here (``None``: the env's default)
        :param seed: the model's and the env's seed
        :param kwargs: constructor arguments that replace the entry's (``policy`` too)
        """
        entry = next(entry for entry in ALGORITHMS.values() if entry.class_path.endswith(f":{cls.__name__}"))
        hyperparams = load_zoo_hyperparams(ZOO_CONFIG_DIR / entry.zoo_file, env_id)
        if env is None:
            env_kwargs = hyperparams.get("env_kwargs") or {}
            env = make_meta_vec_env(env_id, split=split, n_envs=hyperparams.get("n_envs", 1), seed=seed, **env_kwargs)
        settings = {**algorithm_kwargs(hyperparams), **kwargs}
        return cls(settings.pop("policy", hyperparams["policy"]), env, seed=seed, **settings)

    def reset_training_state(self) -> None:
        """
        Forget what training changed besides the weights: the frame and update counters, and (in subclasses) the
        statistics learnt with the weights, such as a reward normaliser's. ``untrained_copy`` calls it on the copy it
        re-initialises, so that a baseline trains as a model that has never learnt.
        """
        self.num_timesteps = 0
        self._n_updates = 0
        self._episode_num = 0
        # The algorithm's own statistics (TrialRecurrentPPO's reward normaliser): the mixin comes first in the MRO.
        parent = getattr(super(), "reset_training_state", None)
        if parent is not None:
            parent()

    @property
    def meta_env(self) -> dict[str, Any] | None:
        """The env this model was meta-trained on (``meta_env_record``), saved with its checkpoint."""
        return getattr(self, ENV_KEY, None)

    @property
    def ood_calibration(self) -> dict[str, Any] | None:
        """
        The calibration of ``mode="auto"``'s detector on held-in tasks (``calibrate_ood``; a JSON-safe record, read
        by ``sb3_meta.adaptation.auto.OODCalibration.from_dict``), saved with the checkpoint; ``None`` until made.
        """
        return getattr(self, CALIBRATION_KEY, None)

    def set_ood_calibration(self, calibration: OODCalibration | None) -> None:
        """Store a calibration of ``mode="auto"`` (or remove it with ``None``): ``save()`` writes it with the model."""
        setattr(self, CALIBRATION_KEY, None if calibration is None else calibration.to_dict())

    def calibrate_ood(
        self,
        n_tasks: int = 20,
        max_trials: int = 5,
        min_trials: int = 1,
        false_alarm_rate: float = 0.05,
        seed: int | None = 0,
        env: VecEnv | None = None,
    ) -> OODCalibration:
        """
        Calibrate ``mode="auto"``'s OOD detector on held-in tasks of the meta-training split and store it on the model
        (``save()`` keeps it); see ``sb3_meta.adaptation.auto.calibrate``.

        :param n_tasks: held-in tasks, drawn from the meta-training split
        :param max_trials: interaction trials per task, the length of the in-context phase
        :param min_trials: the first trial after which the test may switch
        :param false_alarm_rate: the largest probability of a switch on a held-in task; at least ``1 / (n_tasks + 1)``
        :param seed: seed of the task draws and the trials
        :param env: an env of the held-in split (``None``: the meta-training env the checkpoint records)
        """
        # Imported here, as adapt_ood: adaptation builds on the algorithms, not the other way round.
        from sb3_meta.adaptation.auto import calibrate

        return calibrate(self, n_tasks, max_trials, min_trials, false_alarm_rate, seed, env)  # type: ignore[arg-type]

    def adapt_ood(
        self,
        env: VecEnv | None = None,
        mode: str | None = None,
        total_timesteps: int | None = None,
        eval_freq: int | None = None,
        n_eval_trials: int = 10,
        callback: BaseCallback | list[BaseCallback] | None = None,
        progress_bar: bool = False,
        eval_env: VecEnv | None = None,
        seed: int | None = None,
        split: str | None = None,
        task: Any = None,
        env_id: str | None = None,
    ) -> AdaptationResult:
        """
        Adapt this meta-trained model to an out-of-distribution task or split; see ``sb3_meta.adaptation.adapt_ood``.

        :param env: the env to adapt on: a single test task for ``"gradient"``, the test split for ``"cmt"``
            (``None``: built from the checkpoint's env and ``split``, ``task``, ``env_id``)
        :param mode: ``"in_context"``, ``"gradient"``, ``"cmt"`` or ``"auto"`` (in context, switching to gradient
            adaptation when the detector calibrated by ``calibrate_ood`` finds the task out of distribution)
        :param total_timesteps: the adaptation budget in frames
        :param eval_freq: frames between evaluations (``None``: 20 evaluations over the budget)
        :param n_eval_trials: trials (episodes for MAML) per evaluation
        :param callback: extra callbacks for the adaptation's training
        :param progress_bar: show a progress bar
        :param eval_env: the env to evaluate on (``None``: a copy of ``env``'s tasks)
        :param seed: seed of the adaptation (the model's random generators and the evaluation env)
        :param split: without ``env``: the test split (``None``: the meta-training split)
        :param task: without ``env``: the test task of ``"gradient"`` (``None``: one drawn from ``split``)
        :param env_id: without ``env``: the test env id (``None``: the meta-training env's)
        """
        # Imported here: adaptation builds on the algorithms (``docs/contributing.md``), not the other way round.
        from sb3_meta.adaptation import adapt_ood

        return adapt_ood(
            self,  # type: ignore[arg-type]  # mixed into SB3 algorithms only, which have the spaces and seeding
            env,
            mode,
            total_timesteps,
            eval_freq=eval_freq,
            n_eval_trials=n_eval_trials,
            callback=callback,
            progress_bar=progress_bar,
            eval_env=eval_env,
            seed=seed,
            split=split,
            task=task,
            env_id=env_id,
        )

    def evaluate_return(
        self, env: VecEnv, n_eval_trials: int, meta_test: bool = True, seed: int | None = None
    ) -> Evaluation:
        """
        The evaluation return of adaptation curves and of best-model selection: the mean return of an episode of a
        trial (deterministic actions, recurrent state reset at each trial).

        :param env: a trial env of the tasks to evaluate on
        :param n_eval_trials: trials to run
        :param meta_test: run the algorithm's meta-test procedure on each task first (context-based methods adapt in
            context either way, so it changes nothing here)
        :param seed: evaluate on common random numbers (``sb3_meta.common.evaluation.common_random_numbers``): every
            call with this seed and env runs the same trials, so one model gives one value
        :return: the return, the mean return of each episode index within the trial, and the standard error over
            trials
        """
        trial_returns = evaluate_meta(
            self, env, n_eval_trials, deterministic=True, return_trial_returns=True, seed=seed
        )
        assert isinstance(trial_returns, np.ndarray)
        per_trial = trial_returns.mean(axis=1)
        return Evaluation(float(per_trial.mean()), trial_returns.mean(axis=0), standard_error(per_trial))

    def prepare_adaptation(self, env: VecEnv, mode: str) -> None:
        """
        Make ``env`` the training env of an adaptation; an env of another size rebuilds the rollout storage, keeping
        every weight and optimiser state.

        :param env: the adaptation env
        :param mode: ``"gradient"`` or ``"cmt"``
        """
        if env.num_envs != self.n_envs:  # type: ignore[attr-defined,has-type]
            parameters = self.get_parameters()  # type: ignore[attr-defined]
            self.n_envs = env.num_envs
            self._setup_model()  # type: ignore[attr-defined]
            self.set_parameters(parameters, exact_match=True)  # type: ignore[attr-defined]
        self.set_env(env)  # type: ignore[attr-defined]

    def adaptation_learn(
        self, total_timesteps: int, callback: list[BaseCallback], progress_bar: bool, mode: str
    ) -> None:
        """
        Train for an adaptation (``"gradient"`` or ``"cmt"``): by default the algorithm's own ``learn``, with the frame
        counter restarted so that the curve starts at frame 0.
        """
        self.learn(  # type: ignore[attr-defined]
            total_timesteps, callback=callback, reset_num_timesteps=True, progress_bar=progress_bar
        )

    @classmethod
    def load(cls, path: str | pathlib.Path | io.BufferedIOBase, *args: Any, **kwargs: Any) -> Any:
        """As SB3's ``load``, after checking that the checkpoint was saved by this algorithm."""
        check_checkpoint_algorithm(path, cls.__name__)
        if isinstance(path, io.BufferedIOBase):
            path.seek(0)
        return super().load(path, *args, **kwargs)  # type: ignore[misc]


def checkpoint_algorithm(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """:return: the sb3-meta algorithm that saved a checkpoint, or ``None`` for a checkpoint of another package"""
    if not isinstance(path, io.BufferedIOBase):
        # SB3 appends ".zip" to a path without it: so does this check.
        path = pathlib.Path(path)
        path = path if path.exists() or path.suffix == ".zip" else path.parent / f"{path.name}.zip"
        check_zip(path)
    data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    return None if data is None else data.get(ALGORITHM_KEY)


def check_checkpoint_algorithm(path: str | pathlib.Path | io.BufferedIOBase, expected: str) -> None:
    """Raise ``ValueError`` naming both algorithms if the checkpoint at ``path`` was not saved by ``expected``."""
    found = checkpoint_algorithm(path)
    if found == expected:
        return
    if found is None:
        raise ValueError(f"{path} is not an sb3-meta checkpoint (saved by another package); {expected}.load needs one")
    raise ValueError(f"{path} holds a {found} checkpoint, not {expected}: load it with {found}.load")
