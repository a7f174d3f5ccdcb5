"""The report's text: the summary and shift correlations as Markdown, the CSV files and the index page."""

from __future__ import annotations

import csv
import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import markdown
import yaml

from sb3_meta.consistency.report.paper import paper_score
from sb3_meta.consistency.report.shifts import SHIFT_MEASURES, ShiftCorrelation
from sb3_meta.consistency.report.summary import SummaryRow
from sb3_meta.consistency.report.values import FLAGS, METRICS, PairValue, method_name
from sb3_meta.consistency.shift.measures import Correlation
from sb3_meta.consistency.study.jobs import Job
from sb3_meta.metrics import Improvement


def format_value(value: float) -> str:
    return "NaN" if math.isnan(value) else f"{value:.2f}"


def _interval(low: float, high: float) -> str:
    # One seed gives no interval: "n/a", never a zero-width one.
    if math.isnan(low) or math.isnan(high):
        return "[n/a]"
    return f"[{format_value(low)}, {format_value(high)}]"


def _paper_cell(domain: str, method: str) -> str:
    value = paper_score(domain, method)
    return "n/a" if value is None else f"{value:.2f}"


def _correlation_cell(correlation: Correlation | None) -> str:
    if correlation is None:
        return "n/a | n/a | 0"
    return f"{format_value(correlation.rho)} | {format_value(correlation.p_value)} | {correlation.n}"


def shift_markdown(correlations: Sequence[ShiftCorrelation]) -> list[str]:
    """:return: the Markdown section of the rank correlations of score and rate with shift (``shift_correlations``)"""
    if not correlations:
        return []
    lines = [
        "## Score and rate against distribution shift (the paper's finding 3)",
        "",
        "Spearman's rank correlation of each method's score and rate with a shift measure over its OOD pairs (each "
        "pair's mean over seeds), its two-sided p-value, and n, the pairs where both are defined (NaN: fewer than "
        "3, or no ranks to correlate). Negative: the larger the shift, the lower the score or rate. Shift measures: "
        + "; ".join(
            f"`{measure}`, {SHIFT_MEASURES[measure]}" for measure in dict.fromkeys(c.measure for c in correlations)
        )
        + " (`pairs.csv` has every measure per pair and seed).",
        "",
        "| method | shift measure | rho, score | p | n | rho, rate | p | n |",
        "|---|---|---|---|---|---|---|---|",
    ]
    cells = {(c.algorithm, c.mode, c.measure, c.metric): c.correlation for c in correlations}
    for algorithm, mode, measure in dict.fromkeys((c.algorithm, c.mode, c.measure) for c in correlations):
        score, rate = (cells.get((algorithm, mode, measure, metric)) for metric in METRICS)
        lines.append(
            f"| {method_name(algorithm, mode)} | `{measure}` | {_correlation_cell(score)} | {_correlation_cell(rate)} |"
        )
    lines.append("")
    return lines


def summary_markdown(
    name: str,
    rows: Sequence[SummaryRow],
    untrained: Sequence[Job] = (),
    domain: str | None = None,
    comparison: Sequence[str] = (),
    improvements: Sequence[tuple[str, Improvement]] = (),
    brief: bool = False,
    shared_scratch: Sequence[str] = (),
) -> str:
    """
    :param name: the study's name
    :param rows: the summary rows (``summary_rows``)
    :param untrained: the meta-trainings that learnt nothing (``meta_trainings_that_learnt_nothing``), listed
    :param domain: the paper's domain of the study (``paper.paper_domain``): a column gives the
        paper's score of each row
    :param comparison: lines comparing the study's budgets with the paper's (``paper.budget_comparison``)
    :param improvements: per algorithm, the probability that its GA scores above its in-context adaptation
    :param brief: the tables alone, without the budgets and the paragraphs that explain the columns (what the
        ``study`` command prints; ``summary.md`` has it all)
    :param shared_scratch: the methods of the multi-task table whose scratch baselines are the study's
        meta-trainings on the test splits (``StudySpec.scratch_is_meta_training``): said under the table
    :return: the summary tables as Markdown, one per setting, as the paper's Tables 1 and 2
    """
    lines = [f"# Consistency study `{name}`", ""]
    if comparison and not brief:
        lines += [*comparison, ""]
    for setting, title in (("single-task", "Table 1"), ("multi-task", "Table 2")):
        selected = [row for row in rows if row.setting == setting]
        if not selected:
            continue
        lines += [f"## {setting.capitalize()} setting (as the paper's {title}): mean over OOD pairs", ""]
        if not brief:
            lines += [
                "Mean and interquartile mean (IQM) over out-of-distribution (train != test) pairs and seeds, with "
                "95% stratified-bootstrap intervals over seeds (rliable; n/a with one seed).",
                "",
            ]
        lines += [
            "| method | score | score IQM | rate | rate IQM | seeds | OOD pairs | undefined | flagged "
            "| meta-learnt nothing |" + (" paper's score |" if domain else ""),
            "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if domain else ""),
        ]
        methods = dict.fromkeys((row.algorithm, row.mode) for row in selected)
        for algorithm, mode in methods:
            cells = {row.metric: row for row in selected if (row.algorithm, row.mode) == (algorithm, mode)}
            text = []
            for metric in METRICS:
                row = cells.get(metric)
                if row is None:
                    text += ["n/a", "n/a"]
                else:
                    text.append(f"{format_value(row.mean)} {_interval(row.low, row.high)}")
                    text.append(f"{format_value(row.iqm)} {_interval(row.iqm_low, row.iqm_high)}")
            score = cells["score"]
            lines.append(
                f"| {method_name(algorithm, mode)} | {' | '.join(text)} | {score.n_seeds} | "
                f"{score.n_pairs} | {score.n_undefined} | {score.n_flagged} | {score.n_meta_learnt_nothing} |"
                + (f" {_paper_cell(domain, method_name(algorithm, mode))} |" if domain else "")
            )
        lines.append("")
        missing = [row for row in selected if row.metric == "score" and row.n_missing]
        if missing:
            counts = ", ".join(
                f"{row.method} {row.n_missing} of {row.n_seeds * row.n_pairs} (its means take {row.n_pairs_in_means} "
                "pairs)"
                for row in missing
            )
            lines += [
                f"Not run yet: pair values (pairs x seeds) of {counts}. A pair with no value in one seed is left out "
                "of its method's means, which take the pairs that have one in every seed.",
                "",
            ]
        if setting == "multi-task" and shared_scratch:
            lines += [
                f"The scratch baselines of {', '.join(shared_scratch)} are the study's meta-trainings on the test "
                "splits (meta-learning from scratch on the split, same budget and seed): one run serves as both.",
                "",
            ]
    if not brief:
        lines += [
            "Rates are n/a for in-context adaptation (a flat curve). 'undefined' counts pair values (pairs x seeds) "
            "whose expert or scratch baseline learnt nothing (R_baseline - R_init within the evaluation noise): their "
            "score and rate are NaN, left out of the means. 'flagged' counts pair values whose adapted curve never "
            "rises above R_init or whose score <= 0 comes with a rate > 1 (it peaks early because it then falls): "
            "their scores stay in the score means, their rates are left out of the rate means (they time no "
            "adaptation); pairs.csv marks them and the heatmaps mark their cells with '*'. 'meta-learnt nothing' "
            "counts pair values adapted from a meta-training whose best checkpoint is its untrained start or within "
            "the evaluation noise of it: they adapt an untrained model, so both their metrics are left out of the "
            "means (and of the other counts); the heatmaps mark their cells with '†'.",
            "",
        ]
    if improvements:
        lines += ["## Does gradient adaptation improve on in-context adaptation?", ""]
        if not brief:
            lines += [
                "P(GA > in context): the probability that on a random OOD pair a random seed of GA scores above a "
                "random seed of in-context adaptation (rliable's probability of improvement; 95% interval, n/a with "
                "one seed).",
                "",
            ]
        lines += [
            "| algorithm | P(GA > in context) | OOD pairs |",
            "|---|---|---|",
        ]
        for algorithm, improvement in improvements:
            interval = _interval(improvement.low, improvement.high)
            lines.append(
                f"| {algorithm} | {format_value(improvement.probability)} {interval} | {improvement.n_pairs} |"
            )
        lines.append("")
    if untrained:
        lines += ["## Meta-trainings that learnt nothing", ""]
        lines += [f"- {job.algorithm} on {job.train.env_id} `{job.train.split}`, seed {job.seed}" for job in untrained]
        lines.append("")
    return "\n".join(lines)


_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}"
    "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:0.25em 0.6em;text-align:right}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%}pre{background:#f4f4f4;padding:0.6em}"
)


def index_html(
    study: dict[str, Any], summary: str, images: dict[str, list[tuple[str, str]]], n_results: int, n_jobs: int
) -> str:
    """
    :param study: the study's ``study.json``
    :param summary: the summary as Markdown (``summary_markdown``, ``shift_markdown``)
    :param images: per section, the (file, caption) of its figures
    :param n_results: the jobs with results
    :param n_jobs: the study's jobs
    :return: the report's ``index.html``: the summary, the figures and the spec
    """
    title = html.escape(f"Consistency study {study['name']}")
    spec = {key: value for key, value in study.items() if key != "jobs"}
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{title}</h1><p>{html.escape(study.get('description', ''))}</p>",
        f"<p>{n_results} of {n_jobs} jobs have results.</p>",
        "<p><a href='summary.md'>summary.md</a> · <a href='summary.csv'>summary.csv</a> · "
        "<a href='pairs.csv'>pairs.csv</a></p>",
        markdown.markdown(summary, extensions=["tables"]),
    ]
    for section, entries in images.items():
        parts.append(f"<h2>{html.escape(section)}</h2>")
        for name, caption in entries:
            pdf = name.removesuffix(".png") + ".pdf"
            parts.append(
                f"<figure><a href='{pdf}'><img src='{name}' alt='{html.escape(caption)}'></a>"
                f"<figcaption>{html.escape(caption)} (<a href='{pdf}'>PDF</a>)</figcaption></figure>"
            )
    parts.append("<h2>The study</h2>")
    parts.append(f"<pre>{html.escape(yaml.safe_dump(spec, sort_keys=False, allow_unicode=True))}</pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_summary_csv(path: Path, rows: Sequence[SummaryRow], domain: str | None) -> None:
    """
    ``summary.csv``: one line per summary row, with the paper's score where it has one.

    :param path: the file
    :param rows: the summary rows (``summary.summary_rows``)
    :param domain: the paper's domain of the study (``paper.paper_domain``; ``None``: no paper column values)
    """
    columns = ["setting", "method", "algorithm", "mode", "metric", "mean", "low", "high", "iqm", "iqm_low", "iqm_high"]
    columns += [
        "n_seeds",
        "n_pairs",
        "n_undefined",
        "n_flagged",
        "n_meta_learnt_nothing",
        "n_missing",
        "n_pairs_in_means",
    ]
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow([*columns, "paper_score"])
        for row in rows:
            paper = paper_score(domain, row.method) if row.metric == "score" else None
            writer.writerow([*(getattr(row, column) for column in columns), "" if paper is None else paper])


def write_pairs_csv(
    path: Path, values: Sequence[PairValue], shifts: dict[tuple[Any, Any, int], dict[str, float]]
) -> None:
    """
    ``pairs.csv``: every pair value, its flags and its shift measures.

    :param path: the file
    :param values: the pair values (``values.pair_values``)
    :param shifts: their shift measures per pair and seed (``pair_shifts.pair_shifts``)
    """
    values_columns = ["seed", "ood", *METRICS, "adapted_return", "baseline_return", "init_return", "n_tasks"]
    values_columns += [*FLAGS, "meta_learnt_nothing"]
    with open(path, "w", newline="") as file:
        writer = csv.writer(file)
        header = ["method", "algorithm", "mode", "train_env", "train_split", "test_env", "test_split"]
        writer.writerow([*header, *values_columns, *SHIFT_MEASURES])
        for v in sorted(values, key=lambda v: (v.algorithm, v.mode, str(v.train), str(v.test), v.seed)):
            method = [method_name(v.algorithm, v.mode), v.algorithm, v.mode]
            conditions = [v.train.env_id, v.train.split, v.test.env_id, v.test.split]
            pair_shift = shifts[v.train, v.test, v.seed]
            writer.writerow(
                [
                    *method,
                    *conditions,
                    *(getattr(v, column) for column in values_columns),
                    *(pair_shift[measure] for measure in SHIFT_MEASURES),
                ]
            )
