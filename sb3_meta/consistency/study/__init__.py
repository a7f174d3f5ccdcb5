"""
Consistency studies: the paper's protocol (section 3.2) over a train x test grid, as a graph of resumable jobs. The
spec (``spec``), the jobs, their result store and the running of one (``jobs``), the scheduler with its lock and the
backends (``backends``), and the cost estimate (``estimate``).
"""

from __future__ import annotations

import importlib
from typing import Any

#: Each name this package exports and its module, imported when first used (the jobs load the algorithms).
_EXPORTS = {
    "JOB_KINDS": "sb3_meta.consistency.study.jobs",
    "AlgorithmSpec": "sb3_meta.consistency.study.spec",
    "Condition": "sb3_meta.consistency.study.jobs",
    "Job": "sb3_meta.consistency.study.jobs",
    "JobFunction": "sb3_meta.consistency.study.jobs",
    "ResultStore": "sb3_meta.consistency.study.jobs",
    "StudyError": "sb3_meta.consistency.study.backends",
    "StudySpec": "sb3_meta.consistency.study.spec",
    "estimate_study": "sb3_meta.consistency.study.estimate",
    "execute_job": "sb3_meta.consistency.study.jobs",
    "run_job": "sb3_meta.consistency.study.jobs",
    "run_study": "sb3_meta.consistency.study.backends",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
