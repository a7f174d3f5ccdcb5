"""Practical consistency: the metrics, studies over train x test grids, their backends and reports."""

from sb3_meta.consistency.backends import LocalBackend, RayBackend, StudyError, run_study
from sb3_meta.consistency.jobs import Condition, Job, ResultStore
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
from sb3_meta.consistency.report import write_report
from sb3_meta.consistency.spec import StudySpec

__all__ = [
    "Condition",
    "Job",
    "LearningCurve",
    "LocalBackend",
    "RayBackend",
    "ResultStore",
    "StudyError",
    "StudySpec",
    "Summary",
    "consistency_rate",
    "consistency_score",
    "peak_return",
    "run_study",
    "smooth",
    "summarize",
    "time_to_peak",
    "write_report",
]
