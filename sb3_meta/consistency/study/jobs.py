"""The jobs of a study: ``Condition``, ``Job``, ``ResultStore`` (results written atomically) and ``run_job``."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import re
import shutil
import signal
import time
import warnings
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.adaptation import BestModelCallback, adapt_ood, train_baseline
from sb3_meta.adaptation.callbacks import EVAL_SEED_OFFSET
from sb3_meta.common.callbacks import CheckFinite
from sb3_meta.common.evaluation import record_paths
from sb3_meta.common.files import locked_folder, read_json, write_json_atomic
from sb3_meta.common.presets import algorithm_class, make_env, make_model
from sb3_meta.common.snapshots import DEFAULT_SNAPSHOT_SECONDS, TrainingSnapshot
from sb3_meta.envs import unwrapped_meta_env
from sb3_meta.registry import env_entry

JOB_KINDS = ("meta_train", "expert", "scratch", "adapt")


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
        return _task_space(self.env_id, self.split)

    def to_dict(self) -> dict[str, str]:
        return {"env_id": self.env_id, "split": self.split}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Condition:
        return cls(data["env_id"], data["split"])


@functools.cache
def _task_space(env_id: str, split: str) -> Any:
    # Task spaces are immutable: one env made per condition, however many jobs draw their tasks from it.
    env = gym.make(env_id, split=split)
    space = unwrapped_meta_env(env).task_space
    env.close()
    return space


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
    The results of a study's jobs: ``ROOT/results/KIND/NAME.json`` with ``{"job": ..., "result": ..., "run": ...}``
    (``run``: how long the job took, apart from the result so that results compare equal across machines), and the
    meta-trained checkpoints ``ROOT/checkpoints/NAME.zip``. A job that runs keeps its work in ``ROOT/running/NAME/``
    (its training snapshot, a meta-training's best checkpoint so far) until its result is stored.

    :param root: the study's output folder
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self._snapshots: dict[str, TrainingSnapshot] = {}

    def path(self, job: Job) -> Path:
        return self.root / "results" / job.kind / f"{job.name}.json"

    def work_folder(self, job: Job) -> Path:
        """:return: where the job keeps its work while it runs (removed once its result is stored)"""
        return self.root / "running" / job.name

    def remove_work(self, job: Job) -> None:
        """
        Remove a job's work folder once its result is stored: the work it was made from (snapshot, best checkpoint so
        far) is no longer needed, nor the folder of running jobs once none is left (another job's work keeps it).
        """
        shutil.rmtree(self.work_folder(job), ignore_errors=True)
        with contextlib.suppress(OSError):  # rmdir fails on a folder with content
            self.work_folder(job).parent.rmdir()

    def snapshot(self, job: Job, every_seconds: float = DEFAULT_SNAPSHOT_SECONDS) -> TrainingSnapshot:
        """:return: the job's resumable training snapshot, written every ``every_seconds``"""
        snapshot = TrainingSnapshot(self.work_folder(job) / "snapshot.pkl", every_seconds)
        self._snapshots[job.name] = snapshot
        return snapshot

    def resumed_snapshot(self, job: Job) -> TrainingSnapshot | None:
        """
        :return: the snapshot from which the job's training in this process resumed (the last one ``snapshot`` gave
            for it), or ``None`` if it started from scratch (no snapshot, or one it could not read)
        """
        snapshot = self._snapshots.get(job.name)
        return snapshot if snapshot is not None and snapshot.resumed else None

    def checkpoint(self, name: str) -> Path:
        """:return: where the checkpoint of the ``meta_train`` job of this name lives"""
        return self.root / "checkpoints" / f"{name}.zip"

    def has(self, job: Job) -> bool:
        """
        Whether the job has a readable result; a corrupted one is reported and counts as none, so it reruns. A
        meta-training counts as done only while its checkpoint reads too (``meta_training_done``).
        """
        if job.kind == "meta_train":
            return self.meta_training_done(job.name)
        return self._read(self.path(job)) is not None

    def meta_training_done(self, name: str) -> bool:
        """
        Whether the ``meta_train`` job of this name has a readable result and a checkpoint whose zip reads (every
        member's checksum verified); a missing or corrupted checkpoint is reported, and the meta-training runs again.
        """
        if self._read(self.root / "results" / "meta_train" / f"{name}.json") is None:
            return False
        path = self.checkpoint(name)
        try:
            with zipfile.ZipFile(path) as checkpoint:
                if checkpoint.testzip() is None:
                    return True
        except (OSError, zipfile.BadZipFile):
            pass
        warnings.warn(f"The checkpoint {path} of {name} is missing or unreadable; it will be meta-trained again")
        return False

    def load(self, job: Job) -> dict[str, Any]:
        record = self._read(self.path(job))
        if record is None:
            raise FileNotFoundError(f"No readable result of {job.name} at {self.path(job)}")
        return record["result"]

    @staticmethod
    def _read(path: Path) -> dict[str, Any] | None:
        """The record at ``path``, or ``None`` when there is none or it is corrupted (with a warning naming it)."""
        if not path.exists():
            return None
        try:
            record = read_json(path)
        except ValueError as error:
            warnings.warn(f"{error}; the job will run again", stacklevel=3)
            return None
        if not isinstance(record, dict) or not {"job", "result"} <= set(record):
            warnings.warn(f"{path}: not a study result (no 'job' and 'result'); the job will run again", stacklevel=3)
            return None
        return record

    def save(self, job: Job, result: Mapping[str, Any], run: Mapping[str, Any] | None = None) -> None:
        """
        :param job: the job
        :param result: its result
        :param run: how it ran (``seconds``: its wall-clock time in its worker, ``cpu_seconds``: the worker's CPU time
            over the job, ``cores``: the worker's torch threads; a resumed job's ``resumed``, and its
            ``earlier_cpu_seconds``, the CPU time of its earlier attempts up to its snapshot, counted in
            ``cpu_seconds``)
        """
        record = {"job": job.to_dict(), "result": result}
        if run is not None:
            record["run"] = dict(run)
        write_json_atomic(self.path(job), record)

    def _stored(self) -> Iterable[dict[str, Any]]:
        """:return: every readable record, in file-name order"""
        for path in sorted((self.root / "results").glob("*/*.json")):
            record = self._read(path)
            if record is not None:
                yield record

    def runs(self) -> Iterable[tuple[Job, dict[str, Any]]]:
        """:return: every stored (job, run) whose record says how it ran (``save``'s ``run``), in file-name order"""
        return ((Job.from_dict(record["job"]), record["run"]) for record in self._stored() if "run" in record)

    def records(self) -> Iterable[tuple[Job, dict[str, Any]]]:
        """:return: every stored (job, result), in file-name order"""
        return ((Job.from_dict(record["job"]), record["result"]) for record in self._stored())


#: A job function: runs one job and returns its JSON-safe result; the store gives it the checkpoint paths.
JobFunction = Callable[[Job, ResultStore, bool], dict[str, Any]]


class JobTimeout(TimeoutError):
    """A job ran past its study's time limit (``TimeLimit``)."""


@dataclass(frozen=True)
class TimeLimit:
    """
    A job function that stops its job with ``JobTimeout`` once it has run ``seconds``: a timer signal in the worker
    process, whichever backend started it, so that a job stuck or far slower than planned is reported as failed
    and the study goes on.

    :param job_fn: the job function it limits
    :param seconds: the limit of each job's wall-clock time
    """

    job_fn: JobFunction
    seconds: float

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"A job time limit must be positive, got {self.seconds!r}")

    def __call__(self, job: Job, store: ResultStore, progress_bar: bool) -> dict[str, Any]:
        def expire(signum: int, frame: Any) -> None:
            raise JobTimeout(f"{job.name} ran past its time limit of {self.seconds:g} s")

        previous = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, self.seconds)
        try:
            return self.job_fn(job, store, progress_bar)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)


def job_env(job: Job, condition: Condition, seed: int, task: Sequence[float] | None = None) -> VecEnv:
    """
    The vectorised env of a job, from its rl-zoo settings and padding (``sb3_meta.common.presets.make_env``).

    :param job: the job (its settings give the env options and the padding)
    :param condition: the env id and split
    :param seed: seed of the envs
    :param task: pin every env to this task (a single-task env)
    """
    return make_env(job.settings["hyperparams"], condition.env_id, condition.split, seed, task, job.settings["pad_to"])


def _eval_freq(job: Job) -> int:
    return max(1, job.budget // job.settings["n_evaluations"])


def run_job(
    job: Job, store: ResultStore, progress_bar: bool = False, snapshot_every: float | None = DEFAULT_SNAPSHOT_SECONDS
) -> dict[str, Any]:
    """
    The study's job function: meta-trains, trains a baseline (``train_baseline``) or adapts (``adapt_ood``), by the
    function of its kind (``JOB_RUNNERS``), and returns the JSON-safe result. Its training is resumable: a job killed
    mid-way and run again continues from its last snapshot (``ResultStore.snapshot``) to the result an uninterrupted
    run gives.

    :param job: the job
    :param store: the study's result store (checkpoint paths)
    :param progress_bar: show the job's training progress bar
    :param snapshot_every: seconds between snapshots of the training (``None``: none, a killed job starts over)
    """
    snapshot = None if snapshot_every is None else store.snapshot(job, snapshot_every)
    return JOB_RUNNERS[job.kind](job, store, progress_bar, snapshot)


def run_meta_training(
    job: Job, store: ResultStore, progress_bar: bool, snapshot: TrainingSnapshot | None
) -> dict[str, Any]:
    """A ``meta_train`` job: meta-train on the train condition, keep the best checkpoint (``BestModelCallback``)."""
    assert job.train is not None, f"meta-training job {job.name} has no train condition"
    env = job_env(job, job.train, job.seed)
    eval_env = job_env(job, job.train, job.seed + EVAL_SEED_OFFSET)
    model = make_model(job.algorithm, job.settings["hyperparams"], env, job.seed)
    checkpoint = store.checkpoint(job.name)
    folder = store.work_folder(job)
    folder.mkdir(parents=True, exist_ok=True)
    callback = BestModelCallback(
        eval_env,
        eval_freq=_eval_freq(job),
        save_path=str(folder),
        n_eval_trials=job.settings["n_eval_trials"],
        eval_seed=job.seed + EVAL_SEED_OFFSET,
    )
    callbacks = [callback, CheckFinite()]
    if snapshot is None:
        model.learn(job.budget, callback=callbacks, progress_bar=progress_bar)
    else:
        snapshot.learn(model, job.budget, callbacks, progress_bar=progress_bar)
    checkpoint.parent.mkdir(parents=True, exist_ok=True)
    # A rename within one filesystem: the checkpoint appears whole, before the result that points to it.
    os.replace(folder / "best_model.zip", checkpoint)
    # The callback evaluates at frame 0 too: the best model and the evaluations exist whatever the budget.
    result = {
        "checkpoint": checkpoint.name,
        "num_timesteps": int(model.num_timesteps),
        "curve": callback.curve.to_dict(),
        "best_frame": int(callback.best_frame),
        "best_return": float(callback.best_return),
        "learnt_nothing": bool(callback.learnt_nothing),
    }
    if callback.success_curve is not None:
        result["success_curve"] = callback.success_curve.to_dict()
    return result


def _adaptation_options(job: Job, progress_bar: bool, snapshot: TrainingSnapshot | None) -> dict[str, Any]:
    """The options of ``adapt_ood`` and ``train_baseline`` that every test-side job passes."""
    return {
        "eval_freq": _eval_freq(job),
        "n_eval_trials": job.settings["n_eval_trials"],
        "progress_bar": progress_bar,
        "seed": job.seed,
        "callback": CheckFinite(),
        "snapshot": snapshot,
    }


def run_adaptation(
    job: Job, store: ResultStore, progress_bar: bool, snapshot: TrainingSnapshot | None
) -> dict[str, Any]:
    """An ``adapt`` job: load its meta-training's checkpoint and adapt it to the test condition by its mode."""
    assert job.test is not None and job.parent is not None and job.mode is not None, (
        f"adaptation job {job.name} lacks its test condition, checkpoint or mode"
    )
    env = job_env(job, job.test, job.seed, task=job.task)
    model = algorithm_class(job.algorithm).load(store.checkpoint(job.parent), env=env)
    options = _adaptation_options(job, progress_bar, snapshot)
    return _with_paths(job, model, adapt_ood(model, env, job.mode, job.budget, **options).to_dict())


def run_baseline(job: Job, store: ResultStore, progress_bar: bool, snapshot: TrainingSnapshot | None) -> dict[str, Any]:
    """An ``expert`` or ``scratch`` job: a fresh model trained on the test task or split (``train_baseline``)."""
    assert job.test is not None, f"job {job.name} has no test condition"
    env = job_env(job, job.test, job.seed, task=job.task if job.kind == "expert" else None)
    untrained = make_model(job.algorithm, job.settings["hyperparams"], env, job.seed)
    options = _adaptation_options(job, progress_bar, snapshot)
    return _with_paths(job, untrained, train_baseline(job.kind, untrained, env, job.budget, **options).to_dict())


#: The function that runs each kind of job (``JOB_KINDS``), ``(job, store, progress_bar, snapshot) -> result``.
JOB_RUNNERS: dict[str, Callable[[Job, ResultStore, bool, TrainingSnapshot | None], dict[str, Any]]] = {
    "meta_train": run_meta_training,
    "expert": run_baseline,
    "scratch": run_baseline,
    "adapt": run_adaptation,
}


def _with_paths(job: Job, model: Any, result: dict[str, Any]) -> dict[str, Any]:
    """
    On navigation, a single-task job's result also keeps the agent's path on its task after the job (the frozen
    meta-trained agent in context, the adapted one, the expert), one list of positions per episode of a trial: the
    report draws them as the paper's exploration figures. MAML's in-context path would need its inner step: none.
    """
    assert job.test is not None
    if job.task is None or env_entry(job.test.env_id).task_family != "navigation":
        return result
    if job.algorithm == "maml" and job.mode == "in_context":
        return result
    env = job_env(job, job.test, job.seed + EVAL_SEED_OFFSET, task=job.task)
    result["paths"] = [path.tolist() for path in record_paths(model, env, seed=job.seed + EVAL_SEED_OFFSET)]
    env.close()
    return result


class StudyJobRunning(RuntimeError):
    """A job was not run because another process holds its work folder: it is running there."""


@contextlib.contextmanager
def _environment(**variables: str) -> Iterator[None]:
    """Set environment variables while the ``with`` block runs (the serial backend runs jobs in the driver)."""
    saved = {name: os.environ.get(name) for name in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _execute(job: Job, store: ResultStore, job_fn: JobFunction, progress_bar: bool) -> None:
    """Run a job that has no result, and store its result with the record of its run."""
    start, cpu_start = time.perf_counter(), time.process_time()
    # SB3's logger makes a folder for its files even when it writes none: in the job's work folder, not in /tmp.
    with _environment(SB3_LOGDIR=str(store.work_folder(job))):
        result = job_fn(job, store, progress_bar)
    snapshot = store.resumed_snapshot(job)
    # CPU seconds beside wall-clock ones: on a shared machine they measure the job's core-time far better. A job
    # resumed from its snapshot also counts the CPU time of the earlier attempts up to it (their work past it was
    # lost, and done again in this attempt).
    earlier = 0.0 if snapshot is None else snapshot.earlier_cpu_seconds
    run = {
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu_start + earlier,
        "cores": torch.get_num_threads(),
    }
    if snapshot is not None:
        run["resumed"] = True  # its seconds are those of the last attempt only
        run["earlier_cpu_seconds"] = earlier  # in cpu_seconds, which counts every attempt
    store.save(job, result, run)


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
    # One torch thread per worker: the workers already use every core, and two torch threads per process made
    # reference implementations several times slower on a machine of two cores.
    torch.set_num_threads(1)
    store = ResultStore(root)
    if store.has(job):
        store.remove_work(job)
        return job.name
    with contextlib.ExitStack() as lock:
        try:
            lock.enter_context(locked_folder(store.work_folder(job)))
        except BlockingIOError:
            raise StudyJobRunning(
                f"{job.name} is running in another process (its work folder {store.work_folder(job)} is locked); it "
                "is left to that process"
            ) from None
        # Checked again under the job's lock: another process may have finished it in between.
        if not store.has(job):
            _execute(job, store, job_fn, progress_bar)
    store.remove_work(job)
    return job.name
