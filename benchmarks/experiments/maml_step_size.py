"""
MAML's gradient adaptation over a long budget at several inner step sizes: does repeated inner-loop REINFORCE stay
stable? Prints, per step size, the training return, the policy's log standard deviation and the norm of its
parameters along the run.

A MAML model with its dense-navigation preset (untrained, as the expert baseline starts, or meta-trained for
``--meta-train`` frames on ``--train``) adapts by ``gradient`` (``adaptation_learn``: the inner REINFORCE step
repeated on one goal, ``fast_batch_size`` episodes per step) for ``--frames`` frames at each ``--step-sizes`` value
(the paper tuned MAML's inner step size in {0.1, 0.05, 0.02, 0.01}). Plain SGD on REINFORCE shrinks the standard
deviation, and the gradient grows as ``1 / std^2``: a step size too large for the budget diverges late.

    python benchmarks/experiments/maml_step_size.py [--frames 1.5e6] [--step-sizes 0.1 0.05 0.02] [--goal 0 -1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.maml import MAML

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

ENV_ID = "sb3_meta/PointNav-v0"


class Probe(BaseCallback):
    """
    Records, before each inner step, the frames, the previous step's training return (``rollout/adaptation_return``;
    NaN right after the logger's dump, which clears it), the mean log_std and the parameter norm.
    """

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float, float, float]] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        log_std = float(self.model.policy.log_std.detach().mean())
        norm = float(th.cat([p.detach().reshape(-1) for p in self.model.policy.parameters()]).norm())
        mean_return = float(self.model.logger.name_to_value.get("rollout/adaptation_return", float("nan")))
        self.rows.append((self.model.num_timesteps, mean_return, log_std, norm))


def run(step_size: float, args: argparse.Namespace) -> list[tuple[int, float, float, float]]:
    """:return: the probe's rows of one gradient adaptation at ``step_size``"""
    train_env = make_meta_vec_env(ENV_ID, split=args.train, n_envs=100, seed=args.seed)
    model = MAML.from_preset(ENV_ID, env=train_env, seed=args.seed)
    if args.meta_train:
        model.learn(int(args.meta_train))
    model.fast_lr = step_size
    model.prepare_adaptation(make_meta_vec_env(ENV_ID, task=args.goal, n_envs=10, seed=args.seed), "gradient")
    probe = Probe()
    model.adaptation_learn(int(args.frames), [probe], False, "gradient")
    return probe.rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=float, default=1.5e6, help="gradient-adaptation frames per step size")
    parser.add_argument("--step-sizes", type=float, nargs="+", default=[0.1, 0.05, 0.02])
    parser.add_argument("--goal", type=float, nargs=2, default=[0.0, -1.0], help="the adaptation task")
    parser.add_argument("--meta-train", type=float, default=0, help="meta-training frames first (0: untrained)")
    parser.add_argument("--train", default="bottom", help="the meta-training quarter")
    parser.add_argument("--points", type=int, default=10, help="rows of the table per step size")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    cells = []
    for step_size in args.step_sizes:
        start = time.perf_counter()
        rows = run(step_size, args)
        # Each row: the mean training return of the episodes since the previous row shown.
        chunks = np.array_split(np.arange(1, len(rows)), min(args.points, max(1, len(rows) - 1)))
        for chunk in chunks:
            frames, _, log_std, norm = rows[chunk[-1]]
            returns = [rows[i][1] for i in chunk if not np.isnan(rows[i][1])]
            mean_return = f"{np.mean(returns):.1f}" if returns else "n/a"
            cells.append([step_size, f"{frames / 1e6:.2f}M", mean_return, f"{log_std:.2f}", f"{norm:.1f}"])
        print(f"step size {step_size}: {(time.perf_counter() - start) / 60:.1f} min", flush=True)
    print(f"MAML gradient adaptation on goal {args.goal}, {'untrained' if not args.meta_train else 'meta-trained'}")
    header = ["step size", "frames", "training return", "mean log_std", "parameter norm"]
    print(markdown_table(header, cells))


if __name__ == "__main__":
    main()
