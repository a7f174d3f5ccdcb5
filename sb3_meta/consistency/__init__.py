"""Practical consistency: the metrics, and (built on them) studies over train x test grids and their reports."""

from sb3_meta.consistency.metrics import (
    LearningCurve,
    Summary,
    consistency_rate,
    consistency_score,
    peak_return,
    smooth,
    summarize,
    time_to_peak,
)

__all__ = [
    "LearningCurve",
    "Summary",
    "consistency_rate",
    "consistency_score",
    "peak_return",
    "smooth",
    "summarize",
    "time_to_peak",
]
