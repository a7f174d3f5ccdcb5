"""
The report of a study: score and rate of every pair, the paper's summary tables, heatmaps, curves, shift
correlations and an index page.
"""

from __future__ import annotations

import csv
import html
import json
import math
import os
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sb3_meta.adaptation.callbacks import EVAL_SEED_OFFSET
from sb3_meta.consistency.aggregates import Improvement, aggregate, performance_profile, probability_of_improvement
from sb3_meta.consistency.figures import (
    CurvePanel,
    CurveSet,
    HeatmapPanel,
    ShiftPanel,
    ShiftSeries,
    TrajectoryPanel,
    curves_figure,
    heatmap_figure,
    profile_figure,
    shift_figure,
    trajectories_figure,
)
from sb3_meta.consistency.jobs import Condition, Job, ResultStore, job_env
from sb3_meta.consistency.metrics import (
    LearningCurve,
    consistency_rate,
    consistency_score,
    fast_without_gain,
    never_above_init,
    peak_return,
)
from sb3_meta.consistency.paper import budget_comparison, paper_domain, paper_score
from sb3_meta.consistency.shift import ELBO_TRIALS, Correlation, ELBOShift, elbo_shifts, spearman, task_shift
from sb3_meta.consistency.values import PairValue
from sb3_meta.consistency.zoo import algorithm_class
from sb3_meta.envs.tasks import Arc
from sb3_meta.registry import MULTI_TASK_MODES, SINGLE_TASK_MODES, algorithm_entry

METRICS = ("score", "rate")
#: Flags of a pair (``metrics.never_above_init``, ``metrics.fast_without_gain``): columns of ``pairs.csv``.
FLAGS = ("never_above_init", "fast_without_gain")
#: The shift measures of a pair (``sb3_meta.consistency.shift``), columns of ``pairs.csv``, with their axis labels:
#: the task-space ones of ``TaskShift`` and the learned ones of ``ELBOShift``.
SHIFT_MEASURES = {
    "shift_wasserstein": "task-space W1",
    "shift_normalised": "task-space W1 / diameter of the domain",
    "shift_outside_support": "fraction of test tasks outside the train split",
    "shift_elbo_ratio": "VariBAD's negative ELBO, test / train trials",
    "shift_reward_error_ratio": "VariBAD's reward error, test / train trials",
}
#: The measures the report plots and correlates with score and rate: one of task space, one learned.
PLOTTED_SHIFTS = ("shift_normalised", "shift_elbo_ratio")
#: The algorithm whose meta-trained belief model gives the learned shift.
LEARNED_SHIFT_ALGORITHM = "varibad"


def method_name(algorithm: str, mode: str) -> str:
    """The paper's name of an algorithm in a mode (``sb3_meta.registry.AlgorithmEntry.method_name``): ``RL²-GA``..."""
    return algorithm_entry(algorithm).method_name(mode)


def paper_row(algorithm: str, mode: str) -> bool:
    """Whether an algorithm in a mode is a row of the paper's tables (the registry's ``non_paper_modes`` are not)."""
    return mode not in algorithm_entry(algorithm).non_paper_modes


def setting_of(mode: str) -> str:
    return "multi-task" if mode in MULTI_TASK_MODES else "single-task"


def _nanmean(values: Sequence[float]) -> float:
    defined = [value for value in values if not math.isnan(value)]
    return float(np.mean(defined)) if defined else math.nan


def _baseline_key(job: Job) -> tuple:
    task = None if job.task is None else tuple(job.task)
    return job.algorithm, job.test, job.seed, task


def pair_values(records: Sequence[tuple[Job, dict[str, Any]]]) -> list[PairValue]:
    """
    Compute score and rate for every adaptation whose baseline is among the records too.

    :param records: (job, result) of a study (``ResultStore.records()``)
    :return: one value per algorithm x mode x train x test x seed: the means over its test tasks, flagged when one
        of them is
    """
    baselines: dict[tuple, LearningCurve] = {}
    adaptations: list[tuple[Job, LearningCurve]] = []
    untrained_parents = {job.name for job in meta_trainings_that_learnt_nothing(records)}
    for job, result in records:
        if job.kind in ("expert", "scratch"):
            baselines[_baseline_key(job)] = LearningCurve.from_dict(result["curve"])
        elif job.kind == "adapt":
            adaptations.append((job, LearningCurve.from_dict(result["curve"])))
    per_task: dict[tuple, list[tuple[float, ...]]] = defaultdict(list)
    for job, curve in adaptations:
        baseline = baselines.get(_baseline_key(job))
        if baseline is None:
            continue
        init = baseline.returns[0]
        score = consistency_score(curve, baseline, init)
        rate = math.nan if job.mode == "in_context" else consistency_rate(curve, baseline, init, job.budget)
        flags = (never_above_init(curve, init), fast_without_gain(score, rate))
        key = (job.algorithm, job.mode, job.train, job.test, job.seed, job.parent in untrained_parents)
        per_task[key].append((score, rate, peak_return(curve), peak_return(baseline), init, *flags))
    values = []
    for (algorithm, mode, train, test, seed, untrained), rows in per_task.items():
        columns = list(zip(*rows, strict=True))
        means = [_nanmean(column) for column in columns[: -len(FLAGS)]]
        flags = [any(column) for column in columns[-len(FLAGS) :]]
        values.append(PairValue(algorithm, mode, train, test, seed, *means, len(rows), *flags, untrained))
    return values


def meta_trainings_that_learnt_nothing(records: Sequence[tuple[Job, dict[str, Any]]]) -> list[Job]:
    """
    :return: the meta-training jobs whose best checkpoint is their untrained start or within the evaluation noise of
        it (their result's ``learnt_nothing``, from ``BestModelCallback.learnt_nothing``)
    """
    return [job for job, result in records if job.kind == "meta_train" and result.get("learnt_nothing", False)]


def pair_shifts(
    values: Sequence[PairValue],
    records: Sequence[tuple[Job, dict[str, Any]]],
    store: ResultStore,
    cache: Path | None = None,
    learned: bool = True,
    n_trials: int = ELBO_TRIALS,
) -> dict[tuple[Condition, Condition, int], dict[str, float]]:
    """
    The shift measures (``SHIFT_MEASURES``) of every pair value's train -> test pair and seed: the task-space shift
    (``shift.task_shift``) and the learned one (``shift.elbo_shifts``) of the study's VariBAD meta-trained on the
    train split with that seed; NaN where a measure is undefined (conditions of different envs) or missing (no
    VariBAD checkpoint of that split and seed).

    :param values: the pair values
    :param records: (job, result) of the study
    :param store: the study's result store (its checkpoints)
    :param cache: a JSON file keeping the learned shifts between reports (``None``: none kept)
    :param learned: compute the learned shift (``False``: its columns are NaN)
    :param n_trials: trials per split of the learned shift
    """
    pairs = {(v.train, v.test) for v in values}
    tasks = {pair: task_shift(*pair) for pair in pairs}
    elbo = (
        learned_shifts(records, store, sorted({test for _, test in pairs}, key=str), cache, n_trials) if learned else {}
    )
    shifts = {}
    for v in values:
        learnt = elbo.get((v.train, v.test, v.seed))
        shifts[v.train, v.test, v.seed] = {
            "shift_wasserstein": tasks[v.train, v.test].wasserstein,
            "shift_normalised": tasks[v.train, v.test].normalised,
            "shift_outside_support": tasks[v.train, v.test].outside_support,
            "shift_elbo_ratio": math.nan if learnt is None else learnt.elbo_ratio,
            "shift_reward_error_ratio": math.nan if learnt is None else learnt.reward_error_ratio,
        }
    return shifts


def learned_shifts(
    records: Sequence[tuple[Job, dict[str, Any]]],
    store: ResultStore,
    test: Sequence[Condition],
    cache: Path | None = None,
    n_trials: int = ELBO_TRIALS,
) -> dict[tuple[Condition, Condition, int], ELBOShift]:
    """
    The learned shift from each VariBAD meta-training of the study with a checkpoint to each test condition
    (``shift.elbo_shifts``), its trials on the meta-training's evaluation seed (``seed + EVAL_SEED_OFFSET``) and envs
    made as its own (``jobs.job_env``). A meta-training with no checkpoint gives none.

    :param records: (job, result) of the study
    :param store: the study's result store
    :param test: the test conditions
    :param cache: a JSON file of the values computed before (per meta-training, test condition and ``n_trials``):
        read, completed and written back; ``None``: none
    :param n_trials: trials per split
    :return: per (train condition, test condition, seed), the ``ELBOShift``
    """
    known = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    shifts: dict[tuple[Condition, Condition, int], ELBOShift] = {}
    for job, _ in records:
        if job.kind != "meta_train" or job.algorithm != LEARNED_SHIFT_ALGORITHM:
            continue
        checkpoint = store.checkpoint(job.name)
        if not checkpoint.exists():
            continue
        assert job.train is not None
        entry = known.get(job.name)
        if entry is None or entry["n_trials"] != n_trials:
            entry = known[job.name] = {"n_trials": n_trials, "tests": {}}
        missing = [condition for condition in test if _condition_key(condition) not in entry["tests"]]
        if missing:
            # On the CPU whatever the machine: a report's values do not depend on where it is written.
            model = algorithm_class(job.algorithm).load(checkpoint, device="cpu")
            seed = job.seed + EVAL_SEED_OFFSET
            train_env = job_env(job, job.train, seed)
            test_envs = [job_env(job, condition, seed) for condition in missing]
            for condition, shift in zip(missing, elbo_shifts(model, train_env, test_envs, n_trials, seed), strict=True):
                entry["tests"][_condition_key(condition)] = shift._asdict()
            for env in (train_env, *test_envs):
                env.close()
        for condition in test:
            shifts[job.train, condition, job.seed] = ELBOShift(**entry["tests"][_condition_key(condition)])
    if cache is not None:
        cache.write_text(json.dumps(known, indent=1))
    return shifts


def _condition_key(condition: Condition) -> str:
    return f"{condition.env_id} {condition.split}"


@dataclass(frozen=True)
class ShiftCorrelation:
    """Spearman's rank correlation of a method's metric with a shift measure over its OOD pairs (``shift_points``)."""

    algorithm: str
    mode: str
    measure: str
    metric: str
    correlation: Correlation


def shift_points(
    values: Sequence[PairValue],
    shifts: dict[tuple[Condition, Condition, int], dict[str, float]],
    metric: str,
    measure: str,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Per OOD pair of ``values`` (one method's), its shift and metric, each the mean over seeds where defined (the
    metric as the means take it: ``PairValue.averaged``).

    :param values: one method's pair values
    :param shifts: the shift measures per pair and seed (``pair_shifts``)
    :param metric: ``"score"`` or ``"rate"``
    :param measure: a key of ``SHIFT_MEASURES``
    :return: the shifts and the metrics, one per pair, in the order of the pairs' text
    """
    cells: dict[tuple[Condition, Condition], list[PairValue]] = defaultdict(list)
    for value in values:
        if value.ood:
            cells[value.train, value.test].append(value)
    pairs = sorted(cells, key=str)
    shift = [_nanmean([shifts[v.train, v.test, v.seed][measure] for v in cells[pair]]) for pair in pairs]
    metrics = [_nanmean([v.averaged(metric) for v in cells[pair]]) for pair in pairs]
    return np.array(shift, dtype=np.float64), np.array(metrics, dtype=np.float64)


def shift_correlations(
    values: Sequence[PairValue],
    shifts: dict[tuple[Condition, Condition, int], dict[str, float]],
    order: Sequence[tuple[str, str]],
    measures: Sequence[str] = PLOTTED_SHIFTS,
) -> list[ShiftCorrelation]:
    """
    The paper's finding 3 as numbers: per method, measure and metric, Spearman's rank correlation over its OOD pairs
    (``shift.spearman``; no rate for in-context adaptation).

    :param values: the pair values
    :param shifts: the shift measures (``pair_shifts``)
    :param order: (algorithm, mode) in the order of the rows
    :param measures: keys of ``SHIFT_MEASURES``
    """
    rows = []
    for algorithm, mode in order:
        selected = [v for v in values if (v.algorithm, v.mode) == (algorithm, mode)]
        for measure in measures:
            for metric in METRICS:
                if metric == "rate" and mode == "in_context":
                    continue
                correlation = spearman(*shift_points(selected, shifts, metric, measure))
                rows.append(ShiftCorrelation(algorithm, mode, measure, metric, correlation))
    return rows


def _correlation_cell(correlation: Correlation | None) -> str:
    if correlation is None:
        return "n/a | n/a | 0"
    return f"{_format(correlation.rho)} | {_format(correlation.p_value)} | {correlation.n}"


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


@dataclass(frozen=True)
class SummaryRow:
    """One line of a summary table: a method's metric averaged over OOD pairs per seed, then over seeds."""

    setting: str
    algorithm: str
    mode: str
    metric: str
    mean: float
    low: float
    high: float
    n_seeds: int
    n_pairs: int
    n_undefined: int
    n_flagged: int
    n_meta_learnt_nothing: int = 0
    iqm: float = math.nan
    iqm_low: float = math.nan
    iqm_high: float = math.nan

    @property
    def method(self) -> str:
        return method_name(self.algorithm, self.mode)


def summary_rows(values: Sequence[PairValue], order: Sequence[tuple[str, str]]) -> list[SummaryRow]:
    """
    The paper's summary (Tables 1 and 2): the mean over OOD pairs and seeds, and the interquartile mean, with rliable's
    stratified-bootstrap confidence intervals over seeds (``sb3_meta.consistency.aggregates``). The aggregates leave
    out undefined values (counted in ``n_undefined``), the rates of flagged pairs (all flagged pair values are counted
    in ``n_flagged``, whose scores stay in), and both metrics of pairs whose meta-training learnt nothing (counted in
    ``n_meta_learnt_nothing``, apart from the other two counts): a pair with such a value in one seed is left out.

    :param values: the pair values
    :param order: (algorithm, mode) in the order of the table's rows
    """
    rows = []
    for algorithm, mode in order:
        ood = [v for v in values if v.algorithm == algorithm and v.mode == mode and v.ood]
        n_untrained = sum(v.meta_learnt_nothing for v in ood)
        n_flagged = sum(v.flagged and not v.meta_learnt_nothing for v in ood)
        n_pairs = len({(v.train, v.test) for v in ood})
        for metric in METRICS:
            if metric == "rate" and mode == "in_context":
                continue
            n_undefined = sum(math.isnan(getattr(v, metric)) and not v.meta_learnt_nothing for v in ood)
            result = aggregate(ood, metric)
            rows.append(
                SummaryRow(
                    setting_of(mode),
                    algorithm,
                    mode,
                    metric,
                    result.mean,
                    result.mean_low,
                    result.mean_high,
                    result.n_seeds,
                    n_pairs,
                    n_undefined,
                    n_flagged,
                    n_untrained,
                    result.iqm,
                    result.iqm_low,
                    result.iqm_high,
                )
            )
    return rows


def _format(value: float) -> str:
    return "NaN" if math.isnan(value) else f"{value:.2f}"


def _interval(low: float, high: float) -> str:
    # One seed gives no interval: "n/a", never a zero-width one.
    if math.isnan(low) or math.isnan(high):
        return "[n/a]"
    return f"[{_format(low)}, {_format(high)}]"


def _paper_cell(domain: str, method: str) -> str:
    value = paper_score(domain, method)
    return "n/a" if value is None else f"{value:.2f}"


def summary_markdown(
    name: str,
    rows: Sequence[SummaryRow],
    untrained: Sequence[Job] = (),
    domain: str | None = None,
    comparison: Sequence[str] = (),
    improvements: Sequence[tuple[str, Improvement]] = (),
    brief: bool = False,
) -> str:
    """
    :param name: the study's name
    :param rows: the summary rows (``summary_rows``)
    :param untrained: the meta-trainings that learnt nothing (``meta_trainings_that_learnt_nothing``), listed
    :param domain: the paper's domain of the study (``sb3_meta.consistency.paper.paper_domain``): a column gives the
        paper's score of each row
    :param comparison: lines comparing the study's budgets with the paper's (``paper.budget_comparison``)
    :param improvements: per algorithm, the probability that its GA scores above its in-context adaptation
    :param brief: the tables alone, without the budgets and the paragraphs that explain the columns (what the
        ``study`` command prints; ``summary.md`` has it all)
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
                    text.append(f"{_format(row.mean)} {_interval(row.low, row.high)}")
                    text.append(f"{_format(row.iqm)} {_interval(row.iqm_low, row.iqm_high)}")
            score = cells["score"]
            lines.append(
                f"| {method_name(algorithm, mode)} | {' | '.join(text)} | {score.n_seeds} | "
                f"{score.n_pairs} | {score.n_undefined} | {score.n_flagged} | {score.n_meta_learnt_nothing} |"
                + (f" {_paper_cell(domain, method_name(algorithm, mode))} |" if domain else "")
            )
        lines.append("")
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
            lines.append(f"| {algorithm} | {_format(improvement.probability)} {interval} | {improvement.n_pairs} |")
        lines.append("")
    if untrained:
        lines += ["## Meta-trainings that learnt nothing", ""]
        lines += [f"- {job.algorithm} on {job.train.env_id} `{job.train.split}`, seed {job.seed}" for job in untrained]
        lines.append("")
    return "\n".join(lines)


def _grid(
    values: Sequence[PairValue], metric: str, train: Sequence[Condition], test: Sequence[Condition]
) -> tuple[np.ndarray, np.ndarray]:
    """
    :return: the mean over seeds of each cell, as the summary takes the values, and each cell's marks: ``*`` when a
        value is flagged, ``†`` when one was adapted from a meta-training that learnt nothing
    """
    cells: dict[tuple, list[PairValue]] = defaultdict(list)
    for value in values:
        cells[(value.train, value.test)].append(value)
    grid = np.full((len(train), len(test)), math.nan)
    marks = np.full((len(train), len(test)), "", dtype=object)
    for i, row in enumerate(train):
        for j, column in enumerate(test):
            cell = cells.get((row, column), [])
            grid[i, j] = _nanmean([value.averaged(metric) for value in cell])
            marks[i, j] = "*" * any(value.flagged for value in cell) + "†" * any(v.meta_learnt_nothing for v in cell)
    return grid, marks


def _curve_panels(records: list[tuple[Job, dict]], algorithm: str, mode: str, layout: dict) -> list[list[CurvePanel]]:
    """Per train -> test pair: adapted curves of all seeds and test tasks, their baselines and the in-context level."""
    train, test, with_env = layout["train"], layout["test"], layout["with_env"]
    baselines = {_baseline_key(job): result["curve"] for job, result in records if job.kind in ("expert", "scratch")}
    adapted: dict[tuple, list[dict]] = defaultdict(list)
    reference: dict[tuple, list[dict]] = defaultdict(list)
    in_context: dict[tuple, list[float]] = defaultdict(list)
    for job, result in records:
        if job.kind != "adapt" or job.algorithm != algorithm:
            continue
        pair = (job.train, job.test)
        if job.mode == "in_context" and mode != "in_context":
            in_context[pair].append(result["curve"]["returns"][0])
        if job.mode != mode:
            continue
        adapted[pair].append(result["curve"])
        baseline = baselines.get(_baseline_key(job))
        if baseline is not None:
            reference[pair].append(baseline)
    return [
        [
            CurvePanel(
                f"{row.label(with_env)} → {column.label(with_env)}",
                CurveSet.of(adapted[row, column]),
                CurveSet.of(reference[row, column]),
                float(np.mean(in_context[row, column])) if in_context[row, column] else None,
            )
            for column in test
        ]
        for row in train
    ]


def _shift_panels(
    values: Sequence[PairValue],
    shifts: dict[tuple[Condition, Condition, int], dict[str, float]],
    algorithm: str,
    modes: Sequence[str],
) -> list[list[ShiftPanel]]:
    """
    Score (top) and rate (bottom) against each plotted shift measure with a defined value (columns), a series per
    mode labelled with its rank correlation; no panel when no measure is defined (no OOD pair of the same env, no
    VariBAD checkpoint).
    """
    selected = {mode: [v for v in values if (v.algorithm, v.mode) == (algorithm, mode)] for mode in modes}
    measures = [
        measure
        for measure in PLOTTED_SHIFTS
        if any(
            not math.isnan(shifts[v.train, v.test, v.seed][measure]) for vs in selected.values() for v in vs if v.ood
        )
    ]
    panels = []
    for metric in METRICS:
        row = []
        for measure in measures:
            series = []
            for mode in modes:
                if metric == "rate" and mode == "in_context":
                    continue
                shift, metrics = shift_points(selected[mode], shifts, metric, measure)
                correlation = spearman(shift, metrics)
                label = f"{method_name(algorithm, mode)}: rho {_format(correlation.rho)}, n {correlation.n}"
                series.append(ShiftSeries(method_name(algorithm, mode), label, shift, metrics))
            row.append(ShiftPanel(SHIFT_MEASURES[measure], metric, series))
        panels.append(row)
    return panels if measures else []


def _arc(condition: Condition) -> tuple[float, float] | None:
    space = condition.task_space()
    return (space.low, space.high) if isinstance(space, Arc) else None


def _trajectory_panels(records: list[tuple[Job, dict]], algorithm: str, layout: dict) -> list[list[TrajectoryPanel]]:
    """
    Per train -> test pair, on its first test task and the first seed: the last episode of a trial of the frozen agent
    in context, of the agent after gradient adaptation and of the expert (the jobs' ``paths``).
    """
    train, test, with_env = layout["train"], layout["test"], layout["with_env"]
    found: dict[tuple, dict[str, Any]] = {}
    experts: dict[tuple, Any] = {}
    for job, result in sorted(records, key=lambda record: (record[0].seed, str(record[0].task))):
        if job.algorithm != algorithm or "paths" not in result:
            continue
        last = result["paths"][-1]
        if job.kind == "expert":
            experts.setdefault((job.test, job.seed, tuple(job.task)), last)
        elif job.kind == "adapt" and job.mode in SINGLE_TASK_MODES:
            entry = found.setdefault((job.train, job.test), {"seed": job.seed, "task": tuple(job.task), "paths": {}})
            if (job.seed, tuple(job.task)) == (entry["seed"], entry["task"]):
                labels = {"in_context": "in context", "gradient": "gradient adaptation"}
                entry["paths"][labels.get(job.mode, method_name(algorithm, job.mode))] = last
    panels = []
    for row in train:
        panel_row = []
        for column in test:
            entry = found.get((row, column), {"seed": None, "task": (0.0, 0.0), "paths": {}})
            paths = dict(entry["paths"])
            expert = experts.get((column, entry["seed"], entry["task"]))
            if expert is not None:
                paths["expert"] = expert
            title = f"{row.label(with_env)} → {column.label(with_env)}"
            panel_row.append(TrajectoryPanel(title, paths, entry["task"], _arc(row), _arc(column)))
        panels.append(panel_row)
    return panels


def write_report(
    root: str | os.PathLike,
    out: str | os.PathLike | None = None,
    paper_rows_only: bool = True,
    learned_shift: bool = True,
) -> Path:
    """
    Write the report of a study folder.

    :param root: the study's output folder (``results/``, ``study.json``)
    :param out: where to write (``None``: ``ROOT/report``)
    :param paper_rows_only: tables, heatmaps and curves show only the paper's rows, leaving out the registry's
        ``non_paper_modes`` (MAML-frozen); ``pairs.csv`` has every pair either way
    :param learned_shift: compute the learned shift from the study's VariBAD checkpoints (``pair_shifts``; a few
        seconds per meta-training and test split, kept in ``learned-shift.json`` for the next report); ``False``: its
        columns are NaN
    :return: the report folder (its ``index.html`` links the rest)
    """
    root = Path(root)
    spec_path = root / "study.json"
    if not spec_path.exists():
        raise FileNotFoundError(f"{root} is not a study folder: it has no study.json (run `sb3-meta study` first)")
    study = json.loads(spec_path.read_text())
    out = root / "report" if out is None else Path(out)
    (out / "heatmaps").mkdir(parents=True, exist_ok=True)
    (out / "curves").mkdir(parents=True, exist_ok=True)
    store = ResultStore(root)
    # Results of an earlier version of the spec may share the folder: only this version's jobs count.
    names = set(study["jobs"])
    records = [(job, result) for job, result in store.records() if job.name in names]
    values = pair_values(records)
    train = [Condition.from_dict(c) for c in study["train"]]
    test = [Condition.from_dict(c) for c in study["test"]]
    with_env = len({c.env_id for c in train + test}) > 1
    layout = {"train": train, "test": test, "with_env": with_env}
    order = [(algorithm, mode) for algorithm, modes in study["algorithms"].items() for mode in modes]
    if paper_rows_only:
        order = [(algorithm, mode) for algorithm, mode in order if paper_row(algorithm, mode)]
    rows = summary_rows(values, order)

    domain = paper_domain([c.env_id for c in train], [c.env_id for c in test])
    comparison = [] if domain is None else budget_comparison(domain, study["budgets"], len(study["seeds"]))
    untrained = meta_trainings_that_learnt_nothing(records)
    ood = defaultdict(list)
    for value in values:
        if value.ood:
            ood[value.algorithm, value.mode].append(value)
    improvements = [
        (
            algorithm_entry(algorithm).display_name,
            probability_of_improvement(ood[algorithm, "gradient"], ood[algorithm, "in_context"]),
        )
        for algorithm in dict.fromkeys(algorithm for algorithm, _ in order)
        if ood[algorithm, "gradient"] and ood[algorithm, "in_context"]
    ]
    shifts = pair_shifts(values, records, store, out / "learned-shift.json", learned_shift)
    correlations = shift_correlations(values, shifts, order)
    markdown = summary_markdown(study["name"], rows, untrained, domain, comparison, improvements)
    markdown += "\n".join(shift_markdown(correlations))
    (out / "summary.md").write_text(markdown)
    brief = summary_markdown(study["name"], rows, untrained, domain, comparison, improvements, brief=True)
    (out / "overview.md").write_text(
        brief + "\nThe budgets, what each column counts, the shift correlations: summary.md\n"
    )
    columns = ["setting", "method", "algorithm", "mode", "metric", "mean", "low", "high", "iqm", "iqm_low", "iqm_high"]
    columns += ["n_seeds", "n_pairs", "n_undefined", "n_flagged", "n_meta_learnt_nothing"]
    with open(out / "summary.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow([*columns, "paper_score"])
        for row in rows:
            paper = paper_score(domain, row.method) if row.metric == "score" else None
            writer.writerow([*(getattr(row, column) for column in columns), "" if paper is None else paper])
    values_columns = ["seed", "ood", *METRICS, "adapted_return", "baseline_return", "init_return", "n_tasks"]
    values_columns += [*FLAGS, "meta_learnt_nothing"]
    with open(out / "pairs.csv", "w", newline="") as file:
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

    row_labels = [c.label(with_env) for c in train]
    column_labels = [c.label(with_env) for c in test]
    diagonal = [(i, j) for i, row in enumerate(train) for j, column in enumerate(test) if row == column]
    images: dict[str, list[tuple[str, str]]] = defaultdict(list)
    panels: dict[tuple[str, str], list[HeatmapPanel]] = defaultdict(list)
    for algorithm, mode in order:
        selected = [v for v in values if (v.algorithm, v.mode) == (algorithm, mode)]
        for metric in METRICS:
            if metric == "rate" and mode == "in_context":
                continue
            grid, marks = _grid(selected, metric, train, test)
            panel = HeatmapPanel(method_name(algorithm, mode), grid, marks)
            panels[setting_of(mode), metric].append(panel)
            name = f"heatmaps/{metric}-{algorithm}-{mode}.png"
            title = f"{method_name(algorithm, mode)}: consistency {metric}"
            heatmap_figure(out / name, [panel], metric, row_labels, column_labels, diagonal, title)
        name = f"curves/{algorithm}-{mode}.png"
        baseline = "scratch" if mode in MULTI_TASK_MODES else "expert"
        curve_panels = _curve_panels(records, algorithm, mode, layout)
        title = f"{method_name(algorithm, mode)}: adaptation curves (mean over seeds and test tasks, band: their range)"
        curves_figure(out / name, curve_panels, method_name(algorithm, mode), baseline, title)
        images[f"{setting_of(mode)} curves"].append((name, f"{method_name(algorithm, mode)}: adaptation curves"))
    if any("paths" in result for _, result in records):
        for algorithm in dict.fromkeys(algorithm for algorithm, mode in order if mode == "gradient"):
            name = f"trajectories/{algorithm}.png"
            (out / "trajectories").mkdir(exist_ok=True)
            method = method_name(algorithm, "gradient")
            title = f"{method}: paths to one test goal (last episode of a trial), in context, adapted, and the expert's"
            trajectories_figure(out / name, _trajectory_panels(records, algorithm, layout), title)
            images["exploration"].append((name, f"{method}: paths on a test goal"))
    thresholds = np.linspace(-1.0, 2.0, 61)
    for setting in dict.fromkeys(setting_of(mode) for _, mode in order):
        profiles = {
            method_name(algorithm, mode): performance_profile(ood[algorithm, mode], thresholds)
            for algorithm, mode in order
            if setting_of(mode) == setting and ood[algorithm, mode]
        }
        if profiles:
            (out / "profiles").mkdir(exist_ok=True)
            name = f"profiles/{setting}-score.png"
            title = f"Performance profiles of the score, {setting} setting"
            profile_figure(out / name, thresholds, profiles, "score", title)
            images[f"{setting} score"].append((name, title))
    for algorithm in dict.fromkeys(algorithm for algorithm, _ in order):
        modes = [mode for name, mode in order if name == algorithm]
        shift_panels = _shift_panels(values, shifts, algorithm, modes)
        if shift_panels:
            (out / "shift").mkdir(exist_ok=True)
            name = f"shift/{algorithm}.png"
            title = f"{algorithm_entry(algorithm).display_name}: score and rate of each OOD pair against shift"
            shift_figure(out / name, shift_panels, [method_name(algorithm, mode) for mode in modes], title)
            images["distribution shift"].append((name, title))
    for (setting, metric), setting_panels in panels.items():
        name = f"heatmaps/{setting}-{metric}.png"
        title = f"Consistency {metric}, {setting} setting (outlined: in distribution)"
        heatmap_figure(out / name, setting_panels, metric, row_labels, column_labels, diagonal, title)
        images[f"{setting} {metric}"].append((name, title))
    (out / "index.html").write_text(_index_html(study, markdown, images, len(records), len(names)))
    return out


def markdown_to_html(markdown: str) -> str:
    """
    The report's Markdown (headings, paragraphs, bullet lists, pipe tables, inline code) as HTML: enough for
    ``summary.md``, which this module writes, without a Markdown dependency.
    """

    def inline(text: str) -> str:
        parts = html.escape(text).split("`")
        return "".join(f"<code>{part}</code>" if index % 2 else part for index, part in enumerate(parts))

    blocks: list[str] = []
    lines = markdown.splitlines()
    index = 0
    while index < len(lines):
        line = lines[index]
        if line.startswith("|"):
            table = []
            while index < len(lines) and lines[index].startswith("|"):
                table.append([cell.strip() for cell in lines[index].strip().strip("|").split("|")])
                index += 1
            header, body = table[0], [row for row in table[1:] if not all(set(cell) <= {"-"} for cell in row)]
            rows = "".join("<tr>" + "".join(f"<td>{inline(cell)}</td>" for cell in row) + "</tr>" for row in body)
            heads = "".join(f"<th>{inline(cell)}</th>" for cell in header)
            blocks.append(f"<table><thead><tr>{heads}</tr></thead><tbody>{rows}</tbody></table>")
            continue
        if line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            blocks.append(f"<h{level + 1}>{inline(line[level:].strip())}</h{level + 1}>")
        elif line.startswith("- "):
            items = []
            while index < len(lines) and lines[index].startswith("- "):
                items.append(f"<li>{inline(lines[index][2:])}</li>")
                index += 1
            blocks.append(f"<ul>{''.join(items)}</ul>")
            continue
        elif line.strip():
            blocks.append(f"<p>{inline(line)}</p>")
        index += 1
    return "\n".join(blocks)


_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:auto;padding:1em}"
    "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:0.25em 0.6em;text-align:right}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%}pre{background:#f4f4f4;padding:0.6em}"
)


def _index_html(
    study: dict[str, Any], markdown: str, images: dict[str, list[tuple[str, str]]], n_results: int, n_jobs: int
) -> str:
    import yaml

    title = html.escape(f"Consistency study {study['name']}")
    spec = {key: value for key, value in study.items() if key != "jobs"}
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{title}</h1><p>{html.escape(study.get('description', ''))}</p>",
        f"<p>{n_results} of {n_jobs} jobs have results.</p>",
        "<p><a href='summary.md'>summary.md</a> · <a href='summary.csv'>summary.csv</a> · "
        "<a href='pairs.csv'>pairs.csv</a></p>",
        markdown_to_html(markdown),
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
