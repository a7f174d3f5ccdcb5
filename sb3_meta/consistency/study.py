"""Consistency studies: the paper's protocol (section 3.2) over a train x test grid, as a graph of resumable jobs."""

from sb3_meta.common.presets import algorithm_class, load_zoo_hyperparams, make_env, make_model, parse_policy_kwargs
from sb3_meta.consistency.jobs import JOB_KINDS, Condition, Job, JobFunction, ResultStore, execute_job, run_job
from sb3_meta.consistency.spec import AlgorithmSpec, StudySpec

__all__ = [
    "JOB_KINDS",
    "AlgorithmSpec",
    "Condition",
    "Job",
    "JobFunction",
    "ResultStore",
    "StudySpec",
    "algorithm_class",
    "execute_job",
    "load_zoo_hyperparams",
    "make_env",
    "make_model",
    "parse_policy_kwargs",
    "run_job",
]
