"""
Consistency studies: the paper's protocol (section 3.2) over a train x test grid, as a graph of resumable jobs.

A study spec (YAML, ``studies/*.yml``) names the train and test task distributions ("conditions": an env id and a
split), the algorithms and their adaptation modes, the seeds, the frame budgets and the hyper-parameters (rl-zoo
format files, ``zoo_configs/``). It expands to four kinds of jobs:

- ``meta_train``: algorithm x train condition x seed; keeps the best checkpoint.
- ``expert``: a freshly initialised model trained (``mode="gradient"``) on one test task, per algorithm x test task x
  seed; the single-task baseline. Its first evaluation (frame 0, untrained policy) is the task's ``R_init``.
- ``scratch``: a freshly initialised model meta-trained (``mode="cmt"``) on a test condition, per algorithm x test
  condition x seed; the multi-task baseline, and its ``R_init``.
- ``adapt``: algorithm x mode x train x test (x test task for the single-task modes) x seed, after its ``meta_train``.

Each job's result is a JSON file under the study folder, named after the job and keyed by a hash of its whole
configuration (budgets and hyper-parameters included), written atomically (a temporary file renamed into place), so a
result file exists only once its job has finished. Running a study again skips every job whose result exists; a killed
study resumes where it stopped, and a changed setting makes new jobs instead of reusing stale results.

The jobs run through a backend (``sb3_meta.consistency.backends``): a local process pool, or Ray.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from sb3_meta.adaptation import BestModelCallback, adapt_ood
from sb3_meta.common.curves import write_json_atomic
from sb3_meta.envs import check_env_id, make_meta_vec_env, unwrapped_meta_env
from sb3_meta.registry import MULTI_TASK_MODES, SINGLE_TASK_MODES, algorithm_entry

JOB_KINDS = ("meta_train", "expert", "scratch", "adapt")
#: Keys of an rl-zoo hyper-parameter entry that describe the envs rather than the algorithm.
ENV_KEYS = ("n_envs", "env_kwargs", "episodes_per_trial")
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


def _parse_number(value: Any, what: str) -> float:
    # YAML reads "5e6" as a string, and users write budgets that way.
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {value!r}") from None
    return number


def _budget(value: Any, what: str) -> int:
    number = _parse_number(value, what)
    if not math.isfinite(number) or number <= 0 or number != int(number):
        raise ValueError(f"{what} must be a positive whole number of frames, got {value!r}")
    return int(number)


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return value


@dataclass(frozen=True)
class Condition:
    """
    A task distribution: a split of a meta-env.

    :param env_id: a meta-env id of the suite
    :param split: a split of that env (a name such as ``"left"`` or an explicit range ``"[0.5,1.5]"``)
    """

    env_id: str
    split: str

    def label(self, with_env: bool) -> str:
        """:return: the split, prefixed by the env's short name when a grid spans several envs"""
        if not with_env:
            return self.split
        return f"{self.env_id.split('/')[-1].removesuffix('-v0')}:{self.split}"

    def task_space(self) -> Any:
        """:return: the task space of the split (raises for an unknown split)"""
        env = gym.make(self.env_id, split=self.split)
        space = unwrapped_meta_env(env).task_space
        env.close()
        return space

    def to_dict(self) -> dict[str, str]:
        return {"env_id": self.env_id, "split": self.split}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Condition:
        return cls(data["env_id"], data["split"])


def _parse_conditions(value: Any, what: str, default_env: str | None) -> tuple[Condition, ...]:
    # Accepted forms: {env: ID, splits: [...]}, a list of such groups, or a plain list of splits of ``default_env``.
    if isinstance(value, Mapping):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ValueError(f"{what} must be a non-empty list of splits or of {{env, splits}} groups, got {value!r}")
    conditions: list[Condition] = []
    for group in value:
        if isinstance(group, str):
            if default_env is None:
                raise ValueError(f"{what}: split {group!r} needs an env: write {{env: ID, splits: [...]}}")
            env_id, splits = default_env, [group]
        elif isinstance(group, Mapping):
            unknown = set(group) - {"env", "splits"}
            if unknown or "splits" not in group:
                raise ValueError(f"{what}: a group has keys env (optional) and splits, got {sorted(group)}")
            env_id, splits = group.get("env", default_env), group["splits"]
            if env_id is None:
                raise ValueError(f"{what}: group {dict(group)!r} names no env")
        else:
            raise ValueError(f"{what}: expected a split or an {{env, splits}} group, got {group!r}")
        check_env_id(env_id)
        if isinstance(splits, str) or not isinstance(splits, list) or not splits:
            raise ValueError(f"{what}: splits of {env_id} must be a non-empty list, got {splits!r}")
        for split in splits:
            condition = Condition(env_id, str(split))
            condition.task_space()
            if condition in conditions:
                raise ValueError(f"{what}: {env_id} split {split!r} is listed twice")
            conditions.append(condition)
    return tuple(conditions)


@dataclass(frozen=True)
class AlgorithmSpec:
    """
    One algorithm of a study.

    :param name: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param modes: its adaptation modes in this study
    :param meta_train_budget: frames of meta-training
    :param adaptation_budget: frames of single-task adaptation (``gradient`` mode and the expert baseline)
    :param multi_task_budget: frames of multi-task adaptation (``cmt`` mode and the scratch baseline)
    :param hyperparams: rl-zoo hyper-parameters per env id (the zoo file's entry with the spec's overrides)
    """

    name: str
    modes: tuple[str, ...]
    meta_train_budget: int
    adaptation_budget: int
    multi_task_budget: int
    hyperparams: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    @property
    def single_task_modes(self) -> tuple[str, ...]:
        return tuple(mode for mode in self.modes if mode in SINGLE_TASK_MODES)

    @property
    def multi_task_modes(self) -> tuple[str, ...]:
        return tuple(mode for mode in self.modes if mode in MULTI_TASK_MODES)


_BUDGET_KEYS = {"meta_train": "meta_train_budget", "adaptation": "adaptation_budget", "multi_task": "multi_task_budget"}
_SPEC_KEYS = {
    "name",
    "description",
    "train",
    "test",
    "pad_to",
    "algorithms",
    "seeds",
    "budgets",
    "n_evaluations",
    "n_eval_trials",
    "n_test_tasks",
    "task_seed",
    "zoo_config",
    "hyperparams",
}


@dataclass(frozen=True)
class StudySpec:
    """
    A consistency study: a train x test grid of conditions, algorithms and their modes, seeds and budgets.

    :param name: the study's name (default output folder ``runs/NAME``)
    :param train: meta-training conditions (the grid's rows)
    :param test: test conditions (the grid's columns)
    :param algorithms: the algorithms and their modes, budgets and hyper-parameters
    :param seeds: seeds; every job runs once per seed
    :param n_evaluations: evaluations along each adaptation curve after the one at frame 0
        (evaluation frequency = budget / n_evaluations)
    :param n_eval_trials: trials (episodes for MAML) per evaluation
    :param n_test_tasks: single test tasks drawn from each test split for the single-task setting
    :param task_seed: seed of the draw of the test tasks (the same tasks for every algorithm and seed)
    :param pad_to: pad observations and actions to those of this env id (cheetah <-> ant transfer)
    :param description: free text shown in the report
    """

    name: str
    train: tuple[Condition, ...]
    test: tuple[Condition, ...]
    algorithms: tuple[AlgorithmSpec, ...]
    seeds: tuple[int, ...]
    n_evaluations: int = 20
    n_eval_trials: int = 10
    n_test_tasks: int = 1
    task_seed: int = 0
    pad_to: str | None = None
    description: str = ""

    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> StudySpec:
        """Read a spec file; relative ``zoo_config`` paths are relative to the spec file's folder."""
        with open(path) as file:
            data = yaml.safe_load(file)
        return cls.from_dict(data, base_dir=Path(path).parent)

    @classmethod
    def from_dict(cls, data: Any, base_dir: str | os.PathLike = ".") -> StudySpec:
        """
        Build and validate a spec from its YAML mapping (see ``studies/navigation.yml`` for every key).

        :param data: the mapping
        :param base_dir: folder that a relative ``zoo_config`` is relative to
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"A study spec is a mapping, got {type(data).__name__}")
        unknown = set(data) - _SPEC_KEYS
        if unknown:
            raise ValueError(f"Unknown study spec keys {sorted(unknown)}; accepted: {', '.join(sorted(_SPEC_KEYS))}")
        for key in ("name", "train", "algorithms", "seeds", "budgets"):
            if key not in data:
                raise ValueError(f"A study spec needs the key {key!r}")
        name = str(data["name"])
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise ValueError(f"Study name {name!r} must use letters, digits, '.', '_' and '-' only")
        train = _parse_conditions(data["train"], "train", None)
        test = _parse_conditions(data.get("test", data["train"]), "test", None)
        pad_to = data.get("pad_to")
        if pad_to is not None:
            check_env_id(pad_to)
        seeds = data["seeds"]
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            seeds = list(range(seeds))
        if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and s >= 0 for s in seeds):
            raise ValueError(f"seeds must be a count or a non-empty list of non-negative integers, got {seeds!r}")
        if len(set(seeds)) != len(seeds):
            raise ValueError(f"seeds must be distinct, got {seeds!r}")
        env_ids = sorted({c.env_id for c in train + test})
        algorithms = _parse_algorithms(data, env_ids, Path(base_dir))
        return cls(
            name=name,
            train=train,
            test=test,
            algorithms=algorithms,
            seeds=tuple(seeds),
            n_evaluations=_positive_int(data.get("n_evaluations", 20), "n_evaluations"),
            n_eval_trials=_positive_int(data.get("n_eval_trials", 10), "n_eval_trials"),
            n_test_tasks=_positive_int(data.get("n_test_tasks", 1), "n_test_tasks"),
            task_seed=int(data.get("task_seed", 0)),
            pad_to=pad_to,
            description=str(data.get("description", "")),
        )

    @property
    def multi_env(self) -> bool:
        """Whether the grid spans several envs (labels then name the env)."""
        return len({c.env_id for c in self.train + self.test}) > 1

    def algorithm(self, name: str) -> AlgorithmSpec:
        for algorithm in self.algorithms:
            if algorithm.name == name:
                return algorithm
        raise KeyError(f"Algorithm {name!r} is not in study {self.name!r}")

    def test_tasks(self, condition: Condition) -> list[list[float]]:
        """
        :return: ``n_test_tasks`` distinct single tasks of a test condition, drawn with ``task_seed`` (the same for
            every algorithm and seed, so that per-seed results compare the same tasks)
        """
        rng = np.random.default_rng([self.task_seed, self.test.index(condition)])
        space = condition.task_space()
        tasks: list[list[float]] = []
        # Bounded redraws: a finite split (the directions) may hold fewer distinct tasks than asked for.
        for _ in range(100 * self.n_test_tasks):
            task = [float(x) for x in space.sample(rng)]
            if task not in tasks:
                tasks.append(task)
            if len(tasks) == self.n_test_tasks:
                return tasks
        raise ValueError(
            f"n_test_tasks={self.n_test_tasks} but {condition.env_id} split {condition.split!r} gave only "
            f"{len(tasks)} distinct tasks ({tasks})"
        )

    def jobs(self) -> list[Job]:
        """:return: every job of the study, each ``meta_train`` before the ``adapt`` jobs that need it"""
        jobs: list[Job] = []
        for algorithm in self.algorithms:
            for seed in self.seeds:
                jobs.extend(self._algorithm_jobs(algorithm, seed))
        return jobs

    def _settings(self, algorithm: AlgorithmSpec, env_id: str) -> dict[str, Any]:
        return {
            "hyperparams": copy.deepcopy(dict(algorithm.hyperparams[env_id])),
            "n_evaluations": self.n_evaluations,
            "n_eval_trials": self.n_eval_trials,
            "pad_to": self.pad_to,
        }

    def _algorithm_jobs(self, algorithm: AlgorithmSpec, seed: int) -> list[Job]:
        name = algorithm.name
        jobs: list[Job] = []
        trained: dict[Condition, Job] = {}
        for train in self.train:
            job = Job(
                "meta_train",
                name,
                seed,
                algorithm.meta_train_budget,
                self._settings(algorithm, train.env_id),
                train=train,
            )
            trained[train] = job
            jobs.append(job)
        for test in self.test:
            settings = self._settings(algorithm, test.env_id)
            tasks = self.test_tasks(test) if algorithm.single_task_modes else []
            for task in tasks:
                jobs.append(Job("expert", name, seed, algorithm.adaptation_budget, settings, test=test, task=task))
            if algorithm.multi_task_modes:
                jobs.append(Job("scratch", name, seed, algorithm.multi_task_budget, settings, test=test))
            for train in self.train:
                parent = trained[train].name
                for mode in algorithm.single_task_modes:
                    for task in tasks:
                        jobs.append(
                            Job(
                                "adapt",
                                name,
                                seed,
                                algorithm.adaptation_budget,
                                settings,
                                train=train,
                                test=test,
                                mode=mode,
                                task=task,
                                parent=parent,
                            )
                        )
                for mode in algorithm.multi_task_modes:
                    jobs.append(
                        Job(
                            "adapt",
                            name,
                            seed,
                            algorithm.multi_task_budget,
                            settings,
                            train=train,
                            test=test,
                            mode=mode,
                            parent=parent,
                        )
                    )
        return jobs


def _parse_algorithms(data: Mapping[str, Any], env_ids: Sequence[str], base_dir: Path) -> tuple[AlgorithmSpec, ...]:
    algorithms = data["algorithms"]
    if isinstance(algorithms, list):
        algorithms = {name: {} for name in algorithms}
    if not isinstance(algorithms, Mapping) or not algorithms:
        raise ValueError(f"algorithms must be a non-empty list or mapping of algorithm names, got {algorithms!r}")
    budgets = data["budgets"]
    if not isinstance(budgets, Mapping):
        raise ValueError(f"budgets must be a mapping with keys {', '.join(_BUDGET_KEYS)}, got {budgets!r}")
    zoo_dir = base_dir / data.get("zoo_config", "../zoo_configs")
    overrides = data.get("hyperparams") or {}
    parsed = []
    for name, options in algorithms.items():
        entry = algorithm_entry(name)
        options = options or {}
        unknown = set(options) - {"modes", "budgets"}
        if unknown:
            raise ValueError(f"Unknown keys {sorted(unknown)} for algorithm {name!r}; accepted: modes, budgets")
        modes = options.get("modes", list(entry.modes))
        if isinstance(modes, str) or not modes:
            raise ValueError(f"modes of {name!r} must be a non-empty list, got {modes!r}")
        for mode in modes:
            if mode not in entry.modes:
                raise ValueError(f"Unknown mode {mode!r} for {name!r}; accepted: {', '.join(entry.modes)}")
        resolved = {}
        for key, attribute in _BUDGET_KEYS.items():
            value = (options.get("budgets") or {}).get(key, budgets.get(key))
            if value is None:
                raise ValueError(f"No {key!r} budget for {name!r}: set budgets.{key} or algorithms.{name}.budgets")
            resolved[attribute] = _budget(value, f"{key} budget of {name!r}")
        unknown_budgets = (set(budgets) | set(options.get("budgets") or {})) - set(_BUDGET_KEYS)
        if unknown_budgets:
            raise ValueError(f"Unknown budgets {sorted(unknown_budgets)}; accepted: {', '.join(_BUDGET_KEYS)}")
        hyperparams = {}
        for env_id in env_ids:
            zoo_entry = load_zoo_hyperparams(zoo_dir / entry.zoo_file, env_id)
            zoo_entry.update(copy.deepcopy((overrides.get(name) or {}).get(env_id, {})))
            hyperparams[env_id] = zoo_entry
        parsed.append(AlgorithmSpec(name, tuple(modes), hyperparams=hyperparams, **resolved))
    return tuple(parsed)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.]+", "_", text).strip("_")


@dataclass(frozen=True, eq=False)
class Job:
    """
    One unit of work of a study; its ``key`` (a hash of ``to_dict()``) identifies its result.

    :param kind: one of ``JOB_KINDS``
    :param algorithm: the algorithm's name
    :param seed: the seed of the model and its envs
    :param budget: frames of training or adaptation
    :param settings: hyper-parameters (rl-zoo entry of the env trained on), evaluation settings, padding
    :param train: the meta-training condition (``meta_train`` and ``adapt`` jobs)
    :param test: the test condition (``expert``, ``scratch`` and ``adapt`` jobs)
    :param mode: the adaptation mode (``adapt`` jobs)
    :param task: the single test task (``expert`` jobs and single-task ``adapt`` jobs)
    :param parent: name of the ``meta_train`` job whose checkpoint an ``adapt`` job starts from
    """

    kind: str
    algorithm: str
    seed: int
    budget: int
    settings: Mapping[str, Any]
    train: Condition | None = None
    test: Condition | None = None
    mode: str | None = None
    task: Sequence[float] | None = None
    parent: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "algorithm": self.algorithm,
            "seed": self.seed,
            "budget": self.budget,
            "settings": self.settings,
            "train": None if self.train is None else self.train.to_dict(),
            "test": None if self.test is None else self.test.to_dict(),
            "mode": self.mode,
            "task": None if self.task is None else list(self.task),
            "parent": self.parent,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Job:
        return cls(
            kind=data["kind"],
            algorithm=data["algorithm"],
            seed=data["seed"],
            budget=data["budget"],
            settings=data["settings"],
            train=None if data["train"] is None else Condition.from_dict(data["train"]),
            test=None if data["test"] is None else Condition.from_dict(data["test"]),
            mode=data["mode"],
            task=data["task"],
            parent=data["parent"],
        )

    @property
    def key(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    @property
    def name(self) -> str:
        """A readable file name: what the job is, then its key."""
        parts = [self.algorithm]
        if self.mode is not None:
            parts.append(self.mode)
        if self.train is not None:
            parts.append(f"{self.train.env_id.split('/')[-1]}-{self.train.split}")
        if self.test is not None:
            parts.append(f"to-{self.test.env_id.split('/')[-1]}-{self.test.split}")
        parts.append(f"s{self.seed}")
        return f"{_slug('-'.join(parts))}-{self.key}"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Job) and self.key == other.key

    def __hash__(self) -> int:
        return hash(self.key)

    def __repr__(self) -> str:
        return f"Job({self.kind}: {self.name})"


class ResultStore:
    """
    The results of a study's jobs: ``ROOT/results/KIND/NAME.json`` with ``{"job": ..., "result": ...}``, and the
    meta-trained checkpoints ``ROOT/checkpoints/NAME.zip``.

    :param root: the study's output folder
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def path(self, job: Job) -> Path:
        return self.root / "results" / job.kind / f"{job.name}.json"

    def checkpoint(self, name: str) -> Path:
        """:return: where the checkpoint of the ``meta_train`` job of this name lives"""
        return self.root / "checkpoints" / f"{name}.zip"

    def has(self, job: Job) -> bool:
        return self.path(job).exists()

    def load(self, job: Job) -> dict[str, Any]:
        with open(self.path(job)) as file:
            return json.load(file)["result"]

    def save(self, job: Job, result: Mapping[str, Any]) -> None:
        write_json_atomic(self.path(job), {"job": job.to_dict(), "result": result})

    def records(self) -> Iterable[tuple[Job, dict[str, Any]]]:
        """:return: every stored (job, result), in file-name order"""
        for path in sorted((self.root / "results").glob("*/*.json")):
            with open(path) as file:
                record = json.load(file)
            yield Job.from_dict(record["job"]), record["result"]


#: A job function: runs one job and returns its JSON-safe result; the store gives it the checkpoint paths.
JobFunction = Callable[[Job, ResultStore, bool], dict[str, Any]]


def make_env(job: Job, condition: Condition, seed: int, task: Sequence[float] | None = None) -> Any:
    """
    Build the vectorised env of a job from its rl-zoo settings (``n_envs``, ``env_kwargs``, ``episodes_per_trial``).

    :param job: the job (its settings give the env options and the padding)
    :param condition: the env id and split
    :param seed: seed of the envs
    :param task: pin every env to this task (a single-task env)
    """
    hyperparams = job.settings["hyperparams"]
    env_kwargs = dict(hyperparams.get("env_kwargs") or {})
    if task is not None:
        env_kwargs["task"] = list(task)
    return make_meta_vec_env(
        condition.env_id,
        split=condition.split,
        n_envs=hyperparams.get("n_envs", 1),
        seed=seed,
        episodes_per_trial=hyperparams.get("episodes_per_trial"),
        pad_to=job.settings["pad_to"],
        **env_kwargs,
    )


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """
    Read an rl-zoo ``policy_kwargs`` string such as ``"dict(net_arch=[64, 64], activation_fn=nn.Tanh)"``: rl-zoo
    evaluates it as Python with ``torch.nn`` as ``nn``; so does this, with nothing else in scope.

    :param text: the expression
    """
    import torch

    try:
        value = eval(text, {"__builtins__": {}}, {"dict": dict, "nn": torch.nn, "th": torch})
    except Exception as error:
        raise ValueError(f"policy_kwargs {text!r} is not a valid expression: {error}") from None
    if not isinstance(value, dict):
        raise ValueError(f"policy_kwargs {text!r} must give a dict, got {type(value).__name__}")
    return value


def make_model(algorithm: str, hyperparams: Mapping[str, Any], env: Any, seed: int, verbose: int = 0) -> Any:
    """
    A freshly initialised model from an rl-zoo entry: ``policy`` and the algorithm's arguments (env keys left out).

    :param algorithm: a registered algorithm (``sb3_meta.registry.ALGORITHMS``)
    :param hyperparams: the rl-zoo entry
    :param env: the env to train on
    :param seed: the model's seed
    :param verbose: SB3 verbosity
    """
    kwargs = {k: v for k, v in hyperparams.items() if k not in ENV_KEYS + ZOO_KEYS}
    if isinstance(kwargs.get("policy_kwargs"), str):
        kwargs["policy_kwargs"] = parse_policy_kwargs(kwargs["policy_kwargs"])
    return algorithm_class(algorithm)(hyperparams["policy"], env, seed=seed, verbose=verbose, **kwargs)


def _eval_freq(job: Job) -> int:
    return max(1, job.budget // job.settings["n_evaluations"])


def run_job(job: Job, store: ResultStore, progress_bar: bool = False) -> dict[str, Any]:
    """
    The study's job function: meta-trains, or runs ``adapt_ood`` (``sb3_meta.adaptation``) for a baseline or an
    adaptation, and returns the JSON-safe result.

    :param job: the job
    :param store: the study's result store (checkpoint paths)
    :param progress_bar: show the job's training progress bar
    """
    hyperparams = job.settings["hyperparams"]
    if job.kind == "meta_train":
        assert job.train is not None, f"meta-training job {job.name} has no train condition"
        env = make_env(job, job.train, job.seed)
        eval_env = make_env(job, job.train, job.seed + 10_000)
        model = make_model(job.algorithm, hyperparams, env, job.seed)
        checkpoint = store.checkpoint(job.name)
        store.root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=store.root, prefix=".train-") as folder:
            callback = BestModelCallback(
                eval_env, eval_freq=_eval_freq(job), save_path=folder, n_eval_trials=job.settings["n_eval_trials"]
            )
            model.learn(job.budget, callback=callback, progress_bar=progress_bar)
            # The callback evaluates at frame 0 too: the best model and the evaluations exist whatever the budget.
            curve = {"frames": list(callback.frames), "returns": list(callback.returns)}
            checkpoint.parent.mkdir(parents=True, exist_ok=True)
            # A rename within one filesystem: the checkpoint appears whole, before the result that points to it.
            os.replace(Path(folder) / "best_model.zip", checkpoint)
        return {"checkpoint": checkpoint.name, "num_timesteps": int(model.num_timesteps), "curve": curve}
    assert job.test is not None, f"job {job.name} has no test condition"
    if job.kind == "adapt":
        assert job.parent is not None and job.mode is not None, (
            f"adaptation job {job.name} lacks its checkpoint or mode"
        )
        env = make_env(job, job.test, job.seed, task=job.task)
        model = algorithm_class(job.algorithm).load(store.checkpoint(job.parent), env=env)
        mode = job.mode
    else:
        task = job.task if job.kind == "expert" else None
        env = make_env(job, job.test, job.seed, task=task)
        model = make_model(job.algorithm, hyperparams, env, job.seed)
        mode = "gradient" if job.kind == "expert" else "cmt"
    result = adapt_ood(
        model,
        env,
        mode,
        job.budget,
        eval_freq=_eval_freq(job),
        n_eval_trials=job.settings["n_eval_trials"],
        progress_bar=progress_bar,
        seed=job.seed,
    )
    return result.to_dict()


def execute_job(job: Job, root: str | os.PathLike, job_fn: JobFunction = run_job, progress_bar: bool = False) -> str:
    """
    Run one job in a study worker and store its result; a job whose result exists is not run again (a retried task
    whose first attempt had finished).

    :param job: the job
    :param root: the study's output folder
    :param job_fn: the job function (``run_job``; tests inject their own)
    :param progress_bar: show the job's training progress bar
    :return: the job's name
    """
    import torch

    # One torch thread per worker: the workers already use every core (DESIGN.md section 7).
    torch.set_num_threads(1)
    store = ResultStore(root)
    if not store.has(job):
        store.save(job, job_fn(job, store, progress_bar))
    return job.name
