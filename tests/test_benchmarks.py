"""Every benchmark script still runs: each at a tiny budget, in a subprocess, as a user would call it."""

from __future__ import annotations

import csv
import importlib
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from sb3_meta.consistency.study import StudySpec, run_study
from tests.helpers import NAV, ZOO

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

#: Per script, the arguments of a run that takes seconds (its numbers mean nothing); ``{out}`` is a scratch folder,
#: ``{repo}`` the repository.
TINY_RUNS = {
    "speed/envs.py": ["--seconds", "0.1"],
    "speed/evaluation.py": ["--trials", "1", "--rounds", "1"],
    "speed/elbo.py": ["--repeats", "1", "--threads", "1"],
    "speed/maml.py": ["--rounds", "1"],
    "speed/recurrent.py": ["--rounds", "1", "--rows", "RL2 (GRU)"],
    "speed/varibad.py": ["--rounds", "1"],
    "experiments/reproduce.py": ["{repo}/results/reproduction/results"],
    "experiments/auto_mode.py": [
        "--algorithms",
        "rl2",
        "--meta-train",
        "2000",
        "--budget",
        "1200",
        "--evaluations",
        "1",
        "--eval-trials",
        "2",
        "--calibration-tasks",
        "2",
        "--max-trials",
        "1",
        "--alpha",
        "0.4",
        "--detect-tasks",
        "1",
    ],
    "experiments/auto_detection.py": [
        str(BENCHMARKS.parent / "results" / "navigation-reset"),
        "--algorithms",
        "rl2",
        "--calibration-tasks",
        "2",
        "--alpha",
        "0.4",
        "--max-pairs",
        "1",
    ],
    "speed/snapshots.py": ["--envs", "PointNav-v0", "--repeats", "1"],
    "speed/estimate.py": ["--frames", "2000", "--algorithms", "rl2", "--evaluations", "1", "--eval-trials", "2"],
    "experiments/conventions.py": [
        "{repo}/results/navigation",
        "--seeds",
        "0",
        "--experts",
        "{repo}/results/navigation",
    ],
    "experiments/metaworld_counts.py": [
        "{repo}/results/metaworld-ml1/checkpoints/varibad_MetaWorldML1_v0_reach_v3_train_s0-43ae906a22cc8e89.zip",
        "--splits",
        "test",
        "--num-evals",
        "1",
        "--adaptation-episodes",
        "1",
        "--evaluation-episodes",
        "1",
        "--meta-batch-size",
        "2",
        "--max-episode-steps",
        "20",
    ],
    "experiments/meta_training_curves.py": [
        "{repo}/results/metaworld-ml1-reach",
        "--output",
        "{out}/curves.png",
    ],
    "experiments/initialisation.py": ["--algorithms", "rl2", "--seeds", "0", "--eval-trials", "2"],
    "experiments/maml_step_size.py": ["--frames", "6000", "--step-sizes", "0.1", "0.05", "--points", "2"],
    "experiments/exploration.py": [
        "--out",
        "{out}",
        "--algorithms",
        "rl2",
        "--meta-frames",
        "rl2=2000",
        "--adapt-frames",
        "1200",
        "--tasks",
        "1",
        "--evaluations",
        "1",
        "--eval-trials",
        "2",
        "--warmup-frames",
        "600",
    ],
}


def test_every_script_has_a_tiny_run():
    # Speed benchmarks under speed/, experiments under experiments/, their shared helpers beside them.
    scripts = sorted(str(path.relative_to(BENCHMARKS)) for path in BENCHMARKS.glob("*/*.py"))
    assert sorted(TINY_RUNS) == scripts and [path.name for path in BENCHMARKS.glob("*.py")] == ["benchmark_utils.py"]


def test_markdown_table():
    sys.path.insert(1, str(BENCHMARKS))
    try:
        from benchmark_utils import markdown_table
    finally:
        sys.path.remove(str(BENCHMARKS))
    assert markdown_table(["a", "long name"], [(1, "x"), ("wide cell", 2.5)]).splitlines() == [
        "| a         | long name |",
        "|-----------|-----------|",
        "| 1         | x         |",
        "| wide cell | 2.5       |",
    ]
    with pytest.raises(ValueError, match="A row of 1 cells for 2 columns"):
        markdown_table(["a", "b"], [(1,)])


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(TINY_RUNS))
def test_benchmark_runs(script, tmp_path):
    arguments = [argument.format(out=tmp_path, repo=BENCHMARKS.parent) for argument in TINY_RUNS[script]]
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *arguments], capture_output=True, text=True, timeout=1800
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "|" in done.stdout or "---" in done.stdout, done.stdout[-2000:]  # it printed its table


def _experiment(name: str) -> ModuleType:
    """:return: the script ``benchmarks/experiments/NAME.py``, imported as a module"""
    sys.path.insert(1, str(BENCHMARKS / "experiments"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(BENCHMARKS / "experiments"))


def test_a_study_rescored_against_its_own_experts_is_its_report():
    # The conventions benchmark recomputes scores and rates from the results; against the study's own experts it
    # must give the report's values, pair by pair.
    conventions = _experiment("conventions")
    folder = BENCHMARKS.parent / "results" / "navigation"
    with open(folder / "report" / "pairs.csv") as file:
        rows = [row for row in csv.DictReader(file) if row["method"] != "MAML-frozen"]
    again = conventions.rescored(folder, rows, conventions.expert_curves(folder))
    assert len(again) == len(rows) == 5 * 16  # five methods, 4 x 4 pairs
    for row, new in zip(rows, again, strict=True):
        for key in ("score", "rate", "init_return", "baseline_return", "never_above_init", "fast_without_gain"):
            assert row[key] == new[key] or math.isclose(float(row[key]), float(new[key]), rel_tol=1e-9), (key, row)


def test_the_conventions_say_how_many_adaptations_the_report_has_not_seen():
    conventions = _experiment("conventions")
    folder = BENCHMARKS.parent / "results" / "navigation"
    with open(folder / "report" / "pairs.csv") as file:
        rows = list(csv.DictReader(file))
    assert conventions.missing_from_report(folder, rows) == 0
    # A report written before two of the jobs had run: RL²'s in-context and gradient adaptation of one pair.
    older = [row for row in rows if (row["algorithm"], row["train_split"], row["test_split"]) != ("rl2", "up", "left")]
    assert conventions.missing_from_report(folder, older) == 2


def test_a_reproduction_is_a_study_read_back(tmp_path):
    # A study of meta-trainings (kinds: [meta_train]) run as every study, then the reproduction's table of it: the
    # untrained and trained returns from its curve, the oracle computed once and kept in the folder.
    reproduce = _experiment("reproduce")
    spec = StudySpec.from_dict(
        {
            "name": "reproduction-tiny",
            "train": {"env": NAV, "splits": ["left"]},
            "kinds": ["meta_train"],
            "algorithms": ["rl2"],
            "seeds": [0],
            "budgets": {"meta_train": 256, "adaptation": 1, "multi_task": 1},
            "n_evaluations": 2,
            "n_eval_trials": 2,
            "zoo_config": str(ZOO),
        }
    )
    assert [job.kind for job in spec.jobs()] == ["meta_train"]
    run_study(spec, tmp_path, backend="serial", progress_bar=False)
    (row,) = reproduce.study_rows(tmp_path, expert_frames=1, expert_tasks=1)
    assert row["reference"]["name"] == "oracle" and row["reference"]["return"] > -20  # the goal in a few steps
    # At frame 0 and at the end (one rollout of the preset outlasts the budget); 3 episodes per trial
    assert len(row["episodes"]) == len(row["curve_frames"]) == 2 and len(row["episodes"][0]) == 3
    assert reproduce.untrained(row) == row["episodes"][0] and reproduce.final(row) == row["episodes"][-1]
    assert (tmp_path / "references").is_dir()
    table = reproduce.markdown_table_of([row])
    assert "| rl2 " in table and "PointNav-v0" in table
