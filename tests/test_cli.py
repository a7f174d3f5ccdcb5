"""Smoke tests of the sb3-meta command."""

from __future__ import annotations

import json

import pytest
import yaml

from sb3_meta.cli import main
from sb3_meta.consistency.backends import LocalBackend, run_study
from sb3_meta.consistency.study import StudySpec
from tests.test_study import REPO, fake_job, small_spec


@pytest.mark.parametrize("command", ["train", "adapt", "study", "report", "enjoy"])
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert f"usage: sb3-meta {command}" in capsys.readouterr().out


def test_report_command(tmp_path, capsys):
    spec = StudySpec.from_dict(small_spec(algorithms={"maml": {"modes": ["gradient", "in_context"]}}, seeds=[0]))
    run_study(spec, tmp_path, backend=LocalBackend(1), job_fn=fake_job, progress_bar=False)
    assert main(["report", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| MAML |" in out and "MAML-frozen" not in out and (tmp_path / "report" / "index.html").exists()
    assert main(["report", str(tmp_path), "--all-rows"]) == 0
    assert "| MAML-frozen |" in capsys.readouterr().out


def test_study_command_bad_spec(tmp_path, capsys):
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(small_spec(algorithms=["pearl"])))
    assert main(["study", str(path)]) == 2
    assert "Unknown algorithm 'pearl'; accepted: rl2, varibad, maml" in capsys.readouterr().err


def test_train_adapt_enjoy(tmp_path, capsys):
    pytest.importorskip("sb3_meta.rl2")
    logs = tmp_path / "logs"
    arguments = [
        "train",
        "--algo",
        "rl2",
        "--env",
        "sb3_meta/PointNav-v0",
        "-conf",
        str(REPO / "zoo_configs/rl2.yml"),
        "--env-kwargs",
        "split:left",
        "-params",
        "n_envs:2",
        "n_steps:100",
        "batch_size:200",
        "episodes_per_trial:1",
        "-n",
        "400",
        "--eval-trials",
        "2",
        "-f",
        str(logs),
        "--verbose",
        "0",
    ]
    assert main(arguments) == 0
    run = logs / "rl2" / "sb3_meta-PointNav-v0_1"
    for name in ("best_model.zip", "evaluations.npz", "sb3_meta-PointNav-v0.zip", "sb3_meta-PointNav-v0/config.yml"):
        assert (run / name).exists(), name
    config = yaml.safe_load((run / "sb3_meta-PointNav-v0/config.yml").read_text())
    assert config["n_envs"] == 2 and config["n_timesteps"] == 400 and config["env_kwargs"]["split"] == "left"
    output = tmp_path / "adapt.json"

    def adapt(mode: str, budget: str) -> dict:
        command = ["adapt", str(run / "best_model.zip"), "--split", "right", "--mode", mode, "--budget", budget]
        assert main([*command, "--eval-trials", "2", "-o", str(output)]) == 0
        return json.loads(output.read_text())

    result = adapt("in_context", "1e3")
    assert result["mode"] == "in_context" and result["split"] == "right" and result["budget"] == 1000
    result = adapt("gradient", "200")
    assert result["mode"] == "gradient" and len(result["task"]) == 2 and result["curve"]["frames"][0] == 0
    assert main(["enjoy", str(run / "best_model.zip"), "--split", "right", "--n-trials", "2"]) == 0
    assert "episode 1 of the trial: return" in capsys.readouterr().out
