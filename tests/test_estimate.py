"""The cost of a study before it runs: job counts, frames and core-hours from measured speeds."""

from __future__ import annotations

import pickle
import shutil

import pytest

import sb3_meta
from sb3_meta.common.presets import make_env, make_model
from sb3_meta.consistency.study import ResultStore, StudySpec, estimate, execute_job
from sb3_meta.consistency.study.estimate import (
    KindEstimate,
    Speed,
    calibrate,
    estimate_study,
    estimate_table,
    job_seconds,
    measured_left_hours,
    update_frames,
)
from tests.helpers import fake_job, small_spec

NAV = "sb3_meta/PointNav-v0"


def test_estimate_from_given_speeds():
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    speeds = {("rl2", NAV): Speed(1000.0, 2.0), ("maml", NAV): Speed(500.0, 4.0)}
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds)}
    # rl2 per seed: 2 meta-trainings of 1000 frames with 5 evaluations of 2 s each: 2 * (1 + 10) s.
    assert rows["rl2", "meta_train"].n_jobs == 2 and rows["rl2", "meta_train"].frames == 2000
    assert rows["rl2", "meta_train"].core_hours == pytest.approx(2 * (1000 / 1000 + 5 * 2.0) / 3600)
    # 12 adaptations: 8 of 500 frames (gradient, cmt's budget is multi_task 800) and 4 in context, one evaluation.
    adapt = rows["rl2", "adapt"]
    assert adapt.n_jobs == 12 and adapt.frames == 4 * 500 + 4 * 800
    expected = 4 * (0.5 + 10) + 4 * (0.8 + 10) + 4 * 2.0
    assert adapt.core_hours == pytest.approx(expected / 3600)
    assert rows["maml", "expert"].core_hours == pytest.approx(2 * (500 / 500 + 5 * 4.0) / 3600)
    table = estimate_table(list(rows.values()), n_workers=2)
    assert table.splitlines()[0].split() == ["algorithm", "kind", "jobs", "frames", "core-hours"]
    # Every job pays its set-up (its envs and model) once.
    with_setup = {("rl2", NAV): Speed(1000.0, 2.0, 0.5), ("maml", NAV): Speed(500.0, 4.0, 0.5)}
    rows_with_setup = {(row.algorithm, row.kind): row for row in estimate_study(spec, with_setup)}
    assert rows_with_setup["rl2", "adapt"].core_hours == pytest.approx((expected + 12 * 0.5) / 3600)
    assert "on 2 cores" in table
    # Without a study folder every job is left to run, and the table has no column for it.
    assert all(row.n_left == row.n_jobs and row.left_hours == row.core_hours for row in rows.values())
    assert "left" not in table.splitlines()[0].split()


def test_update_frames():
    assert update_frames("maml", {"meta_batch_size": 10, "fast_batch_size": 10}, NAV) == 10 * 10 * 100 * 2
    assert update_frames("rl2", {"n_envs": 16, "n_steps": 600}, NAV) == 9600


def test_calibration_measures_this_machine(monkeypatch):
    hyperparams = {"policy": "MlpRL2Policy", "n_envs": 2, "n_steps": 100, "batch_size": 100}
    hyperparams["env_kwargs"] = {"episodes_per_trial": 2}
    made, alive, most = [], [], []

    def spy(*args, **kwargs):
        made.append(make_model(*args, **kwargs))
        return made[-1]

    def counted(*args, **kwargs):
        env = make_env(*args, **kwargs)
        close = env.close
        alive.append(env)

        def closing():
            alive.remove(env)
            close()

        env.close = closing
        most.append(len(alive))
        return env

    monkeypatch.setattr(estimate, "make_model", spy)
    monkeypatch.setattr(estimate, "make_env", counted)
    speed = calibrate("rl2", {**hyperparams, "policy_kwargs": "dict(hidden_size=16)"}, NAV, "left", 2, min_seconds=0.5)
    # Updates of 200 frames until half a second of CPU time has passed, after one untimed: more than the one least.
    assert made[0].num_timesteps > 3 * 200
    # One job's envs alive at a time: the calibration's training and evaluation envs, then a job's two to time its
    # set-up (MAML's ML10 preset makes 200 envs of about 24 MB each; three sets of them at once took about 15 GB).
    assert len(most) == 4 and max(most) == 2 and not alive
    # RL²'s evaluation is the same with or without a meta-test procedure: timed once, its one price for both.
    assert speed.seconds_per_gradient_evaluation == speed.seconds_per_evaluation
    assert speed.frames_per_second > 100 and 0 < speed.seconds_per_evaluation < 60 and 0 < speed.seconds_per_setup < 60


def test_calibration_times_past_the_warm_up(monkeypatch):
    # VariBAD's precollect rollouts skip every update: timed, they would make it look twice as fast.
    made = []

    def spy(*args, **kwargs):
        made.append(make_model(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(estimate, "make_model", spy)
    hyperparams = {"policy": "MlpVariBADPolicy", "n_envs": 2, "n_steps": 50, "batch_size": 100, "vae_batch_trials": 2}
    hyperparams |= {"vae_updates": 1, "vae_precollect_frames": 300, "env_kwargs": {"episodes_per_trial": 2}}
    speed = calibrate("varibad", hyperparams, NAV, "left", 2, min_seconds=0)
    model, setup_model = made  # the second one times a job's set-up, and trains nothing
    assert setup_model.num_timesteps == 0
    # Untimed: the 300 precollect frames and one update of 100 frames; timed: one update more.
    assert model.num_timesteps == 300 + 100 + 100 and speed.frames_per_second > 0
    assert len(model.vae_buffer) > 0 and model._n_updates > 0


def test_dry_run_puts_measured_runs_beside_the_estimate(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    speeds = {("rl2", NAV): Speed(1000.0, 2.0), ("maml", NAV): Speed(500.0, 4.0)}
    jobs = spec.jobs()
    meta_trainings = [job for job in jobs if job.kind == "meta_train" and job.algorithm == "rl2"]
    for job in meta_trainings:
        execute_job(job, tmp_path, job_fn=fake_job)
    # Every run records its wall-clock and CPU time and torch threads, apart from its result.
    store = ResultStore(tmp_path)
    runs = dict((job.name, run) for job, run in store.runs())
    assert set(runs) == {job.name for job in meta_trainings} and all(run["cores"] == 1 for run in runs.values())
    assert all(run["cpu_seconds"] >= 0 for run in runs.values())
    # The measure is the CPU time; a result that recorded its wall-clock time alone (an older version's) is left out.
    store.save(meta_trainings[0], store.load(meta_trainings[0]), {"seconds": 90.0, "cpu_seconds": 36.0, "cores": 1})
    store.save(meta_trainings[1], store.load(meta_trainings[1]), {"seconds": 18.0, "cpu_seconds": 36.0, "cores": 2})
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    # The jobs with a result are done: what is left is the rest, and the wall-clock line prices what is left.
    assert rows["rl2", "meta_train"].n_left == 0 and rows["rl2", "meta_train"].left_hours == 0
    assert rows["rl2", "adapt"].n_left == rows["rl2", "adapt"].n_jobs
    assert rows["rl2", "adapt"].left_hours == pytest.approx(rows["rl2", "adapt"].core_hours)
    # A job resuming from its snapshot has the rest of its budget left; a snapshot that records no budget (an older
    # header) counts it whole.
    resuming = next(job for job in jobs if job.algorithm == "rl2" and job.kind == "adapt" and job.mode == "gradient")
    header = store.snapshot(resuming).path
    header.parent.mkdir(parents=True)
    header.write_bytes(pickle.dumps((sb3_meta.__version__, 10.0, resuming.budget // 4, resuming.budget)))
    resumed_rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    share = job_seconds(resuming, speeds["rl2", NAV]) / 4 / 3600
    assert resumed_rows["rl2", "adapt"].n_left == rows["rl2", "adapt"].n_left
    assert resumed_rows["rl2", "adapt"].left_hours == pytest.approx(rows["rl2", "adapt"].left_hours - share)
    header.write_bytes(pickle.dumps((sb3_meta.__version__, 10.0)))
    resumed_rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    assert resumed_rows["rl2", "adapt"].left_hours == pytest.approx(rows["rl2", "adapt"].left_hours)
    shutil.rmtree(header.parent)
    left = sum(row.left_hours for row in rows.values())
    assert left < sum(row.core_hours for row in rows.values())
    measured = rows["rl2", "meta_train"]
    assert measured.n_measured == 2 and measured.measured_hours == pytest.approx(72.0 / 3600)
    expected = sum(job_seconds(job, speeds["rl2", NAV]) for job in meta_trainings)
    assert measured.estimated_measured_hours == pytest.approx(expected / 3600)
    assert rows["rl2", "adapt"].n_measured == 0
    table = estimate_table(list(rows.values()), n_workers=2)
    assert table.splitlines()[0].split()[-6:] == ["left", "left-hours", "ran", "measured", "estimated", "ratio"]
    assert f"About {left / 2:.1f} h on 2 cores for what is left" in table
    assert f"{72.0 / expected:6.2f}" in table
    # A resumed job recorded its last attempt only: it is no measure of the job.
    store.save(
        meta_trainings[1],
        store.load(meta_trainings[1]),
        {"seconds": 5.0, "cpu_seconds": 5.0, "cores": 1, "resumed": True},
    )
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    assert rows["rl2", "meta_train"].n_measured == 1
    # One that recorded the CPU time of its earlier attempts (in its cpu_seconds) is.
    run = {"seconds": 5.0, "cpu_seconds": 30.0, "cores": 1, "resumed": True, "earlier_cpu_seconds": 25.0}
    store.save(meta_trainings[1], store.load(meta_trainings[1]), run)
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    assert rows["rl2", "meta_train"].n_measured == 2
    assert rows["rl2", "meta_train"].measured_hours == pytest.approx(66.0 / 3600)
    store.save(meta_trainings[0], store.load(meta_trainings[0]), {"seconds": 90.0, "cores": 1})
    rows = {(row.algorithm, row.kind): row for row in estimate_study(spec, speeds, root=tmp_path)}
    assert rows["rl2", "meta_train"].n_measured == 1


def test_what_is_left_is_forecast_at_the_ratio_the_jobs_that_ran_measured():
    rows = [
        # algorithm, kind, jobs, frames, core-hours, left, left-hours, ran, measured, estimated
        KindEstimate("rl2", "meta_train", 4, 0, 2.0, 0, 0.0, 4, 3.0, 2.0),
        KindEstimate("rl2", "adapt", 8, 0, 4.0, 4, 2.0, 4, 1.8, 2.0),
        KindEstimate("varibad", "meta_train", 4, 0, 4.0, 2, 2.0, 2, 2.5, 2.0),
        KindEstimate("varibad", "adapt", 8, 0, 8.0, 8, 8.0),
        KindEstimate("maml", "adapt", 8, 0, 1.0, 8, 1.0),
    ]
    hours, overall = measured_left_hours(rows)
    assert overall == pytest.approx((3.0 + 1.8 + 2.5) / 6.0)
    # RL²'s adaptations at their own 0.9; VariBAD's at VariBAD's 1.25 (none of its adaptations ran); MAML's, with no
    # job that ran, at every job's.
    assert hours == pytest.approx(2.0 * 0.9 + 2.0 * 1.25 + 8.0 * 1.25 + 1.0 * overall)
    table = estimate_table(rows, n_workers=2)
    assert f"would take about {hours:.2f} core-hours: {hours / 2:.1f} h on 2 cores" in table
    # Nothing ran, nothing to forecast by.
    assert measured_left_hours([KindEstimate("rl2", "adapt", 8, 0, 4.0, 4, 2.0)]) is None
    assert "would take about" not in estimate_table([KindEstimate("rl2", "adapt", 8, 0, 4.0, 4, 2.0)], 2)


def test_gradient_adaptation_curves_are_priced_without_the_meta_test():
    # Gradient adaptation and the expert evaluate the policy as it is; meta-training and CMT evaluate with the
    # algorithm's meta-test procedure (MAML: an inner step on every task first), which the calibration times apart.
    hyperparams = {"policy": "MlpPolicy", "n_envs": 4, "meta_batch_size": 2, "fast_batch_size": 2}
    speed = calibrate("maml", {**hyperparams, "policy_kwargs": "dict(net_arch=[8])"}, NAV, "left", 4, min_seconds=0)
    assert 0 < speed.seconds_per_gradient_evaluation < speed.seconds_per_evaluation
    spec = StudySpec.from_dict(small_spec(seeds=[0], algorithms={"maml": {"modes": ["gradient", "cmt"]}}))
    jobs = {(job.algorithm, job.kind, job.mode): job for job in spec.jobs()}
    given = Speed(1000.0, 2.0, 0.0, seconds_per_gradient_evaluation=0.5)
    for key, evaluation in [
        (("maml", "expert", None), 0.5),
        (("maml", "adapt", "gradient"), 0.5),
        (("maml", "meta_train", None), 2.0),
        (("maml", "adapt", "cmt"), 2.0),
    ]:
        job = jobs[key]
        evaluations = job.settings["n_evaluations"] + 1  # the one at frame 0 too
        assert job_seconds(job, given) == pytest.approx(job.budget / 1000 + evaluations * evaluation), key


def test_an_in_context_job_is_timed_whole():
    # Its estimate is the study's job function run on one of the study's in-context jobs, with the calibrated model as
    # its checkpoint: loading it, the evaluation on the job's task and the navigation paths, not one evaluation alone.
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    job = next(job for job in spec.jobs() if job.algorithm == "rl2" and job.mode == "in_context")
    hyperparams = {"policy": "MlpRL2Policy", "n_envs": 2, "n_steps": 100, "batch_size": 100}
    hyperparams |= {"env_kwargs": {"episodes_per_trial": 2}, "policy_kwargs": "dict(hidden_size=16)"}
    speed = calibrate("rl2", hyperparams, NAV, "left", 2, min_seconds=0, in_context_job=job)
    assert speed.seconds_per_in_context_job is not None and speed.seconds_per_in_context_job > 0
    assert job_seconds(job, speed) == speed.seconds_per_in_context_job
    assert job_seconds(job, Speed(1000.0, 2.0, 0.5)) == 2.5  # without it: the set-up and one evaluation


def test_a_study_folder_keeps_its_calibrations(tmp_path, monkeypatch):
    # Asking a study folder again what is left measures nothing new: its calibrations are kept in the folder, per
    # inputs and machine; --recalibrate, or other hyper-parameters, measure again.
    measured = []

    def fake_calibrate(algorithm, *args, **kwargs):
        measured.append(algorithm)
        return Speed(1000.0 + len(measured), 2.0, 0.5, None, None)

    monkeypatch.setattr(estimate, "calibrate", fake_calibrate)
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    first = estimate_study(spec, root=tmp_path)
    assert sorted(measured) == ["maml", "rl2"] and (tmp_path / estimate.CALIBRATION_FILE).exists()
    assert estimate_study(spec, root=tmp_path) == first and len(measured) == 2
    assert estimate_study(spec, root=tmp_path, recalibrate=True) != first and len(measured) == 4
    other = StudySpec.from_dict(small_spec(seeds=[0], hyperparams={"rl2": {NAV: {"n_envs": 3}}}))
    estimate_study(other, root=tmp_path)
    assert measured[4:] == ["rl2"]  # MAML's inputs are unchanged
    # Without a folder nothing is kept.
    estimate_study(spec)
    assert len(measured) == 7
