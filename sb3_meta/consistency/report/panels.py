"""The report's figure panels: per method, the heatmap grids, adaptation curves, shift scatters and trajectories."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np

from sb3_meta.consistency.report.figures import CurvePanel, CurveSet, ShiftPanel, ShiftSeries, TrajectoryPanel
from sb3_meta.consistency.report.render import format_value
from sb3_meta.consistency.report.shifts import PLOTTED_SHIFTS, SHIFT_MEASURES, shift_points
from sb3_meta.consistency.report.values import METRICS, PairValue, baseline_curves, baseline_key, method_name, nanmean
from sb3_meta.consistency.shift.measures import spearman
from sb3_meta.consistency.study.jobs import Condition, Job
from sb3_meta.envs.tasks import Arc
from sb3_meta.registry import SINGLE_TASK_MODES


def heatmap_grid(
    values: Sequence[PairValue], metric: str, train: Sequence[Condition], test: Sequence[Condition]
) -> tuple[np.ndarray, np.ndarray]:
    """
    :param values: one method's pair values
    :param metric: ``"score"`` or ``"rate"``
    :param train: the rows' conditions
    :param test: the columns' conditions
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
            grid[i, j] = nanmean([value.averaged(metric) for value in cell])
            marks[i, j] = "*" * any(value.flagged for value in cell) + "†" * any(v.meta_learnt_nothing for v in cell)
    return grid, marks


def curve_panels(records: list[tuple[Job, dict]], algorithm: str, mode: str, layout: dict) -> list[list[CurvePanel]]:
    """
    Per train -> test pair: adapted curves of all seeds and test tasks, their baselines and the in-context level.

    :param records: (job, result) of the study
    :param algorithm: the algorithm
    :param mode: its adaptation mode
    :param layout: the grid: ``train`` and ``test`` conditions, ``with_env`` (labels name the env)
    """
    train, test, with_env = layout["train"], layout["test"], layout["with_env"]
    baselines = baseline_curves(records)[0]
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
        baseline = baselines.get(baseline_key(job))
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


def shift_panels(
    values: Sequence[PairValue],
    shifts: dict[tuple[Condition, Condition, int], dict[str, float]],
    algorithm: str,
    modes: Sequence[str],
) -> list[list[ShiftPanel]]:
    """
    Score (top) and rate (bottom) against each plotted shift measure with a defined value (columns), a series per
    mode labelled with its rank correlation; no panel when no measure is defined (no OOD pair of the same env, no
    VariBAD checkpoint).

    :param values: the pair values
    :param shifts: the shift measures per pair and seed (``pair_shifts.pair_shifts``)
    :param algorithm: the algorithm
    :param modes: its modes, a series each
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
                label = f"{method_name(algorithm, mode)}: rho {format_value(correlation.rho)}, n {correlation.n}"
                series.append(ShiftSeries(method_name(algorithm, mode), label, shift, metrics))
            row.append(ShiftPanel(SHIFT_MEASURES[measure], metric, series))
        panels.append(row)
    return panels if measures else []


def _arc(condition: Condition) -> tuple[float, float] | None:
    space = condition.task_space()
    return (space.low, space.high) if isinstance(space, Arc) else None


def trajectory_panels(records: list[tuple[Job, dict]], algorithm: str, layout: dict) -> list[list[TrajectoryPanel]]:
    """
    Per train -> test pair, on its first test task and the first seed: the last episode of a trial of the frozen agent
    in context, of the agent after gradient adaptation and of the expert (the jobs' ``paths``).

    :param records: (job, result) of the study
    :param algorithm: the algorithm
    :param layout: the grid: ``train`` and ``test`` conditions, ``with_env`` (labels name the env)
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
