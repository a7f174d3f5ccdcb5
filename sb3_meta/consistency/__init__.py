"""Practical consistency: the metrics, train x test studies, their backends and reports, distribution shift."""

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
from sb3_meta.consistency.shift import ELBOShift, TaskShift, elbo_shifts, spearman, task_shift
from sb3_meta.consistency.spec import StudySpec

__all__ = [
    "Condition",
    "ELBOShift",
    "Job",
    "LearningCurve",
    "LocalBackend",
    "RayBackend",
    "ResultStore",
    "StudyError",
    "StudySpec",
    "Summary",
    "TaskShift",
    "consistency_rate",
    "consistency_score",
    "elbo_shifts",
    "peak_return",
    "run_study",
    "smooth",
    "spearman",
    "summarize",
    "task_shift",
    "time_to_peak",
    "write_report",
]
