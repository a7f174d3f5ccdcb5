"""The README's numbers are what this version prints: its main job's table, run again."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from sb3_meta.consistency import StudySpec, run_study, write_report

REPO = Path(__file__).resolve().parents[1]


def readme_scores() -> dict[str, str]:
    """:return: per method, the score the README's table of the main job shows (as printed, two decimals)"""
    text = (REPO / "README.md").read_text()
    section = text.split("## The main job's table", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| ([^|]+?) \| (-?\d+\.\d\d) \| (-?\d+\.\d\d) \|$", section, flags=re.MULTILINE)
    return {method: score for method, score, _ in rows}


def test_the_readme_table_has_the_paper_rows():
    assert list(readme_scores()) == ["MAML", "RL²-default", "RL²-GA", "VariBAD-default", "VariBAD-GA"]


@pytest.mark.slow
def test_the_quick_study_prints_the_readme_table(tmp_path):
    # Minutes on 2 cores: the whole main job, whose per-job results are deterministic for a seed (one torch thread).
    spec = StudySpec.from_yaml(REPO / "studies" / "navigation-quick.yml")
    run_study(spec, tmp_path, backend="local", progress_bar=False)
    with open(write_report(tmp_path) / "summary.csv") as file:
        printed = {
            row["method"]: f"{float(row['mean']):.2f}" for row in csv.DictReader(file) if row["metric"] == "score"
        }
    assert printed == readme_scores()
