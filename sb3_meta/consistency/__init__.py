"""Practical consistency: the metrics, train x test studies, their backends and reports, distribution shift."""

from __future__ import annotations

import importlib
from typing import Any

#: Each name this package exports and its module, imported when first used: the metrics need numpy alone, the
#: studies and reports load the algorithms, Ray and matplotlib.
_EXPORTS = {
    "Condition": "sb3_meta.consistency.jobs",
    "ELBOShift": "sb3_meta.consistency.shift",
    "Job": "sb3_meta.consistency.jobs",
    "LearningCurve": "sb3_meta.consistency.metrics",
    "LocalBackend": "sb3_meta.consistency.backends",
    "RayBackend": "sb3_meta.consistency.backends",
    "ResultStore": "sb3_meta.consistency.jobs",
    "StudyError": "sb3_meta.consistency.backends",
    "StudySpec": "sb3_meta.consistency.spec",
    "Summary": "sb3_meta.consistency.metrics",
    "TaskShift": "sb3_meta.consistency.shift",
    "consistency_rate": "sb3_meta.consistency.metrics",
    "consistency_score": "sb3_meta.consistency.metrics",
    "elbo_shifts": "sb3_meta.consistency.shift",
    "peak_return": "sb3_meta.consistency.metrics",
    "run_study": "sb3_meta.consistency.backends",
    "smooth": "sb3_meta.consistency.metrics",
    "spearman": "sb3_meta.consistency.shift",
    "summarize": "sb3_meta.consistency.metrics",
    "task_shift": "sb3_meta.consistency.shift",
    "time_to_peak": "sb3_meta.consistency.metrics",
    "write_report": "sb3_meta.consistency.report",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
