"""Study specs, the job graph, the result store, resuming a killed study, and the local and Ray backends."""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import gymnasium as gym
import pytest
import torch as th
import yaml

import sb3_meta
from sb3_meta.adaptation import adapt_ood
from sb3_meta.common import make_trial_env
from sb3_meta.common.files import locked_folder
from sb3_meta.common.presets import algorithm_class
from sb3_meta.consistency.report.write import write_report
from sb3_meta.consistency.study import ResultStore, StudySpec, references
from sb3_meta.consistency.study import run as study_run
from sb3_meta.consistency.study.backends import (
    LocalBackend,
    StudyError,
    check_ray_address,
    driver_lock,
    make_backend,
    run_study,
)
from sb3_meta.consistency.study.jobs import Condition
from sb3_meta.consistency.study.references import reference, still_return
from sb3_meta.consistency.study.run import StudyJobRunning, execute_job, run_job
from sb3_meta.envs import (
    META_ENVS,
    Arc,
    DiscreteChoice,
    GoalSet,
    Interval,
    PointNavVecEnv,
    make_meta_vec_env,
    unwrapped_meta_env,
)
from sb3_meta.registry import ADAPTATION_MODES, ALGORITHMS, ENVS
from tests.helpers import (
    NAV,
    REPORT_RESAMPLES,
    ZOO,
    curve_meta_train,
    dies_once,
    failing_meta_train,
    fake_job,
    read_csv,
    sleeps_on_left,
    small_spec,
)

REPO = Path(__file__).resolve().parents[1]


def test_job_counts():
    spec = StudySpec.from_dict(small_spec())
    kinds = Counter(job.kind for job in spec.jobs())
    # per seed: rl2 meta 2, expert 2 (1 task per test split), scratch 2, adapt 2x2x(2 single-task + 1 cmt) = 12;
    # maml meta 2, expert 2, no scratch (no cmt), adapt 2x2x1 = 4
    assert kinds == {"meta_train": 8, "expert": 8, "scratch": 4, "adapt": 32}
    assert len({job.name for job in spec.jobs()}) == 52
    spec = StudySpec.from_dict(small_spec(n_test_tasks=3))
    assert Counter(job.kind for job in spec.jobs())["expert"] == 24


def test_scratch_baseline_is_the_meta_training_on_its_split(tmp_path):
    # Equal budgets and a test split that is also a train split: meta-learning from scratch on it is its meta-training.
    spec = StudySpec.from_dict(
        small_spec(
            algorithms={"rl2": {"modes": ["cmt"]}},
            test={"env": "sb3_meta/PointNav-v0", "splits": ["right", "up"]},
            budgets={"meta_train": 1000, "adaptation": 500, "multi_task": 1000},
            seeds=[0],
        )
    )
    jobs = spec.jobs()
    assert [job.test.split for job in jobs if job.kind == "scratch"] == ["up"]  # "right" is a train split
    run_study(spec, tmp_path, n_workers=1, job_fn=curve_meta_train, progress_bar=False)
    report = write_report(tmp_path, learned_shift=False, resamples=REPORT_RESAMPLES, figures=False)
    rows = {row["test_split"]: row for row in read_csv(report / "pairs.csv") if row["train_split"] == "left"}
    meta_trained = {job.train.split: job for job in jobs if job.kind == "meta_train"}
    store = ResultStore(tmp_path)
    init = store.load(meta_trained["right"])["curve"]["returns"][0]
    assert float(rows["right"]["init_return"]) == init  # the baseline of left -> right is the meta-training on right
    assert set(rows) == {"right", "up"} and all(row["score"] != "nan" for row in rows.values())
    summary = (report / "summary.md").read_text()
    assert "The scratch baselines of RL²-CMT are the study's meta-trainings on the test splits" in summary


def test_restricted_spec_runs_part_of_the_same_jobs():
    spec = StudySpec.from_dict(small_spec())
    keys = {job.key for job in spec.jobs()}
    single = spec.restricted([1], "single-task")
    assert single.seeds == (1,) and {job.seed for job in single.jobs()} == {1}
    assert {job.kind for job in single.jobs()} == {"meta_train", "expert", "adapt"}
    assert {job.mode for job in single.jobs()} == {None, "in_context", "gradient"}
    assert {job.key for job in single.jobs()} <= keys  # the same results: a later full run computes only the rest
    multi = spec.restricted(setting="multi-task")
    assert [algorithm.name for algorithm in multi.algorithms] == ["rl2"]  # MAML has no cmt mode in this spec
    assert Counter(job.kind for job in multi.jobs()) == {"meta_train": 4, "scratch": 4, "adapt": 8}
    with pytest.raises(ValueError, match=r"Seeds \[7\] are not in study 'small': \[0, 1\]"):
        spec.restricted([7])
    with pytest.raises(ValueError, match="Unknown setting 'single'; accepted: single-task, multi-task"):
        spec.restricted(setting="single")


def test_a_run_of_some_kinds(tmp_path):
    spec = StudySpec.from_dict(small_spec())
    experts = spec.restricted(kinds=["expert"])
    assert {job.kind for job in experts.jobs()} == {"expert"}
    assert {job.key for job in experts.jobs()} == {job.key for job in spec.jobs() if job.kind == "expert"}
    store = run_study(experts, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    assert all(store.has(job) for job in experts.jobs())
    # Adaptations without their meta-training fail with the reason, at once; the meta-trainings then make them run.
    adaptations = spec.restricted(kinds=["adapt"])
    with pytest.raises(StudyError, match="has no result and is not part of this run"):
        run_study(adaptations, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    run_study(spec.restricted(kinds=["meta_train"]), tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    store = run_study(adaptations, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    assert all(store.has(job) for job in spec.jobs() if job.kind != "scratch")  # no run had the scratch kind
    with pytest.raises(ValueError, match="Unknown job kinds \\['experts'\\]; accepted: meta_train, expert"):
        spec.restricted(kinds=["experts"])


def test_the_parts_of_a_study_run_one_after_another_add_up_in_its_record(tmp_path):
    # The report counts the jobs study.json names: a run of one algorithm after another keeps the first one's, and a
    # run of another version of the spec, which shares none of its jobs, replaces them.
    spec = StudySpec.from_dict(small_spec())

    def run(part: StudySpec) -> dict:
        run_study(part, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
        return json.loads((tmp_path / "study.json").read_text())

    maml = run(spec.restricted([0], algorithms=["maml"]))
    assert maml["algorithms"] == {"maml": ["gradient"]} and maml["seeds"] == [0]
    both = run(spec.restricted([1], "single-task", algorithms=["rl2"]))
    assert both["algorithms"] == {"rl2": ["in_context", "gradient"], "maml": ["gradient"]}
    assert both["seeds"] == [0, 1] and set(both["budgets"]) == {"rl2", "maml"}
    parts = (
        spec.restricted([0], algorithms=["maml"]).jobs()
        + spec.restricted([1], "single-task", algorithms=["rl2"]).jobs()
    )
    assert both["jobs"] == [job.name for job in spec.jobs() if job in parts]  # the study's order
    experts = run(spec.restricted([1], kinds=["expert"]))
    seed_1_experts = {job.name for job in spec.jobs() if job.kind == "expert" and job.seed == 1}
    assert experts["jobs"] == [job.name for job in spec.jobs() if job.name in {*both["jobs"], *seed_1_experts}]
    assert "kinds" not in experts  # earlier parts ran every kind
    assert run(spec)["jobs"] == [job.name for job in spec.jobs()]
    other = StudySpec.from_dict(small_spec(budgets={"meta_train": 900, "adaptation": 400, "multi_task": 700}))
    replaced = run(other.restricted([0], algorithms=["maml"]))
    assert replaced["jobs"] == [job.name for job in other.restricted([0], algorithms=["maml"]).jobs()]


def test_paper_studies_load():
    counts = {}
    for path in sorted((REPO / "studies").glob("*.yml")):
        spec = StudySpec.from_yaml(path)
        counts[spec.name] = len(spec.jobs())
        assert len({job.name for job in spec.jobs()}) == counts[spec.name]
    assert {
        "navigation",
        "sparse-navigation",
        "cheetah-velocity",
        "cheetah-vel-to-dir",
        "cheetah-ant-dir",
        "navigation-quick",
    } <= set(counts)
    # 3 algorithms x 3 seeds x (4 meta + 4 expert + 16 x 3 adapt): the scratch baselines are the meta-trainings
    assert counts["navigation"] == 3 * 3 * (4 + 4 + 48)
    # 3 x 3 x (6 meta + 2 expert (one per direction) + 1 scratch + 6 x (2 directions x 2 single-task modes + 1 cmt))
    assert counts["cheetah-vel-to-dir"] == 3 * 3 * (6 + 2 + 1 + 6 * (2 * 2 + 1))


def test_cheetah_vel_to_dir_tests_multi_task_on_both_directions():
    # The paper's multi-task test runs in both directions; each single-task job runs in one direction.
    jobs = StudySpec.from_yaml(REPO / "studies" / "cheetah-vel-to-dir.yml").jobs()
    multi_task = [job for job in jobs if job.kind == "scratch" or job.mode == "cmt"]
    assert len(multi_task) == 3 * 3 * (1 + 6)
    assert all(job.test.split == "both" and job.task is None for job in multi_task)
    single_task = [job for job in jobs if job.kind == "expert" or job.mode in ("in_context", "gradient")]
    directions: dict[tuple, list] = {}
    for job in single_task:
        directions.setdefault((job.kind, job.algorithm, job.mode, job.train, job.seed), []).append(job.task)
    assert len(directions) == 3 * 3 * (1 + 6 * 2)
    assert all(sorted(tasks) == [[-1.0], [1.0]] for tasks in directions.values())


def test_cheetah_vel_to_dir_reuses_cheetah_velocity_meta_trainings():
    # The same train splits, budgets and presets: the velocity study's meta-training results and checkpoints, copied
    # into the other's folder, are that study's meta-trainings (the same keys, so the same file names).
    def meta_trainings(name: str) -> set[str]:
        jobs = StudySpec.from_yaml(REPO / "studies" / name).jobs()
        return {job.name for job in jobs if job.kind == "meta_train"}

    velocity = meta_trainings("cheetah-velocity.yml")
    assert len(velocity) == 3 * 3 * 6 and velocity == meta_trainings("cheetah-vel-to-dir.yml")


def test_test_tasks_fixed_and_distinct():
    spec = StudySpec.from_dict(small_spec(n_test_tasks=2))
    first = spec.test_tasks(spec.test[0])
    assert first == spec.test_tasks(spec.test[0]) and first[0] != first[1]
    directions = small_spec(train={"env": "sb3_meta/HalfCheetahDir-v0", "splits": ["forward"]}, n_test_tasks=2)
    with pytest.raises(ValueError, match="only 1 distinct"):
        StudySpec.from_dict(directions).jobs()


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"algorithms": ["ppo"]}, "Unknown algorithm 'ppo'; accepted: rl2, varibad, maml"),
        ({"algorithms": {"maml": {"modes": ["default"]}}}, "Unknown mode 'default' for 'maml'; accepted"),
        ({"train": {"env": "sb3_meta/Nope-v0", "splits": ["left"]}}, "Unknown meta-env id 'sb3_meta/Nope-v0'"),
        ({"train": {"env": "sb3_meta/PointNav-v0", "splits": ["west"]}}, "Unknown split 'west'"),
        ({"budgets": {"meta_train": -5, "adaptation": 1, "multi_task": 1}}, "meta_train budget of 'rl2'"),
        ({"budgets": {"meta_train": "lots", "adaptation": 1, "multi_task": 1}}, "must be a number, got 'lots'"),
        ({"budgets": {"meta_train": 10, "adaptation": 1}}, "No 'multi_task' budget for 'rl2'"),
        ({"budgets": {"meta_train": 1, "adaptation": 1, "multi_task": 1, "extra": 1}}, "Unknown budgets"),
        ({"seeds": [0, 0]}, "seeds must be distinct"),
        ({"n_evaluations": 0}, "n_evaluations must be a positive integer, got 0"),
        ({"colour": "red"}, "Unknown study spec keys \\['colour'\\]"),
        ({"name": "a b"}, "Study name 'a b'"),
        ({"budgets": {"meta_train": True, "adaptation": 1, "multi_task": 1}}, "must be a number, got True"),
        ({"seeds": [True]}, "seeds must be a count or a non-empty list of non-negative integers, got \\[True\\]"),
        ({"algorithms": {"rl2": {"modes": ["gradient", "gradient"]}}}, "modes of 'rl2' must be distinct"),
        ({"hyperparams": {"rl22": {NAV: {"n_steps": 8}}}}, "hyperparams for 'rl22', which the study does not run"),
        ({"hyperparams": {"rl2": {"sb3_meta/PointNav-v1": {}}}}, "hyperparams.rl2 for 'sb3_meta/PointNav-v1', which"),
        ({"hyperparams": {"rl2": {NAV: {"n_envs": 0}}}}, "'rl2' on sb3_meta/PointNav-v0: n_envs must be a positive"),
        ({"hyperparams": {"rl2": {NAV: {"n_step": 8}}}}, "Unknown RL2 hyper-parameter\\(s\\) n_step; accepted"),
        ({"hyperparams": {"rl2": {NAV: {"policy_kwargs": "dict(x=os.getcwd())"}}}}, "policy_kwargs"),
        ({"scored_episodes": 0}, "scored_episodes must be a positive integer or 'all', got 0"),
        ({"scored_episodes": "last"}, "scored_episodes must be a positive integer or 'all', got 'last'"),
    ],
)
def test_spec_errors(changes, message):
    with pytest.raises(ValueError, match=message):
        StudySpec.from_dict(small_spec(**changes))


def test_missing_zoo_entry(tmp_path):
    (tmp_path / "rl2.yml").write_text(yaml.safe_dump({"sb3_meta/AntDir-v1": {"policy": "MlpRL2Policy"}}))
    with pytest.raises(ValueError, match="No hyper-parameters for 'sb3_meta/PointNav-v0'"):
        StudySpec.from_dict(small_spec(algorithms=["rl2"], zoo_config=str(tmp_path)))


def test_navigation_scores_every_episode_unless_told():
    # The paper scores every episode of a trial: navigation's jobs carry no scored_episodes, so their keys stay.
    assert all("scored_episodes" not in job.settings for job in StudySpec.from_dict(small_spec()).jobs())
    spec = StudySpec.from_dict(small_spec(scored_episodes=1))
    assert {job.algorithm for job in spec.jobs() if job.settings.get("scored_episodes") == 1} == {"rl2"}


def test_keys_follow_settings():
    base = {job.name for job in StudySpec.from_dict(small_spec()).jobs()}
    changed = {
        job.name
        for job in StudySpec.from_dict(small_spec(hyperparams={"rl2": {"sb3_meta/PointNav-v0": {"n_envs": 3}}})).jobs()
    }
    # rl2's jobs get new keys (its results would be stale), maml's keep theirs
    assert {name for name in base - changed} == {name for name in base if name.startswith("rl2")}
    assert all(name.startswith("maml") for name in base & changed)


def _results(root: Path) -> dict[str, dict]:
    """Every stored job and result, without how long each took (``run``)."""
    records = {path.name: json.loads(path.read_text()) for path in sorted(root.glob("results/*/*.json"))}
    return {name: {key: record[key] for key in ("job", "result")} for name, record in records.items()}


def test_run_and_rerun(tmp_path):
    spec = StudySpec.from_dict(small_spec())
    with LocalBackend(2) as backend:
        store = run_study(spec, tmp_path, backend=backend, job_fn=fake_job, progress_bar=False)
        assert len(_results(tmp_path)) == len(spec.jobs())
        assert {job.name for job, _ in store.records()} == {job.name for job in spec.jobs()}
        calls = (tmp_path / "calls.log").read_text().split()
        assert sorted(calls) == sorted(job.name for job in spec.jobs())
        run_study(spec, tmp_path, backend=backend, job_fn=fake_job, progress_bar=False)
    assert (tmp_path / "calls.log").read_text().split() == calls, "a finished job ran again"
    assert not list(tmp_path.rglob(".*tmp*")), "temporary files were left behind"


def test_a_rerun_removes_the_work_left_by_a_finished_job(tmp_path):
    # A driver killed after a job stored its result and before it removed its work (its snapshot) leaves that work.
    spec = StudySpec.from_dict(small_spec(algorithms=["rl2"], seeds=[0]))
    store = run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    job = spec.jobs()[0]
    store.work_folder(job).mkdir(parents=True)
    (store.work_folder(job) / "snapshot.pkl").write_bytes(b"left over")
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    assert not (tmp_path / "running").exists()


def test_an_interrupted_job_resumes_first_then_the_meta_trainings_then_the_in_context_jobs(tmp_path):
    # A job whose work folder an interrupted run left (its snapshot) goes on before any other, so that it resumes where
    # the run stopped; then the meta-trainings, which the adaptations wait for.
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    jobs = spec.jobs()
    started = [job for job in jobs if job.parent is None and job.kind != "meta_train"][-1]
    store = ResultStore(tmp_path)
    store.work_folder(started).mkdir(parents=True)
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    calls = (tmp_path / "calls.log").read_text().split()
    meta_trainings = [job.name for job in jobs if job.kind == "meta_train"]
    assert calls[: 1 + len(meta_trainings)] == [started.name, *meta_trainings]
    assert sorted(calls) == sorted(job.name for job in jobs)
    # Once the meta-trainings are done, the in-context jobs (seconds each) go before every other job (minutes to hours)
    # that was ready before them: the driver picks each next job when a worker frees.
    in_context = [job.name for job in jobs if job.kind == "adapt" and job.mode == "in_context"]
    rest = 1 + len(meta_trainings)
    assert in_context and calls[rest : rest + len(in_context)] == in_context


def test_the_jobs_run_seed_by_seed(tmp_path):
    # A study of several seeds has its first seed's jobs done before a later seed's: within a seed the meta-trainings
    # first, then the in-context jobs, then the rest.
    spec = StudySpec.from_dict(small_spec(seeds=[0, 1, 2]))
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    jobs = {job.name: job for job in spec.jobs()}
    calls = [jobs[name] for name in (tmp_path / "calls.log").read_text().split()]
    assert sorted(job.name for job in calls) == sorted(jobs)
    assert [job.seed for job in calls] == sorted(job.seed for job in calls)
    for seed in (0, 1, 2):
        phases = [
            0 if job.kind == "meta_train" else 1 if job.mode == "in_context" else 2 for job in calls if job.seed == seed
        ]
        assert phases == sorted(phases) and set(phases) == {0, 1, 2}


def test_the_local_backend_keeps_one_job_per_worker_submitted(tmp_path):
    # More jobs submitted than workers would queue in the pool in the order they came, behind which an in-context
    # job readied later would wait for every one of them.
    class Counting(LocalBackend):
        def __init__(self, n_workers: int) -> None:
            super().__init__(n_workers)
            self.in_flight: set = set()
            self.most = 0

        def submit(self, *args):
            handle = super().submit(*args)
            self.in_flight.add(handle)
            self.most = max(self.most, len(self.in_flight))
            return handle

        def wait(self, handles):
            finished = super().wait(handles)
            self.in_flight.difference_update(finished)
            return finished

    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    with Counting(2) as backend:
        run_study(spec, tmp_path, backend=backend, job_fn=fake_job, progress_bar=False)
    assert backend.most == 2
    assert sorted((tmp_path / "calls.log").read_text().split()) == sorted(job.name for job in spec.jobs())


@pytest.mark.parametrize(
    ("backend", "options", "message"),
    [
        ("threads", {}, r"Unknown backend 'threads'; accepted: local, serial, ray"),
        ("local", {"address": "auto"}, r"address 'auto' is only for the ray backend"),
        ("serial", {"n_workers": 2}, r"the serial backend runs one job at a time, got n_workers=2"),
    ],
)
def test_bad_backend_options_are_refused(backend, options, message):
    with pytest.raises(ValueError, match=message):
        make_backend(backend, **options)


@pytest.mark.parametrize("backend", ["local", "serial"])
def test_failed_jobs_reported_and_retried(tmp_path, monkeypatch, backend):
    spec = StudySpec.from_dict(small_spec(algorithms=["rl2"], seeds=[0]))
    monkeypatch.setattr(th, "get_num_threads", lambda: 2)  # as if the user's process ran 2 threads
    threads = []
    monkeypatch.setattr(th, "set_num_threads", threads.append)
    with pytest.raises(StudyError, match=r"its meta-training .* failed") as error:
        run_study(spec, tmp_path, backend=backend, n_workers=1, job_fn=failing_meta_train, progress_bar=False)
    assert "RuntimeError: diverged" in str(error.value)
    failed = [job for job in spec.jobs() if job.kind == "adapt" and job.train.split == "left"]
    assert len(_results(tmp_path)) == len(spec.jobs()) - len(failed) - 1
    run_study(spec, tmp_path, backend=backend, n_workers=1, job_fn=fake_job, progress_bar=False)
    assert len(_results(tmp_path)) == len(spec.jobs())
    # A serial backend's jobs (each once, the failed meta-training twice) run in this process on one thread each,
    # and leave it its 2 threads after.
    assert threads == ([] if backend == "local" else [1, 2] * (len(spec.jobs()) + 1))


def test_resume_after_kill(tmp_path):
    spec_path = tmp_path / "spec.yml"
    spec_path.write_text(yaml.safe_dump(small_spec()))
    out = tmp_path / "out"
    script = (
        "from sb3_meta.consistency.study.backends import run_study\n"
        "from sb3_meta.consistency.study import StudySpec\n"
        "from tests.helpers import slow_fake_job\n"
        f"run_study(StudySpec.from_yaml({str(spec_path)!r}), {str(out)!r}, n_workers=2, job_fn=slow_fake_job,"
        " progress_bar=False)\n"
    )
    process = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, start_new_session=True)
    # A generous deadline: the loop ends at the 8th result, and a loaded machine can take minutes to start a pool.
    deadline = time.monotonic() + 300
    while len(list(out.glob("results/*/*.json"))) < 8 and time.monotonic() < deadline:
        time.sleep(0.1)
    # The driver and its workers die at once, mid-run.
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    before = _results(out)
    spec = StudySpec.from_yaml(spec_path)
    assert 8 <= len(before) < len(spec.jobs()), "the study was not killed mid-run"
    calls_before = (out / "calls.log").read_text().split()
    run_study(spec, out, backend="serial", job_fn=fake_job, progress_bar=False)
    after = _results(out)
    assert set(after) == {f"{job.name}.json" for job in spec.jobs()}
    assert all(after[name] == result for name, result in before.items()), "a stored result changed"
    rerun = (out / "calls.log").read_text().split()[len(calls_before) :]
    assert not {name.removesuffix(".json") for name in before} & set(rerun), "a finished job was computed twice"
    assert Counter(rerun).most_common(1)[0][1] == 1


def test_a_job_past_its_time_limit_fails_and_the_rest_go_on(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0], algorithms={"rl2": {"modes": ["gradient"]}}))
    start = time.monotonic()
    with pytest.raises(StudyError) as error:
        run_study(spec, tmp_path, n_workers=2, job_fn=sleeps_on_left, progress_bar=False, time_limit=1)
    assert time.monotonic() - start < 300
    (left,) = [job for job in spec.jobs() if job.kind == "meta_train" and job.train.split == "left"]
    assert f"{left.name}: JobTimeout: {left.name} ran past its time limit of 1 s" in str(error.value)
    # Every job but the hung one and the adaptations of its checkpoint has its result.
    blocked = {left.name} | {job.name for job in spec.jobs() if job.parent == left.name}
    assert {name.removesuffix(".json") for name in _results(tmp_path)} == {job.name for job in spec.jobs()} - blocked
    with pytest.raises(ValueError, match="A job time limit must be positive, got 0"):
        run_study(spec, tmp_path, job_fn=fake_job, time_limit=0)


def test_a_second_driver_on_one_folder_is_refused(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    with driver_lock(tmp_path):
        message = rf"Another driver is running the study in {tmp_path} \(pid {os.getpid()} on "
        with pytest.raises(StudyError, match=message):
            run_study(spec, tmp_path, n_workers=1, job_fn=fake_job, progress_bar=False)
    assert not (tmp_path / "results").exists()
    # Released, the lock file left behind blocks nothing (nor does a killed driver's: test_resume_after_kill).
    run_study(spec, tmp_path, n_workers=1, job_fn=fake_job, progress_bar=False)
    assert len(_results(tmp_path)) == len(spec.jobs())


def test_ray_backend_same_results(tmp_path, local_ray):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    # The reference results in this process: a fake job's result does not depend on where it runs.
    run_study(spec, tmp_path / "local", backend="serial", job_fn=fake_job, progress_bar=False)
    run_study(spec, tmp_path / "ray", backend="ray", job_fn=dies_once, progress_bar=False)
    local, on_ray = _results(tmp_path / "local"), _results(tmp_path / "ray")
    assert (tmp_path / "ray" / "died").exists(), "no worker died"
    # The job whose worker died was retried: the same result files as the local run.
    assert len(local) == len(spec.jobs()) and local == on_ray


def test_real_jobs_end_to_end(tmp_path, undrawn_figures):
    # The real job function on tiny budgets: checkpoints, baselines and adaptations, then the report's tables. One
    # train split and two test splits: an in-distribution pair and an OOD one; the multi-task budget is the
    # meta-training's, so the scratch baseline on the train split is the meta-training.
    spec = StudySpec.from_dict(
        small_spec(
            train={"env": "sb3_meta/PointNav-v0", "splits": ["right"]},
            test={"env": "sb3_meta/PointNav-v0", "splits": ["right", "left"]},
            algorithms={"rl2": {"modes": ["in_context", "gradient", "cmt"]}, "maml": {"modes": ["gradient"]}},
            seeds=[0],
            budgets={"meta_train": 400, "adaptation": 400, "multi_task": 400},
            n_eval_trials=2,
            hyperparams={
                "rl2": {
                    "sb3_meta/PointNav-v0": {
                        "n_envs": 2,
                        "env_kwargs": {"episodes_per_trial": 2},
                        "n_steps": 200,
                        "batch_size": 200,
                    }
                },
                "maml": {"sb3_meta/PointNav-v0": {"n_envs": 4, "meta_batch_size": 2, "fast_batch_size": 2}},
            },
        )
    )
    # One worker: the jobs cross a process boundary as on any backend, at the cost of one process start.
    store = run_study(spec, tmp_path, n_workers=1, progress_bar=False)
    records = list(store.records())
    assert len(records) == len(spec.jobs())
    assert not (tmp_path / "running").exists(), "the finished jobs left their work"
    assert all(
        (tmp_path / "checkpoints" / result["checkpoint"]).exists()
        for job, result in records
        if job.kind == "meta_train"
    )
    for job, result in records:
        if job.kind != "meta_train":
            assert result["curve"]["frames"][0] == 0 and result["algorithm"] in ("RL2", "MAML")
        # Single-task navigation jobs keep the agent's path on their goal (one list of positions per episode of a
        # trial: 2 episodes of 100 steps for RL², one episode for MAML), except MAML in context.
        if job.task is not None and not (job.algorithm == "maml" and job.mode == "in_context"):
            episodes = 2 if job.algorithm == "rl2" else 1
            assert [len(path) for path in result["paths"]] == [101] * episodes, job
        else:
            assert "paths" not in result
    report = write_report(tmp_path, resamples=REPORT_RESAMPLES)
    assert (report / "summary.csv").exists() and (report / "index.html").exists()
    assert (report / "trajectories" / "rl2.png").exists() and (report / "trajectories" / "maml.pdf").exists()


IN_CONTEXT_HYPERPARAMS = {
    "rl2": {"n_envs": 4, "env_kwargs": {"episodes_per_trial": 2}, "n_steps": 100, "batch_size": 200},
    # One env per meta-batch episode, more than an evaluation's trials: MAML refuses any other training env.
    "maml": {"n_envs": 4, "meta_batch_size": 2, "fast_batch_size": 2},
}


@pytest.mark.parametrize("algorithm", sorted(IN_CONTEXT_HYPERPARAMS))
def test_an_in_context_job_builds_only_the_envs_it_evaluates_on(tmp_path, monkeypatch, algorithm):
    # In context a model only evaluates: its job builds as many envs as an evaluation's trials, not the preset's
    # training envs, and scores what adapt_ood scores with the preset's envs.
    spec = StudySpec.from_dict(
        small_spec(
            train={"env": "sb3_meta/PointNav-v0", "splits": ["right"]},
            test={"env": "sb3_meta/PointNav-v0", "splits": ["left"]},
            algorithms={algorithm: {"modes": ["in_context"]}},
            seeds=[0],
            budgets={"meta_train": 400, "adaptation": 400, "multi_task": 400},
            n_evaluations=1,
            n_eval_trials=2,
            hyperparams={algorithm: {"sb3_meta/PointNav-v0": IN_CONTEXT_HYPERPARAMS[algorithm]}},
        )
    )
    jobs = {job.kind: job for job in spec.jobs() if job.kind in ("meta_train", "adapt")}
    execute_job(jobs["meta_train"], tmp_path)
    built = []
    make_env = study_run.make_env

    def counted(hyperparams, *args):
        built.append(hyperparams["n_envs"])
        return make_env(hyperparams, *args)

    monkeypatch.setattr(study_run, "make_env", counted)
    job = jobs["adapt"]
    execute_job(job, tmp_path)
    result = ResultStore(tmp_path).load(job)
    # The evaluation's two trials, then the path of env 0 (MAML's in-context path would need its inner step: none).
    assert built == ([2] if algorithm == "maml" else [2, 1])
    monkeypatch.undo()
    env = study_run.job_env(job, job.test, job.seed, task=job.task)
    assert env.num_envs == 4
    model = algorithm_class(algorithm).load(ResultStore(tmp_path).checkpoint(job.parent), env=env)
    expected = adapt_ood(model, env, "in_context", job.budget, n_eval_trials=2, seed=job.seed)
    assert result["curve"] == expected.curve.to_dict()


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_registered_algorithms(name):
    entry = ALGORITHMS[name]
    cls = algorithm_class(name)
    # The registry's modes are what adapt_ood accepts of the class; the class is the package's export.
    assert cls.adaptation_modes == entry.modes and set(entry.modes) <= set(ADAPTATION_MODES)
    assert getattr(sb3_meta, cls.__name__) is cls and cls.__name__ in sb3_meta.__all__
    assert (ZOO / entry.zoo_file).exists()
    assert set(entry.method_names) | entry.non_paper_modes <= set(entry.modes)


#: The task space of each task family's default split.
FAMILY_SPACES = {"navigation": Arc, "velocity": Interval, "direction": DiscreteChoice, "manipulation": GoalSet}


@pytest.mark.parametrize("env_id", sorted(ENVS))
def test_registered_envs(env_id):
    assert set(ENVS) == set(META_ENVS)
    entry = ENVS[env_id]
    assert isinstance(unwrapped_meta_env(gym.make(env_id)).task_space, FAMILY_SPACES[entry.task_family])
    assert isinstance(make_meta_vec_env(env_id), PointNavVecEnv) == entry.native_vec_env
    env = make_trial_env(env_id, n_envs=1)
    assert env.get_attr("episodes_per_trial", indices=[0])[0] == entry.episodes_per_trial


def test_unknown_env_id_has_no_default_trials():
    with pytest.raises(ValueError, match=r"Unknown meta-env id 'sb3_meta/Nowhere-v0'; accepted: sb3_meta/PointNav-v0"):
        make_trial_env("sb3_meta/Nowhere-v0")


def test_the_quick_study_is_the_single_task_finding_on_neighbouring_quarters():
    # The README's main job: RL² and VariBAD in context and with GA, MAML with its inner steps, on right and up.
    spec = StudySpec.from_yaml(REPO / "studies" / "navigation-quick.yml")
    assert [c.split for c in spec.train] == ["right", "up"] and spec.test == spec.train
    modes = {a.name: a.modes for a in spec.algorithms}
    assert modes == {"maml": ("gradient",), "rl2": ("in_context", "gradient"), "varibad": ("in_context", "gradient")}
    assert all((a.meta_train_budget, a.adaptation_budget) == (300_000, 200_000) for a in spec.algorithms)
    assert spec.seeds == (0,) and (spec.n_evaluations, spec.n_eval_trials) == (10, 10)
    # VariBAD with the subsampled ELBO (the reference's MuJoCo setting), for speed.
    varibad = next(a for a in spec.algorithms if a.name == "varibad")
    entry = varibad.hyperparams["sb3_meta/PointNav-v0"]
    assert (entry["elbo_terms"], entry["decode_steps"]) == (50, 50)
    kinds = Counter(job.kind for job in spec.jobs())
    assert kinds == {"meta_train": 6, "expert": 6, "adapt": 4 * (1 + 2 + 2)}


def _alive(pid: int) -> bool:
    """
    Whether any thread of a process runs. A zombie thread does not: a process whose main thread is a zombie while
    another still exits holds its files (and their locks) until that one is gone.
    """
    try:
        threads = os.listdir(f"/proc/{pid}/task")
    except (FileNotFoundError, ProcessLookupError):
        return False
    for thread in threads:
        try:
            if Path(f"/proc/{pid}/task/{thread}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X"):
                return True
        except (FileNotFoundError, ProcessLookupError):
            continue
    return False


@pytest.mark.parametrize("signum", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_workers_end_with_their_driver(tmp_path, signum):
    spec_path = tmp_path / "spec.yml"
    spec_path.write_text(yaml.safe_dump(small_spec(seeds=[0])))
    out = tmp_path / "out"
    out.mkdir()
    (out / "hold").touch()
    script = (
        "from sb3_meta.consistency.study.backends import run_study\n"
        "from sb3_meta.consistency.study.spec import StudySpec\n"
        "from tests.helpers import held_job\n"
        f"run_study(StudySpec.from_yaml({str(spec_path)!r}), {str(out)!r}, n_workers=2, job_fn=held_job,"
        " progress_bar=False)\n"
    )
    driver = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    deadline = time.monotonic() + 300
    while len(list(out.glob("pids/*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = [int(path.read_text()) for path in out.glob("pids/*")]
    assert len(workers) == 2 and all(map(_alive, workers)), "no two jobs running"
    # The driver alone is killed (its workers are not signalled): they must not outlive it.
    driver.send_signal(signum)
    assert driver.wait() == -signum
    deadline = time.monotonic() + 10
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(map(_alive, workers)), "a worker outlived its driver"
    # Rerun: every job once, the same results as an uninterrupted study.
    (out / "hold").unlink()
    shutil.rmtree(out / "pids")
    spec = StudySpec.from_yaml(spec_path)
    run_study(spec, out, backend="serial", job_fn=fake_job, progress_bar=False)
    run_study(spec, tmp_path / "plain", backend="serial", job_fn=fake_job, progress_bar=False)
    assert _results(out) == _results(tmp_path / "plain")


def test_a_running_job_is_run_by_one_process_only(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    job = spec.jobs()[0]
    store = ResultStore(tmp_path)
    with locked_folder(store.work_folder(job)):  # as a worker running the job holds it
        start = time.monotonic()
        with pytest.raises(StudyJobRunning, match=rf"{job.name} is running in another process .* after 0.3 s"):
            execute_job(job, tmp_path, fake_job, lock_wait=0.3)
        assert time.monotonic() - start >= 0.3
        assert not store.has(job)
    assert execute_job(job, tmp_path, fake_job) == job.name and store.has(job)


def test_a_job_waits_for_an_exiting_holder_of_its_work_folder(tmp_path):
    # As a killed driver's worker that is still exiting when the rerun reaches its job: the job runs once it lets go.
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    job = spec.jobs()[0]
    store = ResultStore(tmp_path)
    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with locked_folder(store.work_folder(job)):
            held.set()
            release.wait()

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait()
    threading.Timer(0.5, release.set).start()
    start = time.monotonic()
    assert execute_job(job, tmp_path, fake_job, lock_wait=30) == job.name and store.has(job)
    assert 0.5 <= time.monotonic() - start < 30
    holder.join()


def test_deleting_the_lock_file_lets_no_second_driver_in(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    with driver_lock(tmp_path):
        (tmp_path / ".study.lock").unlink()
        with pytest.raises(StudyError, match="Another driver is running the study"):
            run_study(spec, tmp_path, n_workers=1, job_fn=fake_job, progress_bar=False)


def test_a_snapshot_that_does_not_read_is_no_resume(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    (job,) = [job for job in spec.jobs() if job.kind == "expert"][:1]
    store = ResultStore(tmp_path)
    store.snapshot(job).path.parent.mkdir(parents=True)
    store.snapshot(job).path.write_bytes(b"not a snapshot")
    with pytest.warns(UserWarning, match="unreadable snapshot"):
        execute_job(job, tmp_path, functools.partial(run_job, snapshot_every=0))
    run = next(run for stored, run in store.runs() if stored == job)
    assert "resumed" not in run and "earlier_cpu_seconds" not in run


def test_a_ray_address_where_no_cluster_answers_fails_at_once():
    with socket.socket() as probe:  # a port that nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    with pytest.raises(ConnectionError, match=rf"No Ray cluster at 127.0.0.1:{port}: nothing answers"):
        check_ray_address(f"127.0.0.1:{port}")
    with pytest.raises(ConnectionError, match=rf"No Ray cluster at ray://127.0.0.1:{port}"):
        check_ray_address(f"ray://127.0.0.1:{port}")
    assert time.monotonic() - start < 15
    with pytest.raises(ValueError, match="Ray address 'headnode' is not HOST:PORT"):
        check_ray_address("headnode")
    check_ray_address("auto")  # left to Ray, which finds the cluster this machine runs


def test_a_job_leaves_nothing_in_the_temporary_folder(tmp_path, monkeypatch):
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # where SB3's logger makes its SB3-* folders
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    (job,) = [job for job in spec.jobs() if job.kind == "expert"][:1]
    execute_job(job, tmp_path / "study", run_job)
    assert ResultStore(tmp_path / "study").has(job)
    assert list(scratch.glob("SB3-*")) == []  # (torch's own caches may be there: they are shared, not the job's)


def test_references_are_computed_once_and_kept(tmp_path, monkeypatch):
    condition = Condition(NAV, "left")
    found = reference(tmp_path, condition, seed=0)
    assert found["name"] == "oracle" and -20 < found["return"] < 0
    assert still_return(NAV, "left", 4, seed=0) == pytest.approx(-100.0)  # one unit from the goal for 100 steps
    # The second call reads the folder's copy: nothing is computed again.
    monkeypatch.setattr(references, "oracle_return", lambda *args: pytest.fail("computed again"))
    assert reference(tmp_path, condition, seed=0) == found


def test_a_study_of_some_kinds_or_algorithms():
    spec = StudySpec.from_dict(small_spec(kinds=["meta_train"]))
    assert {job.kind for job in spec.jobs()} == {"meta_train"}
    with pytest.raises(ValueError, match="runs only jobs of kinds \\['meta_train'\\], not \\['expert'\\]"):
        spec.restricted(kinds=["expert"])
    with pytest.raises(ValueError, match="kinds must be a non-empty list of job kinds"):
        StudySpec.from_dict(small_spec(kinds="meta_train"))
    only_maml = StudySpec.from_dict(small_spec()).restricted(algorithms=["maml"])
    assert {job.algorithm for job in only_maml.jobs()} == {"maml"}
    assert {job.name for job in only_maml.jobs()} <= {job.name for job in StudySpec.from_dict(small_spec()).jobs()}
    with pytest.raises(ValueError, match="Algorithms \\['ppo'\\] are not in study 'small'"):
        StudySpec.from_dict(small_spec()).restricted(algorithms=["ppo"])
