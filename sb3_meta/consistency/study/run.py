"""
Running one job of a study: ``run_job`` (its env and model, then the function of its kind, ``JOB_RUNNERS``),
``execute_job`` (in a worker, under the job's lock, its result stored with the record of its run) and ``TimeLimit``.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.adaptation import BestModelCallback, adapt_ood, train_baseline
from sb3_meta.adaptation.callbacks import EVAL_SEED_OFFSET
from sb3_meta.common.callbacks import CheckFinite
from sb3_meta.common.evaluation import record_paths
from sb3_meta.common.files import locked_folder
from sb3_meta.common.presets import algorithm_class, make_env, make_model
from sb3_meta.common.snapshots import DEFAULT_SNAPSHOT_SECONDS, TrainingSnapshot
from sb3_meta.consistency.study.jobs import Condition, Job
from sb3_meta.consistency.study.store import ResultStore
from sb3_meta.registry import env_entry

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


def job_env(
    job: Job,
    condition: Condition,
    seed: int,
    task: Sequence[float] | None = None,
    evaluation: bool = False,
    max_envs: int | None = None,
) -> VecEnv:
    """
    The vectorised env of a job, from its rl-zoo settings and padding (``sb3_meta.common.presets.make_env``).

    :param job: the job (its settings give the env options and the padding)
    :param condition: the env id and split
    :param seed: seed of the envs
    :param task: pin every env to this task (a single-task env)
    :param evaluation: an evaluation env (``evaluation_hyperparams``)
    :param max_envs: at most this many envs (``None``: the settings' ``n_envs``), for an env that is never trained on
    """
    hyperparams = evaluation_hyperparams(job.settings) if evaluation else dict(job.settings["hyperparams"])
    if max_envs is not None:
        hyperparams["n_envs"] = min(hyperparams.get("n_envs", 1), max_envs)
    return make_env(hyperparams, condition.env_id, condition.split, seed, task, job.settings["pad_to"])


def evaluation_hyperparams(settings: Mapping[str, Any]) -> dict[str, Any]:
    """
    The rl-zoo entry that builds a job's evaluation envs: no more envs than an evaluation's trials (the others would
    step without counting), with trials that go on for the settings' ``scored_episodes``, scored alone.

    :param settings: a job's settings
    """
    hyperparams = dict(settings["hyperparams"])
    hyperparams["n_envs"] = min(hyperparams.get("n_envs", 1), settings["n_eval_trials"])
    scored = settings.get("scored_episodes")
    if scored is not None:
        hyperparams["env_kwargs"] = {**hyperparams["env_kwargs"], "scored_episodes": scored}
    return hyperparams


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
    eval_env = job_env(job, job.train, job.seed + EVAL_SEED_OFFSET, evaluation=True)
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
        # At each evaluation, the return of each episode index within a trial (MAML: its one value).
        "episode_returns": callback.episode_returns,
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
        "scored_episodes": job.settings.get("scored_episodes"),
    }


def run_adaptation(
    job: Job, store: ResultStore, progress_bar: bool, snapshot: TrainingSnapshot | None
) -> dict[str, Any]:
    """An ``adapt`` job: load its meta-training's checkpoint and adapt it to the test condition by its mode."""
    assert job.test is not None and job.parent is not None and job.mode is not None, (
        f"adaptation job {job.name} lacks its test condition, checkpoint or mode"
    )
    # In context, the model is only evaluated, on as many envs as an evaluation's trials (``adapt_ood``'s eval env):
    # the preset's training envs would be built for nothing, which on Meta-World is most of the job. The model is
    # loaded without them, since it never trains: MAML checks that its env has one env per meta-batch episode.
    in_context = job.mode == "in_context"
    env = job_env(
        job, job.test, job.seed, task=job.task, max_envs=job.settings["n_eval_trials"] if in_context else None
    )
    model = algorithm_class(job.algorithm).load(store.checkpoint(job.parent), env=None if in_context else env)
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
    # The path is env 0's: the others would step for nothing.
    env = job_env(job, job.test, job.seed + EVAL_SEED_OFFSET, task=job.task, max_envs=1)
    result["paths"] = [path.tolist() for path in record_paths(model, env, seed=job.seed + EVAL_SEED_OFFSET)]
    env.close()
    return result


class StudyJobRunning(RuntimeError):
    """A job was not run because another process holds its work folder: it is running there."""


# Seconds a job waits for its work folder's lock. A killed driver's workers notice within half a second and exit, but
# a rerun started at once could find one of them still exiting, and would fail the job (and every adaptation of a
# meta-training) for a process that is all but gone.
JOB_LOCK_WAIT = 10.0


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


def execute_job(
    job: Job,
    root: str | os.PathLike,
    job_fn: JobFunction = run_job,
    progress_bar: bool = False,
    lock_wait: float = JOB_LOCK_WAIT,
) -> str:
    """
    Run one job in a study worker and store its result; a job whose result exists is not run again (a retried task
    whose first attempt had finished).

    :param job: the job
    :param root: the study's output folder
    :param job_fn: the job function (``run_job``; tests inject their own)
    :param progress_bar: show the job's training progress bar
    :param lock_wait: seconds to wait for another process that holds the job's work folder to let go
    :return: the job's name
    :raises StudyJobRunning: when another process still holds the job's work folder after ``lock_wait`` seconds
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
            lock.enter_context(locked_folder(store.work_folder(job), wait=lock_wait))
        except BlockingIOError:
            raise StudyJobRunning(
                f"{job.name} is running in another process (its work folder {store.work_folder(job)} is locked after "
                f"{lock_wait:g} s of waiting); it is left to that process"
            ) from None
        # Checked again under the job's lock: another process may have finished it in between.
        if not store.has(job):
            _execute(job, store, job_fn, progress_bar)
    store.remove_work(job)
    return job.name
