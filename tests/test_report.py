"""The study report: its files, and tables equal to the metric functions applied to the stored curves."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sb3_meta.consistency.backends import LocalBackend, run_study
from sb3_meta.consistency.metrics import LearningCurve, consistency_rate, consistency_score, summarize
from sb3_meta.consistency.report import write_report
from sb3_meta.consistency.study import Job, ResultStore, StudySpec
from tests.test_study import fake_job, small_spec


def flat_left_expert(job: Job, store: ResultStore, progress_bar: bool) -> dict:
    """As ``fake_job``, but the expert of the "left" test task learns nothing, so its scores are undefined."""
    result = fake_job(job, store, progress_bar)
    if job.kind == "expert" and job.test.split == "left":
        result["curve"]["returns"] = [-10.0] * len(result["curve"]["returns"])
    return result


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    spec = StudySpec.from_dict(
        small_spec(algorithms={"rl2": {"modes": ["in_context", "gradient", "cmt"]}}, seeds=[0, 1, 2])
    )
    run_study(spec, root, backend=LocalBackend(1), job_fn=flat_left_expert, progress_bar=False)
    return root, spec, write_report(root)


def read_csv(path):
    with open(path) as file:
        return list(csv.DictReader(file))


def test_report_files(study):
    root, _, report = study
    assert report == root / "report"
    for name in (
        "index.html",
        "summary.md",
        "summary.csv",
        "pairs.csv",
        "curves/rl2-gradient.png",
        "heatmaps/score-rl2-in_context.png",
        "heatmaps/score-rl2-cmt.png",
        "heatmaps/rate-rl2-gradient.png",
    ):
        assert (report / name).stat().st_size > 0, name
    assert not (report / "heatmaps/rate-rl2-in_context.png").exists()
    index = (report / "index.html").read_text()
    assert "heatmaps/score-rl2-gradient.png" in index and "summary.csv" in index
    assert "| RL²-GA |" in (report / "summary.md").read_text()


def expected_values(root, spec, mode, metric):
    """Per seed, the mean over OOD pairs of the metric, computed from the stored curves."""
    store = ResultStore(root)
    curves = {
        job.name: LearningCurve.from_dict(result["curve"])
        for job, result in store.records()
        if job.kind != "meta_train"
    }
    jobs = spec.jobs()
    per_seed = {}
    for seed in spec.seeds:
        values = []
        for job in jobs:
            if job.kind != "adapt" or job.mode != mode or job.seed != seed or job.train == job.test:
                continue
            kind = "scratch" if mode == "cmt" else "expert"
            baseline = next(
                b for b in jobs if b.kind == kind and b.test == job.test and b.seed == seed and (b.task == job.task)
            )
            adapted, reference = curves[job.name], curves[baseline.name]
            init = reference.returns[0]
            if metric == "score":
                values.append(consistency_score(adapted, reference, init))
            else:
                values.append(consistency_rate(adapted, reference, init, job.budget))
        defined = [value for value in values if not math.isnan(value)]
        per_seed[seed] = (np.mean(defined) if defined else math.nan, len(values) - len(defined))
    return per_seed


@pytest.mark.parametrize(
    ("mode", "metric"),
    [("in_context", "score"), ("gradient", "score"), ("gradient", "rate"), ("cmt", "score"), ("cmt", "rate")],
)
def test_summary_equals_metrics(study, mode, metric):
    root, spec, report = study
    rows = [row for row in read_csv(report / "summary.csv") if row["mode"] == mode and row["metric"] == metric]
    assert len(rows) == 1
    row = rows[0]
    per_seed = expected_values(root, spec, mode, metric)
    summary = summarize([per_seed[seed][0] for seed in spec.seeds])
    assert float(row["mean"]) == pytest.approx(summary.mean)
    assert float(row["low"]) == pytest.approx(summary.low) and float(row["high"]) == pytest.approx(summary.high)
    assert int(row["n_seeds"]) == 3 and int(row["n_pairs"]) == 2
    # Single-task: the left expert learnt nothing, so right -> left is undefined for every seed.
    expected_undefined = 3 if (mode != "cmt" and metric == "score") else 0
    assert int(row["n_undefined"]) == sum(n for _, n in per_seed.values()) == expected_undefined


def test_pairs_csv(study):
    report = study[2]
    rows = read_csv(report / "pairs.csv")
    # rl2: 3 modes x 2 x 2 pairs x 3 seeds
    assert len(rows) == 3 * 4 * 3
    left = [r for r in rows if r["mode"] == "gradient" and r["test_split"] == "left"]
    assert all(r["score"] == "nan" for r in left)
    assert all(r["rate"] == "nan" for r in rows if r["mode"] == "in_context")


def test_report_needs_a_study(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no study\.json"):
        write_report(tmp_path)


def test_report_ignores_results_of_an_earlier_spec(tmp_path):
    old = small_spec(algorithms={"maml": {"modes": ["gradient"]}}, seeds=[0])
    new = {**old, "budgets": {**old["budgets"], "adaptation": 800}}
    for spec in (old, new):
        run_study(StudySpec.from_dict(spec), tmp_path, backend=LocalBackend(1), job_fn=fake_job, progress_bar=False)
    rows = read_csv(write_report(tmp_path) / "pairs.csv")
    assert len(rows) == 4 and all(row["n_tasks"] == "1" for row in rows)
    assert "8 of 8 jobs have results" in (tmp_path / "report" / "index.html").read_text()
