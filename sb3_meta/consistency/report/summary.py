"""The paper's summary of a study (its Tables 1 and 2): per method, the aggregates of score and rate over OOD pairs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from sb3_meta.consistency.report.values import (
    METRICS,
    PairValue,
    method_name,
    paired_matrices,
    setting_of,
    value_matrix,
)
from sb3_meta.metrics import Improvement, aggregate, probability_of_improvement
from sb3_meta.metrics.aggregates import N_RESAMPLES
from sb3_meta.registry import algorithm_entry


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
    #: pair values (pairs x seeds) with no result yet, in a report written before the study ended: a pair missing in
    #: one seed is left out of the means, which take the ``n_pairs_in_means`` pairs that every seed has
    n_missing: int = 0
    n_pairs_in_means: int = 0

    @property
    def method(self) -> str:
        return method_name(self.algorithm, self.mode)


def summary_rows(
    values: Sequence[PairValue], order: Sequence[tuple[str, str]], resamples: int = N_RESAMPLES
) -> list[SummaryRow]:
    """
    The paper's summary (Tables 1 and 2): the mean over OOD pairs and seeds, and the interquartile mean, with rliable's
    stratified-bootstrap confidence intervals over seeds (``sb3_meta.metrics.aggregates``). The aggregates leave
    out undefined values (counted in ``n_undefined``), the rates of flagged pairs (all flagged pair values are counted
    in ``n_flagged``, whose scores stay in), and both metrics of pairs whose meta-training learnt nothing (counted in
    ``n_meta_learnt_nothing``, apart from the other two counts): a pair with such a value in one seed is left out.

    :param values: the pair values
    :param order: (algorithm, mode) in the order of the table's rows
    :param resamples: bootstrap resamples of the intervals
    """
    rows = []
    for algorithm, mode in order:
        ood = [v for v in values if v.algorithm == algorithm and v.mode == mode and v.ood]
        n_untrained = sum(v.meta_learnt_nothing for v in ood)
        n_flagged = sum(v.flagged and not v.meta_learnt_nothing for v in ood)
        n_pairs = len({(v.train, v.test) for v in ood})
        n_missing = len({v.seed for v in ood}) * n_pairs - len({(v.seed, v.train, v.test) for v in ood})
        for metric in METRICS:
            if metric == "rate" and mode == "in_context":
                continue
            n_undefined = sum(math.isnan(getattr(v, metric)) and not v.meta_learnt_nothing for v in ood)
            result = aggregate(value_matrix(ood, metric), resamples=resamples)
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
                    n_missing,
                    result.n_pairs,
                )
            )
    return rows


def ood_values(values: Sequence[PairValue]) -> dict[tuple[str, str], list[PairValue]]:
    """:return: per (algorithm, mode), its out-of-distribution pair values"""
    grouped: dict[tuple[str, str], list[PairValue]] = {}
    for value in values:
        if value.ood:
            grouped.setdefault((value.algorithm, value.mode), []).append(value)
    return grouped


def improvements(
    values: Sequence[PairValue], order: Sequence[tuple[str, str]], resamples: int = N_RESAMPLES
) -> list[tuple[str, Improvement]]:
    """
    Does gradient adaptation improve on in-context adaptation? Per algorithm with both modes among the rows of
    ``order`` (not MAML's when its frozen evaluation is no row), rliable's probability that its GA scores above its
    in-context adaptation on the OOD pairs both have.

    :param values: the pair values
    :param order: (algorithm, mode) in the order of the table's rows
    :param resamples: bootstrap resamples of the intervals
    :return: (the algorithm's display name, the ``Improvement``)
    """
    ood = ood_values(values)
    return [
        (
            algorithm_entry(algorithm).display_name,
            probability_of_improvement(
                *paired_matrices(ood[algorithm, "gradient"], ood[algorithm, "in_context"], "score"),
                resamples=resamples,
            ),
        )
        for algorithm in dict.fromkeys(algorithm for algorithm, _ in order)
        if all((algorithm, mode) in ood and (algorithm, mode) in order for mode in ("gradient", "in_context"))
    ]
