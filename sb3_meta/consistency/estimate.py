"""
What a study will cost before it runs (``sb3-meta study SPEC --dry-run``): jobs, frames and core-hours from a short
calibration on this machine.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from sb3_meta.consistency.jobs import JOB_KINDS, Job
from sb3_meta.consistency.spec import StudySpec
from sb3_meta.consistency.zoo import make_env, make_model
from sb3_meta.envs import META_ENVS


@dataclass(frozen=True)
class Speed:
    """Measured speeds of one algorithm on one env id: training frames per second and seconds per evaluation."""

    frames_per_second: float
    seconds_per_evaluation: float


@dataclass(frozen=True)
class KindEstimate:
    """The jobs of one algorithm and kind: how many, their frames, and the core-hours they need."""

    algorithm: str
    kind: str
    n_jobs: int
    frames: int
    core_hours: float


def update_frames(algorithm: str, hyperparams: dict[str, Any], env_id: str) -> int:
    """:return: the frames of one update of an algorithm with these hyper-parameters (one rollout or meta-batch)"""
    if algorithm == "maml":
        episode = META_ENVS[env_id][1]
        episodes = hyperparams.get("meta_batch_size", 10) * hyperparams.get("fast_batch_size", 10)
        return episodes * episode * (hyperparams.get("num_inner_steps", 1) + 1)
    return hyperparams.get("n_envs", 1) * hyperparams.get("n_steps", 2048)


def calibrate(
    algorithm: str,
    hyperparams: dict[str, Any],
    env_id: str,
    split: str,
    n_eval_trials: int,
    pad_to: str | None = None,
) -> Speed:
    """
    Time two updates of an algorithm on an env and one evaluation (one torch thread).

    :param algorithm: the algorithm's name
    :param hyperparams: its rl-zoo entry for ``env_id``, as the study uses it
    :param env_id: the env id
    :param split: a split of the env to train and evaluate on
    :param n_eval_trials: trials (tasks for MAML's meta-test) of an evaluation
    :param pad_to: the study's padding
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        env = make_env(hyperparams, env_id, split, seed=0, pad_to=pad_to)
        eval_env = make_env(hyperparams, env_id, split, seed=1, pad_to=pad_to)
        model = make_model(algorithm, hyperparams, env, seed=0)
        frames = 2 * update_frames(algorithm, hyperparams, env_id)
        start = time.perf_counter()
        model.learn(frames)
        train_seconds = time.perf_counter() - start
        start = time.perf_counter()
        model.evaluate_return(eval_env, n_eval_trials, meta_test=True, seed=0)
        eval_seconds = time.perf_counter() - start
        env.close()
        eval_env.close()
    finally:
        torch.set_num_threads(threads)
    return Speed(model.num_timesteps / train_seconds, eval_seconds)


def _env_of(job: Job) -> tuple[str, str]:
    condition = job.train if job.kind == "meta_train" else job.test
    assert condition is not None
    return condition.env_id, condition.split


def estimate_study(
    spec: StudySpec, speeds: dict[tuple[str, str], Speed] | None = None, progress: bool = False
) -> list[KindEstimate]:
    """
    The cost of a study, per algorithm and job kind.

    :param spec: the study
    :param speeds: speeds per (algorithm, env id) (``None``: ``calibrate`` each, on the first split of the env)
    :param progress: print each calibration as it runs
    """
    jobs = spec.jobs()
    if speeds is None:
        speeds = {}
        for job in jobs:
            env_id, split = _env_of(job)
            if (job.algorithm, env_id) not in speeds:
                if progress:
                    print(f"Calibrating {job.algorithm} on {env_id}...", flush=True)
                hyperparams = dict(job.settings["hyperparams"])
                speeds[job.algorithm, env_id] = calibrate(
                    job.algorithm, hyperparams, env_id, split, job.settings["n_eval_trials"], job.settings["pad_to"]
                )
    totals: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0, 0, 0.0])
    for job in jobs:
        speed = speeds[job.algorithm, _env_of(job)[0]]
        evaluations = job.settings["n_evaluations"] + 1
        seconds = job.budget / speed.frames_per_second + evaluations * speed.seconds_per_evaluation
        if job.kind == "adapt" and job.mode == "in_context":
            seconds = speed.seconds_per_evaluation  # one evaluation, no training
        total = totals[job.algorithm, job.kind]
        total[0] += 1
        total[1] += 0 if job.kind == "adapt" and job.mode == "in_context" else job.budget
        total[2] += seconds
    order = {kind: index for index, kind in enumerate(JOB_KINDS)}
    keys = sorted(totals, key=lambda key: (key[0], order[key[1]]))
    return [KindEstimate(a, k, int(totals[a, k][0]), int(totals[a, k][1]), totals[a, k][2] / 3600) for a, k in keys]


def estimate_table(estimates: Sequence[KindEstimate], n_workers: int) -> str:
    """
    :param estimates: ``estimate_study``'s rows
    :param n_workers: the cores that run jobs at once, for the wall-clock line
    :return: the estimates as a text table, with totals and the wall-clock time on ``n_workers`` cores
    """
    lines = [f"{'algorithm':10} {'kind':10} {'jobs':>5} {'frames':>10} {'core-hours':>10}"]
    for row in estimates:
        lines.append(f"{row.algorithm:10} {row.kind:10} {row.n_jobs:5d} {row.frames:10.2e} {row.core_hours:10.2f}")
    total = sum(row.core_hours for row in estimates)
    lines.append(f"{'total':10} {'':10} {sum(r.n_jobs for r in estimates):5d} {'':10} {total:10.2f}")
    lines.append(
        f"About {total / n_workers:.1f} h on {n_workers} cores if the jobs spread evenly (adaptations wait for their "
        "meta-training: the critical path is the longest meta-training plus its longest adaptation)."
    )
    return "\n".join(lines)
