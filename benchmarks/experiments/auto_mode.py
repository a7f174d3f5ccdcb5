"""
``adapt_ood(mode="auto")`` on a navigation grid: does the OOD detector switch to gradient adaptation on tasks outside
the meta-training distribution, and stay in context on tasks inside it? Prints one table row per algorithm.

Each algorithm (its rl-zoo entry, VariBAD with the ELBO subsampled 50 x 50 as ``studies/navigation-quick.yml``) is
meta-trained on dense PointNav's ``--train`` quarter for ``--meta-train`` frames (the final model), then calibrated
(``calibrate_ood``: ``--calibration-tasks`` held-in tasks, ``--max-trials`` trials, false-alarm rate ``--alpha``).

- Detection: the in-context phase alone (``sb3_meta.adaptation.detect``) on ``--detect-tasks`` fresh tasks of the
  training quarter (in distribution: the false-alarm rate) and as many of each other quarter (OOD: the detection rate,
  and the trials until the switch).
- Scores: on one task of each quarter, ``in_context``, ``gradient`` and ``auto`` for ``--budget`` frames, each from the
  meta-trained checkpoint, and the expert baseline (``train_baseline("expert", ...)``: a fresh model trained on the
  task for the same budget), with the same seed and evaluation seed; the consistency score
  (``sb3_meta.metrics.consistency.consistency_score``) of each against the expert. The goals: auto within 0.05 of
  gradient on the OOD pairs and within 0.05 of in_context on the in-distribution pair (means over pairs).

    python benchmarks/experiments/auto_mode.py [--algorithms rl2 varibad maml] [--meta-train 3e5] [--budget 1e5]
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from sb3_meta.adaptation import adapt_ood, detect, train_baseline
from sb3_meta.common.presets import ZOO_CONFIG_DIR, algorithm_class, load_zoo_hyperparams, make_env, make_model
from sb3_meta.consistency.report.figures import adaptation_figure
from sb3_meta.envs import NAVIGATION_SPLITS, make_meta_vec_env
from sb3_meta.metrics import consistency_score

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

ENV_ID = "sb3_meta/PointNav-v0"
#: VariBAD's ELBO as in the quick navigation study: 50 terms of 50 decoded steps per trial.
OVERRIDES: dict[str, dict[str, Any]] = {"varibad": {"elbo_terms": 50, "decode_steps": 50}}
MODES = ("in_context", "gradient", "auto")


def number(text: str) -> int:
    return int(float(text))


def hyperparams_of(algorithm: str) -> dict[str, Any]:
    zoo = ZOO_CONFIG_DIR / f"{algorithm}.yml"
    return {**load_zoo_hyperparams(zoo, ENV_ID), **OVERRIDES.get(algorithm, {})}


def tasks_of(split: str, count: int, seed: int) -> list[list[float]]:
    space = make_meta_vec_env(ENV_ID, split=split, n_envs=1).get_attr("task_space", indices=[0])[0]
    rng = np.random.default_rng(seed)
    return [[float(x) for x in space.sample(rng)] for _ in range(count)]


def load_copy(algorithm: str, checkpoint: bytes, env: Any) -> Any:
    return algorithm_class(algorithm).load(io.BytesIO(checkpoint), env=env)


def run_algorithm(algorithm: str, args: argparse.Namespace) -> dict[str, Any]:
    started = time.perf_counter()
    hyperparams = hyperparams_of(algorithm)
    model = make_model(algorithm, hyperparams, make_env(hyperparams, ENV_ID, args.train, args.seed), args.seed)
    model.learn(args.meta_train)
    model.calibrate_ood(
        n_tasks=args.calibration_tasks, max_trials=args.max_trials, false_alarm_rate=args.alpha, seed=args.seed
    )
    buffer = io.BytesIO()
    model.save(buffer)
    checkpoint = buffer.getvalue()
    trained_s = time.perf_counter() - started

    others = [split for split in NAVIGATION_SPLITS if split not in (args.train, "all")]
    detections: dict[bool, list[Any]] = {False: [], True: []}
    for offset, split in enumerate([args.train, *others]):
        for index, task in enumerate(tasks_of(split, args.detect_tasks, args.seed + 1000 + offset)):
            env = make_env(hyperparams, ENV_ID, split, args.seed, task)
            detections[split != args.train].append(detect(model, env, seed=args.seed + 2000 + index))

    if args.verbose:
        for ood, found in detections.items():
            trials = [d.switch_trial for d in found]
            print(f"  {algorithm} {'OOD' if ood else 'ID'} switch trials: {trials}", flush=True)
    scores: dict[bool, dict[str, list[float]]] = {False: {m: [] for m in MODES}, True: {m: [] for m in MODES}}
    options = {"eval_freq": max(1, args.budget // args.evaluations), "n_eval_trials": args.eval_trials}
    for offset, split in enumerate([args.train, *others]):
        task = tasks_of(split, 1, args.seed + 3000 + offset)[0]
        env = make_env(hyperparams, ENV_ID, split, args.seed, task)
        expert = train_baseline(
            "expert", make_model(algorithm, hyperparams, env, args.seed), env, args.budget, seed=args.seed, **options
        )
        init = expert.curve.returns[0]
        results = {}
        for mode in MODES:
            env = make_env(hyperparams, ENV_ID, split, args.seed, task)
            result = adapt_ood(load_copy(algorithm, checkpoint, env), env, mode, args.budget, seed=args.seed, **options)
            scores[split != args.train][mode].append(consistency_score(result.curve, expert.curve, init))
            results[mode] = result
            if args.verbose:
                print(f"  {algorithm} {args.train}->{split} {mode}: final {result.final_return:.1f}", flush=True)
        if args.plots:
            title = f"{algorithm}, {args.train} -> {split} (goal {task[0]:.2f}, {task[1]:.2f})"
            adaptation_figure(args.plots / f"{algorithm}-{args.train}-{split}.png", results, expert, title)
    switch_trials = [d.switch_trial for d in detections[True] if d.switched]
    return {
        "algorithm": algorithm,
        "detection": np.mean([d.switched for d in detections[True]]),
        "n_ood": len(detections[True]),
        "false_alarm": np.mean([d.switched for d in detections[False]]),
        "n_id": len(detections[False]),
        "trials": float(np.mean(switch_trials)) if switch_trials else float("nan"),
        "scores": {ood: {m: float(np.mean(v)) for m, v in by_mode.items()} for ood, by_mode in scores.items()},
        "minutes": (time.perf_counter() - started) / 60,
        "train_minutes": trained_s / 60,
    }


def table(rows: list[dict[str, Any]]) -> str:
    header = ["algorithm", "detection (OOD)", "false alarms (ID)", "trials to switch"]
    header += ["OOD: auto / in_context / gradient", "ID: auto / in_context / gradient", "goals (OOD, ID)", "minutes"]
    cells = []
    for row in rows:
        ood, held_in = row["scores"][True], row["scores"][False]
        goals = (abs(ood["auto"] - ood["gradient"]) <= 0.05, abs(held_in["auto"] - held_in["in_context"]) <= 0.05)
        scores = [
            " / ".join(f"{side[mode]:.2f}" for mode in ("auto", "in_context", "gradient")) for side in (ood, held_in)
        ]
        detection = [f"{row['detection']:.2f} (n={row['n_ood']})", f"{row['false_alarm']:.2f} (n={row['n_id']})"]
        met = ", ".join("met" if goal else "missed" for goal in goals)
        cells.append([row["algorithm"], *detection, f"{row['trials']:.1f}", *scores, met, f"{row['minutes']:.1f}"])
    return markdown_table(header, cells)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algorithms", nargs="+", default=["rl2", "varibad", "maml"])
    parser.add_argument("--train", default="right", help="the meta-training quarter")
    parser.add_argument("--meta-train", type=number, default=300_000, help="meta-training frames")
    parser.add_argument("--budget", type=number, default=100_000, help="adaptation frames")
    parser.add_argument("--evaluations", type=int, default=10, help="evaluations along each curve")
    parser.add_argument("--eval-trials", type=int, default=10)
    parser.add_argument("--calibration-tasks", type=int, default=20)
    parser.add_argument("--max-trials", type=int, default=5)
    parser.add_argument("--alpha", type=float, default=0.05, help="the false-alarm rate of the calibration")
    parser.add_argument("--detect-tasks", type=int, default=8, help="detection tasks per quarter")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--plots", type=Path, help="draw each pair's curves (auto's switch marked) into this folder")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    rows = []
    for algorithm in args.algorithms:
        rows.append(run_algorithm(algorithm, args))
        print(f"{algorithm}: {rows[-1]['minutes']:.1f} min (meta-training {rows[-1]['train_minutes']:.1f})", flush=True)
    print(table(rows))


if __name__ == "__main__":
    main()
