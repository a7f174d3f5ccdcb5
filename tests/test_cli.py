"""Smoke tests of the sb3-meta command."""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import pytest
import yaml

from sb3_meta import cli
from sb3_meta.cli import SCRIPT_HELP, main
from sb3_meta.common.presets import ZOO_CONFIG_DIR
from sb3_meta.consistency.study import StudySpec, estimate
from sb3_meta.consistency.study.backends import run_study
from sb3_meta.rl_zoo import SCRIPTS, with_default_config
from tests.helpers import NAV, TINY, ZOO, failing_meta_train, fake_job, small_spec

#: rl-zoo's train arguments of a MAML run on NAV from its zoo file, of one meta-iteration on 4 envs.
TRAIN_MAML = ["--algo", "maml", "--env", NAV, "-conf", str(ZOO / "maml.yml"), "-params", *TINY["maml"], "-n", "800"]


@pytest.mark.parametrize("command", ["train", "adapt", "study", "report", "enjoy"])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert f"usage: sb3-meta {command}" in capsys.readouterr().out


def test_the_command_loads_rl_zoo_for_its_scripts_only():
    # Studies and reports need nothing of rl-zoo, whose hub code imports requests: the command loads it when used.
    code = "import sys, sb3_meta.cli; assert 'rl_zoo3' not in sys.modules, 'rl_zoo3 imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
    assert set(SCRIPT_HELP) == set(SCRIPTS)
    argv = ["--algo", "varibad", "--env", NAV]
    assert with_default_config(argv) == [*argv, "-conf", str(ZOO_CONFIG_DIR / "varibad.yml")]
    assert with_default_config([*argv, "-conf", "mine.yml"]) == [*argv, "-conf", "mine.yml"]
    assert with_default_config(["--algo", "ppo"]) == ["--algo", "ppo"]  # rl-zoo's own algorithms: its own files


def test_report_command(tmp_path, capsys, undrawn_figures):
    spec = StudySpec.from_dict(small_spec(algorithms={"maml": {"modes": ["gradient", "in_context"]}}, seeds=[0]))
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    assert main(["report", str(tmp_path), "--resamples", "200"]) == 0
    out = capsys.readouterr().out
    assert "| MAML |" in out and "MAML-frozen" not in out and (tmp_path / "report" / "index.html").exists()
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "all"), "--all-rows", "--no-figures"]) == 0
    assert "| MAML-frozen |" in capsys.readouterr().out
    assert (tmp_path / "all" / "summary.csv").exists() and not (tmp_path / "all" / "heatmaps").exists()


def test_report_command_can_leave_out_the_learned_shift(tmp_path, monkeypatch):
    calls = []

    def recorded(*args, **kwargs):
        calls.append(kwargs["learned_shift"])
        (tmp_path / "overview.md").write_text("")
        return tmp_path

    monkeypatch.setattr("sb3_meta.cli.write_report", recorded)
    monkeypatch.setattr("sb3_meta.cli.run_study", lambda *args, **kwargs: None)
    spec = tmp_path / "spec.yml"
    spec.write_text(yaml.safe_dump(small_spec()))
    assert main(["report", str(tmp_path)]) == 0
    assert main(["report", str(tmp_path), "--no-learned-shift"]) == 0
    # A study's report at the end of its run, as the report command's.
    assert main(["study", str(spec), "-o", str(tmp_path), "--no-learned-shift"]) == 0
    assert main(["study", str(spec), "-o", str(tmp_path)]) == 0
    assert calls == [True, False, False, True]


def test_study_command_bad_spec(tmp_path, capsys):
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(small_spec(algorithms=["pearl"])))
    assert main(["study", str(path)]) == 2
    assert "Unknown algorithm 'pearl'; accepted: rl2, varibad, maml" in capsys.readouterr().err


def test_train_adapt(tmp_path, monkeypatch, capsys):
    # sb3-meta train is rl-zoo's, with the packaged presets when no -conf is given (from any folder); adapt reads the
    # run back from rl-zoo's logs (config.yml, args.yml).
    monkeypatch.chdir(tmp_path)
    logs = tmp_path / "logs"
    options = [
        "--env-kwargs",
        "split:'left'",
        "episodes_per_trial:1",
        "-params",
        *TINY["rl2"],
        "-n",
        "400",
        "--eval-freq",
        "400",
    ]
    assert main(["train", "--algo", "rl2", "--env", NAV, *options, "-f", str(logs)]) == 0
    run = logs / "rl2" / "sb3_meta-PointNav-v0_1"
    assert (run / "best_model.zip").exists() and (run / "sb3_meta-PointNav-v0.zip").exists()
    output = tmp_path / "adapt.json"

    def adapt(mode: str, budget: str) -> dict:
        command = ["adapt", str(run / "best_model.zip"), "--split", "right", "--mode", mode, "--budget", budget]
        assert main([*command, "--eval-trials", "2", "-o", str(output)]) == 0
        return json.loads(output.read_text())

    result = adapt("in_context", "1e3")
    assert result["mode"] == "in_context" and result["split"] == "right" and result["budget"] == 1000
    result = adapt("gradient", "200")
    assert result["mode"] == "gradient" and len(result["task"]) == 2 and result["curve"]["frames"][0] == 0


def test_adapt_a_checkpoint_outside_any_logs_folder(tmp_path, capsys):
    from tests.test_adaptation import small_model

    path = tmp_path / "anywhere" / "model.zip"
    small_model("rl2").save(path)  # meta-trained on "left", trials of 2 episodes: recorded in the checkpoint
    output = tmp_path / "adapt.json"
    command = ["adapt", str(path), "--split", "right", "--mode", "gradient", "--budget", "400", "--eval-trials", "2"]
    assert main([*command, "-o", str(output)]) == 0
    result = json.loads(output.read_text())
    assert result["algorithm"] == "RL2" and result["split"] == "right" and len(result["task"]) == 2
    assert "Test task drawn from split 'right'" in capsys.readouterr().out


def test_study_dry_run_prints_the_cost_and_runs_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(estimate, "CALIBRATION_SECONDS", 0.0)  # one update: the table, not its precision, is tested
    spec = small_spec(seeds=[0], algorithms={"maml": {"modes": ["gradient"]}})
    spec["hyperparams"] = {"maml": {NAV: {"n_envs": 4, "meta_batch_size": 2, "fast_batch_size": 2}}}
    path = tmp_path / "spec.yml"
    path.write_text(yaml.safe_dump(spec))
    assert main(["study", str(path), "--dry-run", "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "Calibrating maml on sb3_meta/PointNav-v0" in out and "core-hours" in out
    assert [line.split()[:3] for line in out.splitlines() if line.startswith("maml")] == [
        ["maml", "meta_train", "2"],
        ["maml", "expert", "2"],
        ["maml", "adapt", "4"],
    ]
    # It runs no job; the folder keeps the calibrations alone, which the study's next dry-run reads back.
    assert [path.name for path in (tmp_path / "out").iterdir()] == [estimate.CALIBRATION_FILE]
    assert main(["study", str(path), "--dry-run", "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "Calibrating" not in out and "Calibration of maml on sb3_meta/PointNav-v0 from" in out


#: Inputs that are errors, and what the one line on stderr must say. Paths are relative to the test's folder.
INPUT_ERRORS = {
    "missing argument": (["adapt", "model.zip"], "the following arguments are required: --split, --mode, --budget"),
    "unknown command": (["fly"], "argument command: invalid choice: 'fly'"),
    "unknown argument": (["report", "runs", "--bogus"], "sb3-meta report: error: unrecognized arguments: --bogus"),
    "unknown algorithm": (
        ["train", "--algo", "pearl"],
        "sb3-meta train: error: argument --algo: invalid choice: 'pearl'",
    ),
    "unknown env id": (
        ["train", "--algo", "rl2", "--env", "sb3_meta/Nowhere-v0", "-conf", str(ZOO / "rl2.yml")],
        "sb3_meta/Nowhere-v0 not found in gym registry",
    ),
    "env without an entry": (
        ["train", "--algo", "rl2", "--env", "CartPole-v1", "-conf", str(ZOO / "rl2.yml")],
        "Hyperparameters not found for rl2-CartPole-v1",
    ),
    "unknown split": (
        ["train", *TRAIN_MAML, "--env-kwargs", "split:'nowhere'"],
        "Unknown split 'nowhere' for PointNavEnv; accepted: 'right', 'up', 'left', 'bottom', 'all'",
    ),
    "unquoted string": (["train", *TRAIN_MAML, "--env-kwargs", "split:left"], "name 'left' is not defined (rl-zoo"),
    "unknown hyper-parameter": (
        ["train", *TRAIN_MAML, "-params", "n_envs:1", "meta_batch_size:1", "fast_batch_size:1", "fast_l:0.1"],
        "got an unexpected keyword argument 'fast_l'",
    ),
    "malformed YAML": (["train", "--algo", "rl2", "--env", NAV, "-conf", "bad.yml"], 'in "bad.yml", line 1'),
    "missing config": (["train", "--algo", "rl2", "--env", NAV, "-conf", "nowhere.yml"], "No such file or directory"),
    "missing model": (
        ["adapt", "nowhere.zip", "--split", "right", "--mode", "in_context", "--budget", "10"],
        "No model file nowhere.zip",
    ),
    "not a checkpoint": (
        ["adapt", "model.zip", "--split", "right", "--mode", "in_context", "--budget", "10"],
        "model.zip is not a checkpoint: not a zip archive",
    ),
    "missing logs": (["enjoy", "--algo", "rl2", "--env", NAV, "-f", "logs"], "logs/rl2 folder was not found"),
    "missing spec": (["study", "nowhere.yml"], "nowhere.yml"),
    "infinite budget": (
        ["adapt", "model.zip", "--split", "right", "--mode", "gradient", "--budget", "inf"],
        "argument --budget: expected a positive whole number of frames, got 'inf'",
    ),
    "no evaluation trials": (
        ["adapt", "model.zip", "--split", "right", "--mode", "gradient", "--budget", "10", "--eval-trials", "0"],
        "argument --eval-trials: expected a positive integer, got '0'",
    ),
    "no envs": (
        ["adapt", "model.zip", "--split", "right", "--mode", "gradient", "--budget", "10", "--n-envs", "0"],
        "argument --n-envs: expected a positive integer, got '0'",
    ),
    "negative snapshot period": (
        ["study", "spec.yml", "--snapshot-every", "-5"],
        "argument --snapshot-every: expected a number of seconds, 0 or more, got '-5'",
    ),
    "no workers": (["study", "spec.yml", "--workers", "0"], "argument --workers: expected a positive integer, got '0'"),
    "no time limit": (
        ["study", "spec.yml", "--job-time-limit", "0"],
        "argument --job-time-limit: expected a positive number of seconds, got '0'",
    ),
}


@pytest.mark.parametrize(("argv", "message"), INPUT_ERRORS.values(), ids=INPUT_ERRORS)
def test_input_errors_exit_2_with_one_line(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bad.yml").write_text("sb3_meta/PointNav-v0: [n_envs: 1\n")
    (tmp_path / "model.zip").write_bytes(b"")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err, err


def test_verbose_prints_the_traceback(tmp_path, capsys):
    assert main(["--verbose", "train", "--algo", "rl2", "--env", NAV, "-conf", str(tmp_path / "nowhere.yml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and err.strip().splitlines()[-1].startswith("sb3-meta: error: [Errno 2]")


def test_adaptation_inputs_are_checked_before_any_work(tmp_path, capsys):
    from tests.test_adaptation import small_model

    path = tmp_path / "model.zip"
    small_model("rl2").save(path)  # meta-trained on "left"
    command = ["adapt", str(path), "--split", "right", "--mode", "gradient", "--budget", "1e9"]
    # A budget of 1e9 frames: an error found after the adaptation would take hours, not a moment.
    assert main([*command, "-o", str(tmp_path)]) == 2
    assert f"-o {tmp_path} is a folder; give the result file's path" in capsys.readouterr().err
    for task in ("[5.0, 5.0]", "[-1.0, 0.0]", "[1.0]", "fast"):  # off the circle, on the left quarter, malformed
        assert main([*command, "--task", task]) == 2, task
        err = capsys.readouterr().err
        assert "is not a task of split 'right' of sb3_meta/PointNav-v0 (Arc(" in err and err.count("\n") == 1, err


def test_a_study_whose_jobs_fail_lists_them_without_a_traceback(tmp_path, capsys, monkeypatch):
    # The meta-training on "left" fails: the study ends with the list of its failed jobs, exit status 1.
    monkeypatch.setattr(cli, "run_study", functools.partial(run_study, job_fn=failing_meta_train))
    spec = tmp_path / "spec.yml"
    spec.write_text(yaml.safe_dump(small_spec(seeds=[0], algorithms={"rl2": {"modes": ["gradient"]}})))
    argv = ["study", str(spec), "-o", str(tmp_path / "out"), "--backend", "serial", "--no-progress"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("sb3-meta: error: 3 of 8 jobs failed (rerun the study to retry them):")
    assert "RuntimeError: diverged" in err and "Traceback" not in err
