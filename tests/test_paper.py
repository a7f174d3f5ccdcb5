"""The paper's published values beside a study's own: its domains, scores and budgets."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_meta.consistency.report.paper import PAPER_SCORES, budget_comparison, frames_text, paper_domain, paper_score
from sb3_meta.consistency.report.write import write_report
from sb3_meta.consistency.study import StudySpec
from sb3_meta.consistency.study.backends import run_study
from tests.helpers import REPORT_RESAMPLES, fake_job, read_csv, small_spec

STUDIES = Path(__file__).resolve().parents[1] / "studies"


@pytest.mark.parametrize(
    ("study", "domain"),
    [
        ("navigation.yml", "navigation"),
        ("navigation-quick.yml", "navigation"),
        ("sparse-navigation.yml", "sparse-navigation"),
        ("cheetah-velocity.yml", "cheetah-vel"),
        ("cheetah-vel-to-dir.yml", "cheetah-vel-to-dir"),
        ("cheetah-ant-dir.yml", "cheetah-ant-dir"),
    ],
)
def test_every_study_of_the_repository_is_its_papers_domain(study, domain):
    spec = StudySpec.from_yaml(STUDIES / study)
    assert paper_domain([c.env_id for c in spec.train], [c.env_id for c in spec.test]) == domain


def test_other_grids_are_no_paper_domain():
    assert paper_domain(["sb3_meta/PointNav-v0"], ["sb3_meta/SparsePointNav-v0"]) is None
    assert paper_domain(["sb3_meta/AntDir-v1"], ["sb3_meta/AntDir-v1"]) is None


def test_scores_are_the_papers_tables():
    # Table 1's bold entries and Table 2's, as printed.
    assert paper_score("navigation", "VariBAD-GA") == 0.91 and paper_score("sparse-navigation", "RL²-GA") == 0.42
    assert paper_score("cheetah-vel-to-dir", "VariBAD-CMT") == 1.06 and paper_score("cheetah-ant-dir", "MAML") == 0.91
    assert paper_score("navigation", "MAML-frozen") is None and paper_score(None, "MAML") is None
    assert all(len(scores) == 8 for scores in PAPER_SCORES.values())


def test_budget_comparison():
    lines = budget_comparison("navigation", {"maml": {"meta_train": 1e6, "adaptation": 2e6, "multi_task": 1e7}}, 1)
    assert lines[1] == "- maml: meta_train 1e6 (10% of 1e7), adaptation 2e6 (100% of 2e6), multi_task 1e7 (100% of 1e7)"
    assert lines[2] == "- seeds: 1 (the paper: 3)"


def test_the_summary_prints_the_papers_score_beside_each_row(tmp_path):
    spec = StudySpec.from_dict(small_spec(seeds=[0]))
    run_study(spec, tmp_path, backend="serial", job_fn=fake_job, progress_bar=False)
    report = write_report(tmp_path, resamples=REPORT_RESAMPLES, figures=False)
    markdown = (report / "summary.md").read_text()
    assert "paper's 2D navigation domain" in markdown and " paper's score |" in markdown
    rows_of: dict[str, str] = {}
    for line in markdown.splitlines():
        if line.startswith("| "):
            # The first table (the scores); the shift correlations' table further down has a row per method too.
            rows_of.setdefault(line.split(" | ")[0], line)
    assert rows_of["| RL²-GA"].endswith("| 0.52 |") and rows_of["| RL²-CMT"].endswith("| 0.84 |")
    rows = {(row["method"], row["metric"]): row["paper_score"] for row in read_csv(report / "summary.csv")}
    assert rows["MAML", "score"] == "0.8" and rows["MAML", "rate"] == ""


@pytest.mark.parametrize(
    ("frames", "text"), [(1_500_000, "1.5e6"), (300_000, "3e5"), (2e7, "2e7"), (800, "800"), (123_457, "123457")]
)
def test_budgets_are_printed_as_a_spec_writes_them(frames, text):
    assert frames_text(frames) == text
