"""
Meta-World's success count against the per-env count, on a meta-trained checkpoint: its meta-learning evaluation
(``evaluate_metaworld``: 10 adaptation and 3 evaluation episodes per env by default, Meta-World 3.1.1's) on the
benchmark's train and test goals, with the success as the evaluator counts it (the first 3 evaluation episodes to end
under each task name) and per env (every env's own 3), and the mean return both ways.

    python benchmarks/experiments/metaworld_counts.py results/metaworld-ml1/checkpoints/CHECKPOINT.zip \\
        [--benchmark reach-v3] [--num-evals 10] [--meta-batch-size 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch as th

from sb3_meta.adaptation.metaworld_evaluator import (
    ADAPTATION_EPISODES,
    EVALUATION_EPISODES,
    NUM_EVALS,
    evaluate_metaworld,
    metaworld_agent,
    metaworld_eval_envs,
)
from sb3_meta.common.checkpoints import checkpoint_algorithm
from sb3_meta.common.presets import algorithm_class
from sb3_meta.registry import ALGORITHMS

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path, help="an sb3-meta checkpoint meta-trained on Meta-World")
    parser.add_argument("--benchmark", default="reach-v3", help="an ML1 task family, or ML10")
    parser.add_argument("--splits", nargs="+", default=["train", "test"], choices=["train", "test"])
    parser.add_argument("--num-evals", type=int, default=NUM_EVALS)
    parser.add_argument("--adaptation-episodes", type=int, default=ADAPTATION_EPISODES)
    parser.add_argument("--evaluation-episodes", type=int, default=EVALUATION_EPISODES)
    parser.add_argument("--meta-batch-size", type=int, default=10, help="envs (tasks evaluated at once)")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="default: Meta-World's 500")
    args = parser.parse_args()
    th.set_num_threads(1)
    saved_by = checkpoint_algorithm(args.checkpoint)
    name = next(name for name in ALGORITHMS if algorithm_class(name).__name__ == saved_by)
    model = algorithm_class(name).load(args.checkpoint)
    options = {} if args.max_episode_steps is None else {"max_episode_steps": args.max_episode_steps}
    rows = []
    for split in args.splits:
        envs = metaworld_eval_envs(model, args.benchmark, split=split, meta_batch_size=args.meta_batch_size, **options)
        start = time.perf_counter()
        result = evaluate_metaworld(
            metaworld_agent(model, envs.num_envs),
            envs,
            num_evals=args.num_evals,
            adaptation_episodes=args.adaptation_episodes,
            evaluation_episodes=args.evaluation_episodes,
        )
        seconds = time.perf_counter() - start
        envs.close()
        rows.append(
            [
                split,
                f"{result.success:.2f}",
                f"{result.corrected_success:.2f}",
                f"{result.mean_return:.0f}",
                f"{result.corrected_return:.0f}",
                f"{seconds:.0f}",
            ]
        )
    protocol = f"{args.adaptation_episodes} + {args.evaluation_episodes} episodes, {args.num_evals} evaluations"
    print(f"\n{saved_by} on {args.benchmark} ({protocol}, {args.meta_batch_size} envs): {args.checkpoint.name}\n")
    header = ["goals", "success (Meta-World's count)", "success (per env)", "return (Meta-World's)", "return (per env)"]
    print(markdown_table([*header, "seconds"], rows))


if __name__ == "__main__":
    main()
