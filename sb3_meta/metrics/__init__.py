"""
The paper's metrics as functions of learning curves and arrays: consistency score and rate, their flags and
aggregates over seeds x pairs. They import numpy alone (rliable when an interval is asked for), without torch or SB3.
"""

from sb3_meta.metrics.aggregates import (
    Aggregate,
    Improvement,
    aggregate,
    complete_pairs,
    performance_profile,
    probability_of_improvement,
)
from sb3_meta.metrics.consistency import (
    Summary,
    consistency_rate,
    consistency_score,
    fast_without_gain,
    improvement_noise,
    learnt_nothing,
    never_above_init,
    peak_return,
    smooth,
    summarize,
    time_to_peak,
)
from sb3_meta.metrics.curves import LearningCurve, within_noise

__all__ = [
    "Aggregate",
    "Improvement",
    "LearningCurve",
    "Summary",
    "aggregate",
    "complete_pairs",
    "consistency_rate",
    "consistency_score",
    "fast_without_gain",
    "improvement_noise",
    "learnt_nothing",
    "never_above_init",
    "peak_return",
    "performance_profile",
    "probability_of_improvement",
    "smooth",
    "summarize",
    "time_to_peak",
    "within_noise",
]
