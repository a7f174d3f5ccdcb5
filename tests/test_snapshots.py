"""Resumable training: a training killed at any point and resumed from its snapshot ends as an uninterrupted one."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

import sb3_meta
from sb3_meta.adaptation.callbacks import AdaptationCallback
from sb3_meta.common import CheckFinite
from sb3_meta.common.presets import algorithm_class
from sb3_meta.common.snapshots import SnapshotError, TrainingSnapshot
from sb3_meta.consistency.study.backends import run_study
from sb3_meta.consistency.study.run import execute_job, run_job
from sb3_meta.consistency.study.spec import StudySpec
from sb3_meta.consistency.study.store import ResultStore
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.envs.navigation import PointNavVecEnv
from tests.helpers import NAV, assert_same, nav_env, small_model, small_spec, tensors

REPO = Path(__file__).resolve().parents[1]


class Killed(Exception):
    """Stands for a kill: raised from inside an env step, wherever training or evaluation is."""


@contextlib.contextmanager
def on_env_steps(hook: Callable[[int], None]) -> Iterator[dict[str, int]]:
    """
    Count the vectorised env steps of the block (training and evaluation alike) and call ``hook(step)`` before each.
    Patched on the classes, so that nothing of it enters a snapshot.
    """
    counter = {"steps": 0}
    originals = {cls: cls.step_wait for cls in (DummyVecEnv, PointNavVecEnv)}

    def patched(cls):
        def step_wait(self):
            counter["steps"] += 1
            hook(counter["steps"])
            return originals[cls](self)

        return step_wait

    with contextlib.ExitStack() as stack:
        for cls in originals:
            stack.enter_context(mock.patch.object(cls, "step_wait", patched(cls)))
        yield counter


def killed_after(steps: int | None) -> contextlib.AbstractContextManager[dict[str, int]]:
    """``on_env_steps`` that raises ``Killed`` at step ``steps`` (``None``: count only)."""

    def hook(step: int) -> None:
        if steps is not None and step >= steps:
            raise Killed

    return on_env_steps(hook)


def weights(model) -> dict[str, np.ndarray]:
    """Every parameter of every component (``tensors``), as arrays."""
    return {name: value.cpu().numpy() for name, value in tensors(model).items()}


def training(algorithm: str):
    """A small meta-training and its evaluation callback, built the same way at every call."""
    model = small_model(algorithm, nav_env(algorithm, n_envs=4, split="left"), seed=3)
    eval_env = nav_env(algorithm, n_envs=2, seed=103, split="left")
    adapter = AdaptationCallback(eval_env, eval_freq=400, n_eval_trials=2, meta_test=True, eval_seed=103)
    return model, [adapter, CheckFinite()]


class RolloutStarts(BaseCallback):
    """Records the frames at each rollout's (MAML: meta-iteration's) start, where snapshots are written."""

    def __init__(self) -> None:
        super().__init__()
        self.frames: list[int] = []

    def _on_rollout_start(self) -> None:
        self.frames.append(self.num_timesteps)

    def _on_step(self) -> bool:
        return True


@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_a_killed_training_resumes_bit_identically(tmp_path, algorithm):
    budget = 2000
    model, callbacks = training(algorithm)
    starts = RolloutStarts()
    with killed_after(None) as counter:
        model.learn(budget, callback=[*callbacks, starts])
    plain = (weights(model), callbacks[0].curve, model.num_timesteps)
    update_frames = max(np.diff([*starts.frames, model.num_timesteps]))

    # Snapshots change nothing.
    model, callbacks = training(algorithm)
    TrainingSnapshot(tmp_path / "whole.pkl", every_seconds=0).learn(model, budget, callbacks)
    assert_same(weights(model), plain[0])
    assert callbacks[0].curve == plain[1]

    # Killed twice, resumed twice: the snapshot is restored into a model and callbacks built as the first were.
    snapshot = TrainingSnapshot(tmp_path / "killed.pkl", every_seconds=0)
    lost = []
    for fraction in (0.45, 0.25):  # the second kill counts from where the first run resumed
        model, callbacks = training(algorithm)
        with pytest.raises(Killed), killed_after(int(counter["steps"] * fraction)):
            snapshot.learn(model, budget, callbacks)
        assert snapshot.exists()
        # The frames this kill lost: those stepped since the snapshot it resumes from.
        restored, restored_callbacks = training(algorithm)
        assert snapshot.restore(restored, restored_callbacks)
        lost.append(model.num_timesteps - restored.num_timesteps)
    # Snapshotting at every rollout (MAML: meta-iteration), a kill loses at most one update's frames.
    assert min(lost) >= 0 and 0 < max(lost) <= update_frames, (lost, update_frames)
    model, callbacks = training(algorithm)
    assert snapshot.learn(model, budget, callbacks), "the training did not resume"
    assert model.num_timesteps == plain[2]
    assert_same(weights(model), plain[0])
    assert callbacks[0].curve == plain[1]


def test_a_snapshot_of_another_training_is_refused(tmp_path):
    model, callbacks = training("rl2")
    snapshot = TrainingSnapshot(tmp_path / "rl2.pkl", every_seconds=0)
    with pytest.raises(Killed), killed_after(450):
        snapshot.learn(model, 2000, callbacks)
    assert snapshot.exists()
    other, other_callbacks = training("maml")
    message = r"rl2.pkl is a snapshot of RL2, AdaptationCallback, CheckFinite, not of MAML"
    with pytest.raises(SnapshotError, match=message):
        snapshot.learn(other, 2000, other_callbacks)


def test_an_unreadable_or_older_snapshot_is_reported_and_the_training_starts_over(tmp_path):
    path = tmp_path / "snapshot.pkl"
    path.write_bytes(b"\x80\x05truncated")
    model, callbacks = training("rl2")
    with pytest.warns(UserWarning, match=r"snapshot.pkl: unreadable snapshot .*; the training starts over"):
        assert not TrainingSnapshot(path, every_seconds=0).learn(model, 800, callbacks)
    assert model.num_timesteps >= 800
    # A snapshot of another version of the package is not restored.
    snapshot = TrainingSnapshot(tmp_path / "older.pkl", every_seconds=0)
    model, callbacks = training("rl2")
    with pytest.raises(Killed), killed_after(450):
        snapshot.learn(model, 2000, callbacks)
    with mock.patch("sb3_meta.common.snapshots.__version__", "0.0.1"):
        model, callbacks = training("rl2")
        with pytest.warns(UserWarning, match=r"older.pkl: a snapshot of sb3-meta .*, not 0.0.1; the training"):
            assert not snapshot.restore(model, callbacks)
    with pytest.raises(ValueError, match="every_seconds must be a non-negative number of seconds, got -1"):
        TrainingSnapshot(path, every_seconds=-1)


def test_an_env_in_another_process_cannot_be_snapshotted(tmp_path):
    env = make_meta_vec_env(NAV, n_envs=1, seed=0, episodes_per_trial=2, vec_env_cls=SubprocVecEnv)
    model = small_model("rl2", env)
    try:
        with pytest.raises(SnapshotError, match=r"Cannot snapshot the training of RL2: .* not a SubprocVecEnv"):
            TrainingSnapshot(tmp_path / "snapshot.pkl", every_seconds=0).learn(model, 800)
    finally:
        env.close()
    assert not (tmp_path / "snapshot.pkl").exists(), "a failed snapshot left a file"
    assert not list(tmp_path.glob(".snapshot.pkl.*")), "a failed snapshot left its temporary file"


def test_a_mujoco_env_pickles_with_its_simulator_state():
    env = make_meta_vec_env("sb3_meta/HalfCheetahVel-v0", n_envs=2, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(150):
        env.step(rng.uniform(-1, 1, (2, 6)))
    copy = pickle.loads(pickle.dumps(env))
    # Across the end of the episodes (200 steps) and the resets after it.
    for _ in range(100):
        action = rng.uniform(-1, 1, (2, 6))
        left, right = env.step(action), copy.step(action)
        np.testing.assert_array_equal(left[0], right[0])
        np.testing.assert_array_equal(left[1], right[1])


# ---- Study jobs ----

#: Per algorithm: hyper-parameters that make every job kind of a study take seconds.
JOB_SETTINGS = {
    "rl2": {"n_envs": 2, "env_kwargs": {"episodes_per_trial": 2}, "n_steps": 200, "batch_size": 200},
    "varibad": {
        "n_envs": 2,
        "env_kwargs": {"episodes_per_trial": 2},
        "n_steps": 200,
        "batch_size": 200,
        "vae_precollect_frames": 400,
        "vae_batch_trials": 4,
        "vae_buffer_size": 20,
    },
    "maml": {"n_envs": 4, "meta_batch_size": 2, "fast_batch_size": 2},
}


def job_spec(algorithm: str, **changes) -> StudySpec:
    spec = {
        "train": {"env": NAV, "splits": ["right"]},
        "test": {"env": NAV, "splits": ["left"]},
        "algorithms": {algorithm: {"modes": ["gradient", "gradient_reset", "cmt"]}},
        "seeds": [0],
        "budgets": {"meta_train": 2000, "adaptation": 1200, "multi_task": 1000},
        "n_eval_trials": 2,
        "hyperparams": {algorithm: {NAV: JOB_SETTINGS[algorithm]}},
    }
    return StudySpec.from_dict(small_spec(**{**spec, **changes}))


def comparable(result: dict) -> dict:
    """A job's result without what depends on the clock."""
    result = json.loads(json.dumps(result))
    result.get("info", {}).pop("wall_time_s", None)
    return result


def in_dependency_order(spec: StudySpec) -> list:
    jobs = spec.jobs()
    return [job for job in jobs if job.parent is None] + [job for job in jobs if job.parent is not None]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["rl2", "varibad", "maml"])
def test_every_kind_of_job_resumes_bit_identically(tmp_path, algorithm):
    # Each job of a study (meta-training, expert, scratch, and the adaptations of every training mode), killed at 60%
    # of its env steps and run again, stores the result and checkpoint that an uninterrupted run stores.
    spec = job_spec(algorithm)
    plain, resumed = ResultStore(tmp_path / "plain"), ResultStore(tmp_path / "resumed")
    job_fn = functools.partial(run_job, snapshot_every=0)
    for job in in_dependency_order(spec):
        with killed_after(None) as counter:
            execute_job(job, plain.root, job_fn)
        with pytest.raises(Killed), killed_after(int(counter["steps"] * 0.6)):
            execute_job(job, resumed.root, job_fn)
        assert resumed.snapshot(job).exists(), f"{job.name} was killed before its first snapshot"
        execute_job(job, resumed.root, job_fn)
        assert comparable(resumed.load(job)) == comparable(plain.load(job)), job.name
        assert next(run for stored, run in resumed.runs() if stored == job)["resumed"]
        assert not resumed.work_folder(job).exists(), "the finished job left its work folder"
        if job.kind == "meta_train":
            cls = algorithm_class(algorithm)
            assert_same(weights(cls.load(resumed.checkpoint(job.name))), weights(cls.load(plain.checkpoint(job.name))))


def test_an_env_scored_on_its_last_episodes_pickles():
    # A training snapshot pickles its evaluation env: ScoredEpisodes (a VecEnvWrapper) must go on as the original.
    env = make_meta_vec_env(NAV, split="all", n_envs=2, seed=0, episodes_per_trial=2, scored_episodes=1)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.scored_episodes == 1 and copy.num_envs == 2
    assert np.array_equal(copy.reset(), env.reset())


@pytest.mark.slow
def test_a_job_scored_on_its_last_episodes_resumes_bit_identically(tmp_path):
    # Its evaluation env (ScoredEpisodes, a VecEnvWrapper) is part of the snapshot and must pickle.
    (job,) = job_spec("rl2", scored_episodes=1, kinds=["meta_train"]).jobs()
    assert job.settings["scored_episodes"] == 1
    plain, resumed = ResultStore(tmp_path / "plain"), ResultStore(tmp_path / "resumed")
    job_fn = functools.partial(run_job, snapshot_every=0)
    with killed_after(None) as counter:
        execute_job(job, plain.root, job_fn)
    with pytest.raises(Killed), killed_after(int(counter["steps"] * 0.6)):
        execute_job(job, resumed.root, job_fn)
    assert resumed.snapshot(job).exists()
    execute_job(job, resumed.root, job_fn)
    assert comparable(resumed.load(job)) == comparable(plain.load(job))


def test_a_resumed_job_records_the_cpu_time_of_every_attempt(tmp_path):
    store = ResultStore(tmp_path)
    (job,) = [job for job in job_spec("rl2").jobs() if job.kind == "meta_train"]
    job_fn = functools.partial(run_job, snapshot_every=0)
    with killed_after(None) as counter:
        execute_job(job, tmp_path / "plain", job_fn)
    with pytest.raises(Killed), killed_after(int(counter["steps"] * 0.6)):
        execute_job(job, tmp_path, job_fn)
    # The snapshot counts the CPU time of the attempt up to it, as the run record will.
    earlier = store.snapshot(job).recorded_cpu_seconds()
    assert earlier is not None and earlier > 0
    # And the share of its budget done, which a dry-run leaves out of what is left.
    progress = store.snapshot(job).recorded_progress()
    assert progress is not None and 0 < progress <= 0.6
    execute_job(job, tmp_path, job_fn)
    run = next(run for stored, run in store.runs() if stored == job)
    assert run["resumed"] and run["earlier_cpu_seconds"] == earlier and run["cpu_seconds"] > earlier
    plain = next(run for _, run in ResultStore(tmp_path / "plain").runs())
    assert "earlier_cpu_seconds" not in plain and "resumed" not in plain


def _study_results(root: Path) -> dict[str, dict]:
    return {path.name: comparable(json.loads(path.read_text())["result"]) for path in root.glob("results/*/*.json")}


def snapshot_written(out: Path, since: float, process: subprocess.Popen, timeout: float = 300) -> bool:
    """Wait until a job of the study in ``out`` writes a snapshot after ``since``; ``False`` if ``process`` ends."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and process.poll() is None:
        if any(path.stat().st_mtime >= since for path in out.glob("running/*/snapshot.pkl")):
            return True
        time.sleep(0.05)
    assert process.poll() is not None, f"no snapshot within {timeout} s"
    return False


@pytest.mark.slow
def test_a_study_killed_ten_times_ends_as_an_uninterrupted_one(tmp_path):
    spec_path = tmp_path / "spec.yml"
    spec = small_spec(
        train={"env": NAV, "splits": ["right"]},
        test={"env": NAV, "splits": ["left"]},
        algorithms={"rl2": {"modes": ["gradient", "cmt"]}, "maml": {"modes": ["gradient"]}},
        seeds=[0],
        budgets={"meta_train": 4000, "adaptation": 2000, "multi_task": 1600},
        n_eval_trials=2,
        hyperparams={algorithm: {NAV: JOB_SETTINGS[algorithm]} for algorithm in ("rl2", "maml")},
    )
    spec_path.write_text(yaml.safe_dump(spec))
    run_study(StudySpec.from_yaml(spec_path), tmp_path / "plain", n_workers=1, progress_bar=False, snapshot_every=None)
    out = tmp_path / "killed"
    script = (
        "from sb3_meta.consistency.study.backends import run_study\n"
        "from sb3_meta.consistency.study.spec import StudySpec\n"
        "if __name__ == '__main__':\n"
        f"    run_study(StudySpec.from_yaml({str(spec_path)!r}), {str(out)!r}, n_workers=1, progress_bar=False,"
        " snapshot_every=0)\n"
    )
    rng = random.Random(0)
    kills = 0
    while kills < 10:
        started = time.time()
        process = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, start_new_session=True)
        # Killed at a random moment inside a training: up to 2 s after this attempt's first snapshot, whatever the
        # machine's speed (a kill at a fixed delay can fall before any training on a loaded machine).
        if not snapshot_written(out, started, process):
            break  # the study has finished
        time.sleep(rng.uniform(0.0, 2.0))
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
        kills += 1
    assert kills == 10, f"the study finished after {kills} kills"
    run_study(StudySpec.from_yaml(spec_path), out, n_workers=1, progress_bar=False, snapshot_every=0)
    assert _study_results(out) == _study_results(tmp_path / "plain")
    assert any(run.get("resumed") for _, run in ResultStore(out).runs()), "no kill fell inside a training"
    assert not (out / "running").exists() or not list((out / "running").iterdir())


def kills_its_worker_once(job, store: ResultStore, progress_bar: bool) -> dict:
    """``run_job`` whose first attempt at each meta-training kills its own worker once its first snapshot exists."""
    marker = store.root / f"{job.name}.killed"
    if job.kind != "meta_train" or marker.exists():
        return run_job(job, store, progress_bar, snapshot_every=0)
    marker.touch()

    def hook(step: int) -> None:
        if step >= 12 and store.snapshot(job).exists():
            os.kill(os.getpid(), signal.SIGKILL)

    with on_env_steps(hook):
        return run_job(job, store, progress_bar, snapshot_every=0)


@pytest.mark.slow
def test_a_job_whose_ray_worker_dies_resumes_on_another(tmp_path, local_ray):
    spec = StudySpec.from_dict(
        small_spec(
            train={"env": NAV, "splits": ["right"]},
            test={"env": NAV, "splits": ["left"]},
            algorithms={"rl2": {"modes": ["gradient"]}},
            seeds=[0],
            budgets={"meta_train": 2000, "adaptation": 800, "multi_task": 800},
            n_eval_trials=2,
            hyperparams={"rl2": {NAV: JOB_SETTINGS["rl2"]}},
        )
    )
    run_study(spec, tmp_path / "plain", n_workers=1, progress_bar=False, snapshot_every=None)
    store = run_study(spec, tmp_path / "ray", backend="ray", job_fn=kills_its_worker_once, progress_bar=False)
    (meta_train,) = [job for job in spec.jobs() if job.kind == "meta_train"]
    assert (tmp_path / "ray" / f"{meta_train.name}.killed").exists(), "the worker was not killed"
    assert next(run for job, run in store.runs() if job == meta_train).get("resumed"), "the retry did not resume"
    assert _study_results(tmp_path / "ray") == _study_results(tmp_path / "plain")
    shutil.rmtree(tmp_path / "ray", ignore_errors=True)


class _Planted:
    """Unpickled, it would make a file: what a crafted snapshot could run."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def test_reading_a_snapshot_header_runs_nothing(tmp_path):
    # A dry-run reads the header of every snapshot in a study folder: a header that names a function is refused unrun.
    snapshot = TrainingSnapshot(tmp_path / "snapshot.pkl")
    snapshot.path.write_bytes(pickle.dumps((sb3_meta.__version__, 3.0, 20, 80)))
    assert snapshot.recorded_progress() == 0.25 and snapshot.recorded_cpu_seconds() == 3.0
    planted = tmp_path / "planted"
    snapshot.path.write_bytes(pickle.dumps((sb3_meta.__version__, _Planted(planted), 20, 80)))
    assert snapshot.recorded_progress() is None and snapshot.recorded_cpu_seconds() is None
    assert not planted.exists()
