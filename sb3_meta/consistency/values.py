"""``PairValue``: the consistency of one method on one train -> test pair for one seed, as reports aggregate it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sb3_meta.consistency.jobs import Condition


@dataclass(frozen=True)
class PairValue:
    """The consistency of one algorithm x mode on one train -> test pair for one seed (mean over its test tasks)."""

    algorithm: str
    mode: str
    train: Condition
    test: Condition
    seed: int
    score: float
    rate: float
    adapted_return: float
    baseline_return: float
    init_return: float
    n_tasks: int
    never_above_init: bool
    fast_without_gain: bool
    meta_learnt_nothing: bool = False

    @property
    def ood(self) -> bool:
        """Whether the pair is out of distribution (train and test conditions differ)."""
        return self.train != self.test

    @property
    def flagged(self) -> bool:
        """Whether one of the pair's test tasks is flagged (``FLAGS``)."""
        return self.never_above_init or self.fast_without_gain

    def averaged(self, metric: str) -> float:
        """
        The metric as the means take it: NaN (left out) for the rate of a flagged pair, and for both metrics of a pair
        whose meta-training learnt nothing.
        """
        if self.meta_learnt_nothing or (metric == "rate" and self.flagged):
            return math.nan
        return getattr(self, metric)
