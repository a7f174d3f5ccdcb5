"""Bad files get errors that name them: malformed YAML with its line and column, corrupted results and checkpoints; a
job's work folder is made beside workers that remove theirs."""

from __future__ import annotations

import os
import pathlib
import stat

import pytest

from sb3_meta import RL2
from sb3_meta.common.files import locked_folder, read_json, read_yaml, write_json_atomic
from sb3_meta.consistency.study import ResultStore, StudySpec
from sb3_meta.consistency.study.backends import run_study
from tests.helpers import fake_job, small_model, small_spec


def test_malformed_yaml_names_file_line_and_column(tmp_path):
    path = tmp_path / "spec.yml"
    path.write_text("name: quick\ntrain: {env: sb3_meta/PointNav-v0, splits: [left\nseeds: 1\n")
    with pytest.raises(ValueError, match=rf"^{path}:3:\d+: malformed YAML"):
        read_yaml(path)
    with pytest.raises(ValueError, match=rf"^{path}:3:\d+: malformed YAML"):
        StudySpec.from_yaml(path)


def test_a_bad_spec_value_names_the_file(tmp_path):
    path = tmp_path / "spec.yml"
    path.write_text("name: quick\nseeds: 1\n")
    with pytest.raises(ValueError, match=rf"^{path}: A study spec needs the key 'train'"):
        StudySpec.from_yaml(path)


def test_corrupted_json_names_file_line_and_column(tmp_path):
    path = tmp_path / "result.json"
    path.write_text('{"job": {"kind": "expert"}, "resu')
    with pytest.raises(ValueError, match=rf"^{path}:1:\d+: corrupted JSON"):
        read_json(path)


def test_an_atomic_json_write_leaves_one_file_with_the_permissions_of_the_umask(tmp_path):
    # As a plain open would: a study folder shared between users keeps its results readable by its group.
    old = os.umask(0o022)
    try:
        write_json_atomic(tmp_path / "result.json", {"value": 1})
        write_json_atomic(tmp_path / "result.json", {"value": 2})
    finally:
        os.umask(old)
    assert read_json(tmp_path / "result.json") == {"value": 2}
    assert [path.name for path in tmp_path.iterdir()] == ["result.json"]
    assert stat.S_IMODE((tmp_path / "result.json").stat().st_mode) == 0o644


def test_a_study_reruns_a_job_whose_result_is_corrupted(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    store = ResultStore(tmp_path)
    job = next(job for job in spec.jobs() if job.kind == "expert")
    store.path(job).write_text('{"job": ')  # as a disk that filled up mid-write on another tool
    with pytest.warns(UserWarning, match=str(store.path(job))):
        assert not store.has(job)
    (tmp_path / "calls.log").unlink()
    with pytest.warns(UserWarning, match="will run again"):
        run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    assert (tmp_path / "calls.log").read_text().split() == [job.name]
    assert store.has(job) and "curve" in store.load(job)


@pytest.mark.parametrize("damage", ["missing", "corrupted"])
def test_a_meta_training_whose_checkpoint_does_not_read_runs_again(tmp_path, damage):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    store = ResultStore(tmp_path)
    job = next(job for job in spec.jobs() if job.kind == "meta_train")
    checkpoint = store.checkpoint(job.name)
    if damage == "missing":
        checkpoint.unlink()
    else:
        checkpoint.write_bytes(checkpoint.read_bytes()[:-20])  # its central directory cut off
    (tmp_path / "calls.log").unlink()
    with pytest.warns(UserWarning, match=f"The checkpoint {checkpoint} of {job.name} is missing or unreadable"):
        run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    # Only the meta-training runs again (its adaptations kept their results); the study is whole once more.
    assert (tmp_path / "calls.log").read_text().split() == [job.name]
    assert store.meta_training_done(job.name)


def test_truncated_or_foreign_checkpoint_names_the_file(tmp_path):
    path = tmp_path / "model.zip"
    small_model("rl2").save(path)
    data = path.read_bytes()
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=rf"{truncated} is not a checkpoint"):
        RL2.load(truncated)
    text = tmp_path / "notes.zip"
    text.write_text("not a model")
    with pytest.raises(ValueError, match=rf"{text} is not a checkpoint"):
        RL2.load(text)
    with pytest.raises(FileNotFoundError, match="No checkpoint at"):
        RL2.load(tmp_path / "missing")
    assert RL2.load(tmp_path / "model").n_envs == 4  # SB3's ".zip" completion still works


def test_an_unknown_hyper_parameter_is_named_with_the_accepted_ones():
    from sb3_meta.common.presets import make_model
    from sb3_meta.envs import make_meta_vec_env

    env = make_meta_vec_env("sb3_meta/PointNav-v0", n_envs=4)
    with pytest.raises(ValueError, match=r"Unknown MAML hyper-parameter\(s\) fast_lrate; accepted: .*fast_lr, "):
        make_model("maml", {"policy": "MlpPolicy", "fast_lrate": 0.1}, env, seed=0)


@pytest.mark.parametrize("error", [FileNotFoundError, FileExistsError])
def test_a_job_folder_is_made_while_another_worker_removes_the_empty_running_folder(tmp_path, monkeypatch, error):
    # A worker that finishes removes `running/` once it is empty (`ResultStore.remove_work`). Here it does so just
    # after another worker made `running/` (FileNotFoundError when that worker then makes its job's folder in it), or
    # just before that worker's `is_dir` check of a `running/` it found existing (FileExistsError).
    running = tmp_path / "running"
    make_directory = os.mkdir
    raced = []

    def mkdir_beside_a_finishing_worker(path, *args, **kwargs):
        if pathlib.Path(path) == running and not raced:
            raced.append(path)
            if error is FileExistsError:  # it existed when made; it is gone when checked
                raise FileExistsError(17, "File exists", str(path))
            make_directory(path, *args, **kwargs)
            os.rmdir(path)
            return
        make_directory(path, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir_beside_a_finishing_worker)
    with locked_folder(running / "job"):
        assert (running / "job").is_dir()
    assert raced, "the race was not played"
