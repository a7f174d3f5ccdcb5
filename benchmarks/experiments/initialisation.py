"""
The untrained return (a consistency score's ``R_init``) of RL² and VariBAD on every test task of a study, under each
weight initialisation of their policies: SB3's orthogonal one and the VariBAD reference code's ``normc``.

Each model is built as the study's expert job builds it (its preset, its test task, its seed) and evaluated frozen
as the expert's curve is at frame 0, so that the ``orthogonal`` column reproduces the committed experts' ``R_init``
where the study ran with it. Prints one table per algorithm: the return per test split and seed, then the mean,
minimum and maximum over seeds.

    python benchmarks/experiments/initialisation.py [--spec studies/navigation.yml] [--seeds 0 1 2] [--eval-trials 20]
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_meta.adaptation import adapt_ood
from sb3_meta.common.presets import make_env, make_model, parse_policy_kwargs
from sb3_meta.consistency.study.spec import StudySpec

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

INITIALISATIONS = ("orthogonal", "normc")


def with_init(hyperparams: dict[str, Any], init: str) -> dict[str, Any]:
    """:return: a copy of an rl-zoo entry whose policy is initialised by ``init``"""
    hyperparams = copy.deepcopy(hyperparams)
    policy_kwargs = hyperparams.get("policy_kwargs") or {}
    if isinstance(policy_kwargs, str):
        policy_kwargs = parse_policy_kwargs(policy_kwargs)
    hyperparams["policy_kwargs"] = {**policy_kwargs, "init": init}
    return hyperparams


def untrained_return(spec: StudySpec, algorithm: str, init: str, seed: int, split_index: int) -> float:
    """:return: the frame-0 evaluation return of the expert job's untrained model on one test task"""
    entry = spec.algorithm(algorithm)
    condition = spec.test[split_index]
    task = spec.test_tasks(condition)[0]
    hyperparams = with_init(entry.hyperparams[condition.env_id], init)
    env = make_env(hyperparams, condition.env_id, condition.split, seed, task, spec.pad_to)
    model = make_model(algorithm, hyperparams, env, seed)
    eval_freq = max(1, entry.adaptation_budget // spec.n_evaluations)
    # In context a model is only evaluated: the curve's one point is the evaluation the expert makes at frame 0.
    result = adapt_ood(model, env, "in_context", eval_freq, n_eval_trials=spec.n_eval_trials, seed=seed)
    env.close()
    return float(result.curve.returns[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--spec", default="studies/navigation.yml")
    parser.add_argument("--algorithms", nargs="+", default=["rl2", "varibad"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--eval-trials", type=int, default=None, help="trials per evaluation (default: the spec's)")
    args = parser.parse_args()
    th.set_num_threads(1)
    spec = StudySpec.from_yaml(args.spec)
    if args.eval_trials is not None:
        spec = dataclasses.replace(spec, n_eval_trials=args.eval_trials)
    for algorithm in args.algorithms:
        rows = []
        for index, condition in enumerate(spec.test):
            for init in INITIALISATIONS:
                returns = [untrained_return(spec, algorithm, init, seed, index) for seed in args.seeds]
                cells = [f"{value:.1f}" for value in returns]
                rows.append([condition.split, init, *cells, f"{np.mean(returns):.1f}", f"{min(returns):.1f}"])
                rows[-1].append(f"{max(returns):.1f}")
                print(f"{algorithm} {condition.split} {init}: {' '.join(cells)}", file=sys.stderr, flush=True)
        header = ["test split", "init", *(f"seed {seed}" for seed in args.seeds), "mean", "min", "max"]
        print(f"\n{algorithm}: untrained return per episode ({spec.n_eval_trials} trials, {spec.name}'s test tasks)\n")
        print(markdown_table(header, rows))


if __name__ == "__main__":
    main()
