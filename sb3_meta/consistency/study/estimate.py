"""
What a study will cost before it runs (``sb3-meta study SPEC --dry-run``): jobs, frames and core-hours from a short
calibration on this machine.
"""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
import os
import pathlib
import platform
import tempfile
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from sb3_meta.adaptation.baselines import BASELINE_MODES
from sb3_meta.adaptation.mixin import MetaAlgorithmMixin
from sb3_meta.common.files import write_json_atomic
from sb3_meta.common.presets import make_env, make_model
from sb3_meta.consistency.study.jobs import JOB_KINDS, Job
from sb3_meta.consistency.study.run import evaluation_hyperparams, run_job
from sb3_meta.consistency.study.spec import StudySpec
from sb3_meta.consistency.study.store import ResultStore
from sb3_meta.envs import META_ENVS
from sb3_meta.registry import GRADIENT_MODES
from sb3_meta.version import __version__


@dataclass(frozen=True)
class Speed:
    """
    Measured speeds of one algorithm on one env id: training frames per CPU second, CPU seconds per evaluation with
    the algorithm's meta-test procedure (meta-training's and CMT's curves, in-context adaptation), the CPU seconds
    every job spends before it trains or evaluates (making its envs and model), and the CPU seconds per evaluation of
    the policy as it is, without that procedure (gradient adaptation's and the expert's curves; ``None``: as with
    it). MAML's meta-test runs an inner step on every task first, so that an evaluation of its meta-training costs
    many of its gradient adaptation's. And the CPU seconds of an in-context job, timed whole (``None``: its set-up and
    one evaluation).
    """

    frames_per_second: float
    seconds_per_evaluation: float
    seconds_per_setup: float = 0.0
    seconds_per_gradient_evaluation: float | None = None
    seconds_per_in_context_job: float | None = None

    def evaluation_seconds(self, job: Job) -> float:
        """:return: the CPU seconds of one evaluation along the job's curve"""
        # A baseline trains in its adaptation mode (the expert: gradient adaptation of a fresh model).
        mode = BASELINE_MODES.get(job.kind, job.mode)
        if mode in GRADIENT_MODES and self.seconds_per_gradient_evaluation is not None:
            return self.seconds_per_gradient_evaluation
        return self.seconds_per_evaluation


@dataclass(frozen=True)
class KindEstimate:
    """
    The jobs of one algorithm and kind: how many, their frames, and the core-hours they need; how many of them have no
    result yet and the core-hours those need; and, for those of them that already ran (their results say how long they
    took), the measured core-hours beside the estimate of the same jobs.
    """

    algorithm: str
    kind: str
    n_jobs: int
    frames: int
    core_hours: float
    n_left: int
    left_hours: float
    n_measured: int = 0
    measured_hours: float = 0.0
    estimated_measured_hours: float = 0.0


#: The least CPU time of the timed updates of a calibration.
CALIBRATION_SECONDS = 10.0


def update_frames(algorithm: str, hyperparams: dict[str, Any], env_id: str) -> int:
    """:return: the frames of one update of an algorithm with these hyper-parameters (one rollout or meta-batch)"""
    if algorithm == "maml":
        episode = META_ENVS[env_id][1]
        episodes = hyperparams.get("meta_batch_size", 10) * hyperparams.get("fast_batch_size", 10)
        return episodes * episode * (hyperparams.get("num_inner_steps", 1) + 1)
    return hyperparams.get("n_envs", 1) * hyperparams.get("n_steps", 2048)


def warmup_frames(model: Any) -> int:
    """
    :return: the frames before an algorithm's updates run at their steady cost: VariBAD's precollect phase, whose
        rollouts skip the PPO and VAE updates; none for the others
    """
    return int(getattr(model, "vae_precollect_frames", 0))


def _in_context_seconds(model: Any, job: Job) -> float:
    """
    :return: the CPU seconds of an in-context job run by the study's job function with ``model`` as its checkpoint
        (its second run): making its env, loading the checkpoint, evaluating it on the job's task (MAML: its inner step
        on that one task) and what the job keeps besides (the agent's paths on navigation)
    """
    with tempfile.TemporaryDirectory() as root:
        store = ResultStore(root)
        assert job.parent is not None, f"in-context job {job.name} has no checkpoint"
        checkpoint = store.checkpoint(job.parent)
        checkpoint.parent.mkdir(parents=True)
        model.save(checkpoint)
        run_job(job, store, snapshot_every=None)  # untimed: the first run pays the first calls' costs
        start = time.process_time()
        run_job(job, store, snapshot_every=None)
        return time.process_time() - start


def calibrate(
    algorithm: str,
    hyperparams: dict[str, Any],
    env_id: str,
    split: str,
    n_eval_trials: int,
    pad_to: str | None = None,
    min_seconds: float | None = None,
    in_context_job: Job | None = None,
    eval_hyperparams: dict[str, Any] | None = None,
) -> Speed:
    """
    Time updates of an algorithm on an env (``min_seconds`` of them, one at least) past its warm-up, one evaluation
    with its meta-test procedure and one without, and the making of a job's envs and model (one torch thread). The
    warm-up (``warmup_frames`` and one update, which pays the first call's costs) runs untimed: timed, VariBAD's
    precollect rollouts, which skip every update, would price it at about twice its speed.
    The making of a job's envs and model is timed last, once the calibration's own are closed (their making paid the
    imports), so that no more envs are alive at once than one job has.

    :param algorithm: the algorithm's name
    :param hyperparams: its rl-zoo entry for ``env_id``, as the study uses it
    :param env_id: the env id
    :param split: a split of the env to train and evaluate on
    :param n_eval_trials: trials (tasks for MAML's meta-test) of an evaluation
    :param pad_to: the study's padding
    :param min_seconds: time updates until they have taken at least this much CPU time (one at least; ``None``:
        ``CALIBRATION_SECONDS``): a shared machine's load changes from second to second, and a short update sees
        only its load of the moment
    :param in_context_job: an in-context job of the study on this env, timed whole with the calibrated model as its
        checkpoint (``None``: none)
    :param eval_hyperparams: the entry that builds the evaluation envs, as the study's jobs build them
        (``evaluation_hyperparams``; ``None``: ``hyperparams``)
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = make_env(hyperparams, env_id, split, seed=0, pad_to=pad_to)
        eval_env = make_env(eval_hyperparams or hyperparams, env_id, split, seed=1, pad_to=pad_to)
        model = make_model(algorithm, hyperparams, env, seed=0)
        update = update_frames(algorithm, hyperparams, env_id)
        model.learn(warmup_frames(model) + update)
        warm = model.num_timesteps
        # CPU time of this process (one torch thread): core-seconds, which another load on the machine inflates far
        # less than wall-clock time (1.6x against 3.3x, measured with four other processes on two cores).
        least = CALIBRATION_SECONDS if min_seconds is None else min_seconds
        start, n_updates = time.process_time(), 0
        # One update past the floor is enough: on Meta-World one takes minutes, and each more adds them to the dry-run.
        while n_updates < 1 or time.process_time() - start < least:
            model.learn(update, reset_num_timesteps=False)
            n_updates += 1
        train_seconds = time.process_time() - start
        meta_test_seconds = _evaluation_seconds(model, eval_env, n_eval_trials, meta_test=True)
        # The context methods' evaluation ignores meta_test (they adapt in context either way): timed once.
        as_is_seconds = (
            meta_test_seconds
            if type(model).evaluate_return is MetaAlgorithmMixin.evaluate_return
            else _evaluation_seconds(model, eval_env, n_eval_trials, meta_test=False)
        )
        in_context = None if in_context_job is None else _in_context_seconds(model, in_context_job)
        env.close()
        eval_env.close()
        speed = (model.num_timesteps - warm) / train_seconds
        del model, env, eval_env
        # Timed once the calibration's own envs are gone, so that one job's envs at most are alive at a time: MAML's
        # preset makes 200 ML10 envs of about 24 MB each.
        setup_seconds = _setup_seconds(algorithm, hyperparams, env_id, split, pad_to, eval_hyperparams)
    finally:
        torch.set_num_threads(threads)
    return Speed(speed, meta_test_seconds, setup_seconds, as_is_seconds, in_context)


def _setup_seconds(
    algorithm: str,
    hyperparams: dict[str, Any],
    env_id: str,
    split: str,
    pad_to: str | None,
    eval_hyperparams: dict[str, Any] | None,
) -> float:
    """:return: the CPU seconds a job spends making its training env, its evaluation env and its model"""
    start = time.process_time()
    env = make_env(hyperparams, env_id, split, seed=2, pad_to=pad_to)
    eval_env = make_env(eval_hyperparams or hyperparams, env_id, split, seed=3, pad_to=pad_to)
    make_model(algorithm, hyperparams, env, seed=0)
    seconds = time.process_time() - start
    env.close()
    eval_env.close()
    return seconds


def _evaluation_seconds(model: Any, env: Any, n_eval_trials: int, meta_test: bool) -> float:
    """:return: the CPU seconds of one evaluation of ``model`` on ``env``, with or without its meta-test procedure"""
    start = time.process_time()
    model.evaluate_return(env, n_eval_trials, meta_test=meta_test, seed=0)
    return time.process_time() - start


def _env_of(job: Job) -> tuple[str, str]:
    condition = job.train if job.kind == "meta_train" else job.test
    assert condition is not None
    return condition.env_id, condition.split


def job_seconds(job: Job, speed: Speed) -> float:
    """:return: the estimated seconds of one job at ``speed``: its set-up, its frames and its evaluations"""
    if job.kind == "adapt" and job.mode == "in_context":
        if speed.seconds_per_in_context_job is not None:
            return speed.seconds_per_in_context_job
        return speed.seconds_per_setup + speed.seconds_per_evaluation  # one evaluation, no training
    evaluations = job.settings["n_evaluations"] + 1
    training = job.budget / speed.frames_per_second + evaluations * speed.evaluation_seconds(job)
    return speed.seconds_per_setup + training


#: The file of a study folder that keeps its calibrations (``calibrate_study``'s ``cache``).
CALIBRATION_FILE = "calibration.json"


def _machine() -> dict[str, Any]:
    """:return: what a calibration's speeds depend on besides its inputs: this machine and the code's versions"""
    return {
        "node": platform.node(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "sb3_meta": __version__,
        "torch": torch.__version__,
    }


def _calibration_key(inputs: dict[str, Any]) -> str:
    described = json.dumps({**inputs, "on": _machine()}, sort_keys=True, default=str)
    return hashlib.sha256(described.encode()).hexdigest()[:16]


def calibrate_study(
    spec: StudySpec,
    progress: bool = False,
    cache: str | os.PathLike | None = None,
    recalibrate: bool = False,
) -> dict[tuple[str, str], Speed]:
    """
    :param spec: the study
    :param progress: print each calibration as it runs
    :param cache: a JSON file of earlier calibrations (``None``: none): a calibration of the same inputs (the
        algorithm, its hyper-parameters, the env and split, the evaluation and the in-context job) on this machine with
        these versions of sb3-meta and torch is read from it instead of measured again, and every new one is added to it
        (written atomically)
    :param recalibrate: measure every calibration again, replacing what ``cache`` holds
    :return: the speeds of each algorithm on each env id of the study (``calibrate``, on the first split of the env
        that the study trains or tests the algorithm on, with its first in-context job on that env timed whole)
    """
    jobs = spec.jobs()
    path = None if cache is None else pathlib.Path(cache)
    kept: dict[str, Any] = json.loads(path.read_text()) if path is not None and path.exists() else {}
    speeds: dict[tuple[str, str], Speed] = {}
    for job in jobs:
        env_id, split = _env_of(job)
        if (job.algorithm, env_id) in speeds:
            continue
        in_context = next(
            (
                other
                for other in jobs
                if other.algorithm == job.algorithm and other.mode == "in_context" and _env_of(other)[0] == env_id
            ),
            None,
        )
        inputs = {
            "algorithm": job.algorithm,
            "hyperparams": dict(job.settings["hyperparams"]),
            "env_id": env_id,
            "split": split,
            "n_eval_trials": job.settings["n_eval_trials"],
            "pad_to": job.settings["pad_to"],
            "in_context_job": None if in_context is None else in_context.name,
            "eval_hyperparams": evaluation_hyperparams(job.settings),
        }
        key = _calibration_key(inputs)
        if key in kept and not recalibrate:
            if progress:
                print(f"Calibration of {job.algorithm} on {env_id} from {path} ({kept[key]['measured']})", flush=True)
            speeds[job.algorithm, env_id] = Speed(**kept[key]["speed"])
            continue
        if progress:
            print(f"Calibrating {job.algorithm} on {env_id}...", flush=True)
        # The inputs are calibrate()'s arguments, the in-context job named where the key needs a name.
        speeds[job.algorithm, env_id] = calibrate(**{**inputs, "in_context_job": in_context})
        if path is not None:
            measured = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
            speed = dataclasses.asdict(speeds[job.algorithm, env_id])
            kept[key] = {"speed": speed, "measured": measured, "algorithm": job.algorithm, "env_id": env_id}
            write_json_atomic(path, kept)  # after each: an interrupted dry-run keeps what it measured
    return speeds


def estimate_study(
    spec: StudySpec,
    speeds: dict[tuple[str, str], Speed] | None = None,
    progress: bool = False,
    root: str | os.PathLike | None = None,
    recalibrate: bool = False,
) -> list[KindEstimate]:
    """
    The cost of a study, per algorithm and job kind.

    :param spec: the study
    :param speeds: speeds per (algorithm, env id) (``None``: ``calibrate`` each, on the first split of the env)
    :param progress: print each calibration as it runs
    :param root: the study's output folder: its jobs with a result are done (what is left is the rest), and those that
        recorded how long they ran give their measured times beside the estimate (``None``: none, every job is left);
        its ``CALIBRATION_FILE`` keeps the calibrations, so that asking again what is left measures nothing new
    :param recalibrate: measure the calibrations again rather than read those the folder keeps
    """
    jobs = spec.jobs()
    if speeds is None:
        cache = None if root is None else pathlib.Path(root) / CALIBRATION_FILE
        speeds = calibrate_study(spec, progress, cache=cache, recalibrate=recalibrate)
    ran: dict[str, float] = {}
    done: set[str] = set()
    store: ResultStore | None = None
    if root is not None:
        store = ResultStore(root)
        names = {job.name for job in jobs}
        done = {job.name for job in jobs if store.has(job)}
        runs = store.runs()
        # A job's core-time is its CPU time, which a shared machine's load inflates far less than its wall-clock time:
        # results that recorded their wall-clock time alone (of earlier versions) are no measure, nor is a resumed job
        # without the CPU time of its earlier attempts.
        ran = {
            job.name: run["cpu_seconds"]
            for job, run in runs
            if job.name in names and "cpu_seconds" in run and (not run.get("resumed") or "earlier_cpu_seconds" in run)
        }
    # Per (algorithm, kind), KindEstimate's fields after the kind, with seconds where it has hours.
    totals: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0, 0, 0.0, 0, 0.0, 0, 0.0, 0.0])
    for job in jobs:
        seconds = job_seconds(job, speeds[job.algorithm, _env_of(job)[0]])
        frames = 0 if job.kind == "adapt" and job.mode == "in_context" else job.budget
        left = job.name not in done
        measured = job.name in ran
        # A job resuming from its snapshot has the rest of its budget left.
        progress = store.snapshot(job).recorded_progress() if left and store is not None else None
        left_seconds = seconds * left * (1.0 - (progress or 0.0))
        row = (1, frames, seconds, int(left), left_seconds, int(measured), ran.get(job.name, 0.0), seconds * measured)
        totals[job.algorithm, job.kind] = [a + b for a, b in zip(totals[job.algorithm, job.kind], row, strict=True)]
    order = {kind: index for index, kind in enumerate(JOB_KINDS)}
    keys = sorted(totals, key=lambda key: (key[0], order[key[1]]))
    return [
        KindEstimate(a, k, int(n), int(f), h / 3600, int(nl), hl / 3600, int(nm), hm / 3600, he / 3600)
        for (a, k), (n, f, h, nl, hl, nm, hm, he) in ((key, totals[key]) for key in keys)
    ]


def measured_left_hours(estimates: Sequence[KindEstimate]) -> tuple[float, float] | None:
    """
    What is left, at the ratio of measured to estimated core-hours of the jobs that already ran: a calibration of
    seconds on a shared machine misses what its load does to hours of jobs running side by side, and the jobs that
    ran measured it.

    :param estimates: ``estimate_study``'s rows
    :return: the core-hours left at the measured ratio of the nearest jobs (the same algorithm and kind, else the same
        algorithm, else every job that ran) and the ratio of every job that ran; ``None`` where none ran
    """
    measured = [row for row in estimates if row.n_measured and row.estimated_measured_hours > 0]
    if not measured:
        return None

    def ratio(rows: Sequence[KindEstimate]) -> float | None:
        rows = [row for row in rows if row in measured]
        if not rows:
            return None
        return sum(row.measured_hours for row in rows) / sum(row.estimated_measured_hours for row in rows)

    overall = ratio(measured)
    assert overall is not None
    left = 0.0
    for row in estimates:
        same_algorithm = [other for other in estimates if other.algorithm == row.algorithm]
        nearest = next(r for r in (ratio([row]), ratio(same_algorithm), overall) if r is not None)
        left += row.left_hours * nearest
    return left, overall


def estimate_table(estimates: Sequence[KindEstimate], n_workers: int) -> str:
    """
    :param estimates: ``estimate_study``'s rows
    :param n_workers: the cores that run jobs at once, for the wall-clock line
    :return: the estimates as a text table, with totals and the wall-clock time on ``n_workers`` cores of what is
        left to run; where jobs are done, how many are left and their core-hours; where jobs already ran, how many
        and their measured core-hours against the estimate of the same jobs
    """
    started = any(row.n_left != row.n_jobs for row in estimates)
    measured = any(row.n_measured for row in estimates)
    header = f"{'algorithm':10} {'kind':10} {'jobs':>5} {'frames':>10} {'core-hours':>10}"
    header += f" {'left':>5} {'left-hours':>10}" if started else ""
    lines = [header + (f" {'ran':>5} {'measured':>9} {'estimated':>9} {'ratio':>6}" if measured else "")]
    for row in estimates:
        line = f"{row.algorithm:10} {row.kind:10} {row.n_jobs:5d} {row.frames:10.2e} {row.core_hours:10.2f}"
        if started:
            line += f" {row.n_left:5d} {row.left_hours:10.2f}"
        if measured and row.n_measured:
            ratio = row.measured_hours / row.estimated_measured_hours if row.estimated_measured_hours else math.nan
            line += f" {row.n_measured:5d} {row.measured_hours:9.3g} {row.estimated_measured_hours:9.3g} {ratio:6.2f}"
        lines.append(line)
    total = sum(row.core_hours for row in estimates)
    left = sum(row.left_hours for row in estimates)
    line = f"{'total':10} {'':10} {sum(r.n_jobs for r in estimates):5d} {'':10} {total:10.2f}"
    lines.append(line + (f" {sum(r.n_left for r in estimates):5d} {left:10.2f}" if started else ""))
    lines.append(
        f"About {left / n_workers:.1f} h on {n_workers} cores{' for what is left' if started else ''} if the jobs "
        "spread evenly (adaptations wait for their meta-training: the critical path is the longest meta-training plus "
        "its longest adaptation)."
    )
    forecast = measured_left_hours(estimates) if started else None
    if forecast is not None and left > 0:
        hours, overall = forecast
        n_ran = sum(row.n_measured for row in estimates)
        lines.append(
            "At the measured / estimated ratio of the jobs that ran (each algorithm and kind at its own where some of "
            f"its jobs ran, else its algorithm's, else {overall:.2f}, that of all {n_ran}), what is left would take "
            f"about {hours:.2f} core-hours: {hours / n_workers:.1f} h on {n_workers} cores."
        )
    if started:
        lines.append(
            "left: jobs of the study folder with no result yet, and their estimated core-hours (a job resuming from "
            "its snapshot counted for the share of its budget it has left)."
        )
    if measured:
        lines.append(
            "ran: jobs of the study folder that recorded their CPU time (over every attempt of a resumed one); "
            "measured: their core-hours (CPU time); estimated: this estimate of the same jobs; ratio: measured / "
            "estimated."
        )
    return "\n".join(lines)
