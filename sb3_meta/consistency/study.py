"""
Consistency studies: the paper's protocol (section 3.2) over a train x test grid, as a graph of resumable jobs.

A study spec (YAML, ``studies/*.yml``) names the train and test task distributions ("conditions": an env id and a
split), the algorithms and their adaptation modes, the seeds, the frame budgets and the hyper-parameters (rl-zoo
format files, ``zoo_configs/``). It expands to four kinds of jobs:

- ``meta_train``: algorithm x train condition x seed; keeps the best checkpoint.
- ``expert``: a freshly initialised model trained (``mode="gradient"``) on one test task, per algorithm x test task x
  seed; the single-task baseline. Its first evaluation (frame 0, untrained policy) is the task's ``R_init``.
- ``scratch``: a freshly initialised model meta-trained (``mode="cmt"``) on a test condition, per algorithm x test
  condition x seed; the multi-task baseline, and its ``R_init``.
- ``adapt``: algorithm x mode x train x test (x test task for the single-task modes) x seed, after its ``meta_train``.

Each job's result is a JSON file under the study folder, named after the job and keyed by a hash of its whole
configuration (budgets and hyper-parameters included), written atomically (a temporary file renamed into place), so a
result file exists only once its job has finished. Running a study again skips every job whose result exists; a killed
study resumes where it stopped, and a changed setting makes new jobs instead of reusing stale results.

The jobs run through a backend (``sb3_meta.consistency.backends``): a local process pool, or Ray.

The pieces, each in its module and all importable from here:

- ``sb3_meta.consistency.spec``: ``StudySpec`` (parsing, validation, the job graph ``jobs()``) and ``AlgorithmSpec``;
- ``sb3_meta.consistency.jobs``: ``Condition``, ``Job``, ``ResultStore``, ``run_job`` and ``execute_job``;
- ``sb3_meta.consistency.zoo``: rl-zoo entries made into models and envs (``load_zoo_hyperparams``, ``make_model``,
  ``make_env``, ``parse_policy_kwargs``, ``algorithm_class``);
- ``sb3_meta.registry``: the algorithms, their modes and the envs a spec may name.
"""

from sb3_meta.common.presets import load_zoo_hyperparams, parse_policy_kwargs
from sb3_meta.consistency.jobs import JOB_KINDS, Condition, Job, JobFunction, ResultStore, execute_job, run_job
from sb3_meta.consistency.spec import AlgorithmSpec, StudySpec
from sb3_meta.consistency.zoo import algorithm_class, make_env, make_model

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
