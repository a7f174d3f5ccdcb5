"""
Do ``ExplorationReset`` and ``NoveltyBonus`` (``sb3_meta.adaptation.exploration``) make gradient adaptation find a
sparse reward that it misses without them? The paper's failure case: sparse navigation meta-trained on one quarter of
the goal circle and adapted, by gradient (GA), to goals of the opposite quarter, where the meta-trained policy never
walks.

Each algorithm (RL², VariBAD, MAML) is meta-trained on ``--train-split`` with its preset (``zoo_configs/``; VariBAD
with the 50 x 50 ELBO of ``studies/navigation-quick.yml``) and its best checkpoint is kept under ``--out``. On each of
``--tasks`` goals of ``--test-split`` it is then adapted with GA for ``--adapt-frames`` frames four times: without an
option, with ``ExplorationReset`` without and with its ``action_net`` reset, and with ``NoveltyBonus``; and an expert
(``train_baseline("expert", ...)``: the same algorithm from scratch on that goal, the same budget) gives the
consistency score's baseline. With ``ExplorationReset``: the policy's log-std reset to its initial value for every
algorithm, and for RL² and VariBAD the entropy coefficient raised to ``--ent-coef`` for the first ``--warmup-frames``
frames (MAML's inner step has no entropy term), and in the third arm the action layer re-initialised too. With
``NoveltyBonus``: the test env is wrapped in it (an intrinsic bonus for states unlike those seen so far, weight
``--novelty``; for MAML, ``fast_batch_size`` envs).

The table gives, per algorithm and arm:

- ``reached (training)``: the fraction of goals on which the adapting agent got any positive reward in a training
  step of the adaptation (the sparse reward is positive only within the goal's radius: it reached the goal);
- ``reached (evaluation)``: the fraction on which any evaluation of the adaptation curve (deterministic actions)
  had a positive return;
- ``score``: the mean consistency score over goals (``sb3_meta.metrics.consistency.consistency_score``), over the
  goals whose expert learnt something (the others' score is undefined: ``n/a`` counts them);
- ``std at start``: the policy's mean action standard deviation when the adaptation's training starts (after the
  reset);
- ``goals``: the goals on which all three arms have finished (``--table`` prints unfinished benchmarks too).

Every result is written under ``--out`` as it finishes (checkpoints, adaptations, experts): a rerun reads them back.
One torch thread per process; ``--workers`` runs that many in parallel processes (meta-trainings first, then the
adaptations and experts).

    python benchmarks/experiments/exploration.py --out runs/exploration --workers 2
    python benchmarks/experiments/exploration.py --out runs/exploration --algorithms rl2 --tasks 5 --adapt-frames 4e5
    python benchmarks/experiments/exploration.py --out runs/exploration --table      # the finished runs only
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_meta.adaptation import AdaptationResult, BestModelCallback, adapt_ood, init_return, train_baseline
from sb3_meta.adaptation.callbacks import EVAL_SEED_OFFSET
from sb3_meta.adaptation.exploration import ExplorationReset, NoveltyBonus
from sb3_meta.common.files import write_json_atomic
from sb3_meta.common.presets import ZOO_CONFIG_DIR, algorithm_class, load_zoo_hyperparams, make_env, make_model
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.metrics import consistency_score

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

ENV_ID = "sb3_meta/SparsePointNav-v0"
ALGORITHMS = ("rl2", "varibad", "maml")
#: Changes to the presets: VariBAD's ELBO of 50 terms of 50 decoded steps, 3 to 4 times faster than the full one
#: (``studies/navigation-quick.yml``).
OVERRIDES: dict[str, dict[str, Any]] = {"varibad": {"elbo_terms": 50, "decode_steps": 50}}
#: Meta-training frames: what fitted the benchmark on the shared cores here (the paper's: 2e7 each).
DEFAULT_META_FRAMES = {"rl2": 1_000_000, "varibad": 120_000, "maml": 400_000}
#: Display names.
NAMES = {"rl2": "RL²", "varibad": "VariBAD", "maml": "MAML"}


class RewardSeen(BaseCallback):
    """
    Whether any training step of the run got a positive reward (on sparse navigation: the agent reached the goal).

    It reads the step's rewards as the training loops expose them to callbacks, before any scaling: ``rewards`` in
    SB3's (and ``TrialRecurrentPPO``'s) ``collect_rollouts``, ``reward`` in MAML's episode collection; under a
    ``NoveltyBonus``, the task's reward without the bonus (``info["extrinsic_reward"]``).
    """

    def __init__(self) -> None:
        super().__init__()
        self.seen = False

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        if infos and "extrinsic_reward" in infos[0]:
            rewards = [info["extrinsic_reward"] for info in infos]
        else:
            rewards = self.locals["rewards"] if "rewards" in self.locals else self.locals["reward"]
        self.seen = self.seen or bool(np.any(np.asarray(rewards) > 0))
        return True


class StartStd(BaseCallback):
    """The policy's mean action standard deviation when training starts (after the callbacks before it acted)."""

    def __init__(self) -> None:
        super().__init__()
        self.value = float("nan")

    def _on_training_start(self) -> None:
        self.value = float(self.model.policy.log_std.detach().exp().mean())

    def _on_step(self) -> bool:
        return True


def hyperparams(algorithm: str) -> dict[str, Any]:
    """The algorithm's preset for sparse navigation, with ``OVERRIDES``."""
    entry = load_zoo_hyperparams(ZOO_CONFIG_DIR / f"{algorithm}.yml", ENV_ID)
    return {**entry, **OVERRIDES.get(algorithm, {})}


def meta_trained(algorithm: str, args: argparse.Namespace) -> Path:
    """Meta-train ``algorithm`` on the train split (unless its checkpoint exists) and return the best checkpoint."""
    checkpoint = args.out / f"{algorithm}-{args.train_split}-{args.meta_frames[algorithm]:.2g}-seed{args.seed}.zip"
    if checkpoint.exists():
        return checkpoint
    entry = hyperparams(algorithm)
    started = time.perf_counter()
    env = make_env(entry, ENV_ID, args.train_split, args.seed)
    eval_env = make_env(entry, ENV_ID, args.train_split, args.seed + EVAL_SEED_OFFSET)
    model = make_model(algorithm, entry, env, args.seed)
    folder = args.out / f".train-{algorithm}"
    frames = int(args.meta_frames[algorithm])
    callback = BestModelCallback(
        eval_env, max(1, frames // 5), folder, n_eval_trials=args.eval_trials, eval_seed=args.seed + EVAL_SEED_OFFSET
    )
    model.learn(frames, callback=callback)
    (folder / "best_model.zip").replace(checkpoint)
    print(
        f"{NAMES[algorithm]} meta-trained on {args.train_split}: {frames} frames in {time.perf_counter() - started:.0f}"
        f" s, best return {callback.best_return:.2f} at {callback.best_frame} (untrained {callback.returns[0]:.2f})",
        flush=True,
    )
    return checkpoint


def ood_goals(args: argparse.Namespace) -> list[np.ndarray]:
    """``--tasks`` goals drawn from the test split with the run's seed."""
    task_space = make_meta_vec_env(ENV_ID, split=args.test_split).get_attr("task_space", indices=[0])[0]
    rng = np.random.default_rng(args.seed)
    return [task_space.sample(rng) for _ in range(args.tasks)]


def exploration_reset(algorithm: str, args: argparse.Namespace, action_net: bool = False) -> ExplorationReset:
    """
    The option as measured: the log-std reset, the entropy warm-up where the algorithm has an entropy term, and with
    ``action_net`` the action layer's re-initialisation.
    """
    if algorithm == "maml":
        return ExplorationReset(action_net=action_net)
    return ExplorationReset(ent_coef=args.ent_coef, warmup_timesteps=int(args.warmup_frames), action_net=action_net)


def result_path(algorithm: str, arm: str, index: int, args: argparse.Namespace) -> Path:
    """Where the run of ``arm`` on goal ``index`` is cached (its key: algorithm, arm and its bonus, goal, budget)."""
    name = f"{arm}{args.novelty:g}" if arm == "ga+novelty" else arm
    return args.out / f"{algorithm}-{name}-task{index}-{args.adapt_frames:.0e}.json"


def run(algorithm: str, arm: str, task: np.ndarray, index: int, args: argparse.Namespace) -> dict:
    """
    One run on one goal, cached under ``--out``: ``arm`` is ``"expert"``, ``"ga"`` (GA without the option) or
    ``"ga+reset"`` (with it); adaptations start from the checkpoint of ``meta_trained``.
    """
    path = result_path(algorithm, arm, index, args)
    if path.exists():
        return json.loads(path.read_text())
    entry = hyperparams(algorithm)
    seed = args.seed + index
    env = make_env(entry, ENV_ID, args.test_split, seed, task=task)
    options = {"eval_freq": max(1, int(args.adapt_frames) // args.evaluations), "n_eval_trials": args.eval_trials}
    reward_seen, std_start = RewardSeen(), StartStd()
    started = time.perf_counter()
    if arm == "expert":
        model = make_model(algorithm, entry, env, seed)
        callbacks: list[BaseCallback] = [std_start, reward_seen]
    else:
        model = algorithm_class(algorithm).load(meta_trained(algorithm, args), env=env)
        callbacks = [std_start, reward_seen]
        if arm in ("ga+reset", "ga+reset+head"):
            callbacks.insert(0, exploration_reset(algorithm, args, action_net=arm == "ga+reset+head"))
        if arm == "ga+novelty":
            # MAML's inner steps run on fast_batch_size envs: the wrapper must hold that many.
            n_envs = {"n_envs": entry["fast_batch_size"]} if algorithm == "maml" else {}
            env = NoveltyBonus(make_env({**entry, **n_envs}, ENV_ID, args.test_split, seed, task=task), args.novelty)
    std_before = float(model.policy.log_std.detach().exp().mean())
    if arm == "expert":
        result = train_baseline("expert", model, env, int(args.adapt_frames), callback=callbacks, seed=seed, **options)
    else:
        result = adapt_ood(model, env, "gradient", int(args.adapt_frames), callback=callbacks, seed=seed, **options)
    record = {
        "result": result.to_dict(),
        "reached_training": reward_seen.seen,
        "reached_evaluation": any(value > 0 for point in result.episode_returns for value in point),
        "std_before": std_before,
        "std_start": std_start.value,
        "wall_s": time.perf_counter() - started,
    }
    write_json_atomic(path, record)
    print(
        f"{NAMES[algorithm]:8s} {arm:9s} task {index} {np.round(task, 2)}: final {result.final_return:.2f}, reached "
        f"{record['reached_training']}/{record['reached_evaluation']}, {record['wall_s']:.0f} s",
        flush=True,
    )
    return record


ARM_LABELS = {
    "expert": "expert (from scratch)",
    "ga": "GA",
    "ga+reset": "GA + ExplorationReset",
    "ga+reset+head": "GA + ExplorationReset(action_net=True)",
    "ga+novelty": "GA + NoveltyBonus",
}


def table(records: dict[tuple[str, str, int], dict], args: argparse.Namespace) -> str:
    """
    The markdown table of the measurements: one row per algorithm and arm, means over the goals on which all three
    arms have finished (``goals``).
    """
    lines = [
        f"Sparse navigation, meta-trained on {args.train_split}, GA on goals of {args.test_split}, "
        f"{args.adapt_frames:.0e} frames:",
        "",
    ]
    rows = []
    for algorithm in args.algorithms:
        goals = [i for i in range(args.tasks) if all((algorithm, arm, i) in records for arm in ARM_LABELS)]
        if not goals:
            continue
        experts = [AdaptationResult.from_dict(records[(algorithm, "expert", i)]["result"]) for i in goals]
        for arm in ARM_LABELS:
            runs = [records[(algorithm, arm, index)] for index in goals]
            scores = [
                consistency_score(AdaptationResult.from_dict(run["result"]).curve, expert.curve, init_return(expert))
                for run, expert in zip(runs, experts, strict=True)
            ]
            defined = [score for score in scores if not np.isnan(score)]
            cells = [
                NAMES[algorithm],
                ARM_LABELS[arm],
                str(len(goals)),
                f"{np.mean([run['std_start'] for run in runs]):.2f}",
                f"{np.mean([run['reached_training'] for run in runs]):.2f}",
                f"{np.mean([run['reached_evaluation'] for run in runs]):.2f}",
                f"{np.mean([run['result']['curve']['returns'][-1] for run in runs]):.2f}",
                f"{np.mean(defined):.2f}" if defined else "n/a",
                str(len(scores) - len(defined)),
            ]
            rows.append(cells)
    header = ["algorithm", "adaptation", "goals", "std at start", "reached (training)", "reached (evaluation)"]
    header += ["final return", "score", "score n/a"]
    return "\n".join([*lines, markdown_table(header, rows)])


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True, help="folder of the checkpoints and results (cache)")
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS, default=list(ALGORITHMS))
    parser.add_argument("--train-split", default="right", help="the meta-training quarter")
    parser.add_argument("--test-split", default="left", help="the test quarter (the opposite one by default)")
    parser.add_argument(
        "--meta-frames",
        nargs="+",
        default=[],
        metavar="ALGO=FRAMES",
        help=f"meta-training frames, per algorithm (default: {DEFAULT_META_FRAMES})",
    )
    parser.add_argument("--adapt-frames", type=float, default=4e4, help="frames of each adaptation and expert")
    parser.add_argument("--tasks", type=int, default=3, help="test goals")
    parser.add_argument("--evaluations", type=int, default=5, help="evaluations along each adaptation curve")
    parser.add_argument("--eval-trials", type=int, default=5, help="trials (MAML: episodes) per evaluation")
    parser.add_argument("--ent-coef", type=float, default=0.01, help="entropy coefficient of the warm-up")
    parser.add_argument("--warmup-frames", type=float, default=2e4, help="frames of the entropy warm-up")
    parser.add_argument("--novelty", type=float, default=1.0, help="coef of the NoveltyBonus arm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel, one process each")
    parser.add_argument("--table", action="store_true", help="print the table of the finished runs only; run nothing")
    args = parser.parse_args()
    frames = dict(DEFAULT_META_FRAMES)
    for item in args.meta_frames:
        algorithm, _, value = item.partition("=")
        if algorithm not in ALGORITHMS or not value:
            parser.error(f"--meta-frames takes ALGO=FRAMES with ALGO one of {', '.join(ALGORITHMS)}, got {item!r}")
        frames[algorithm] = int(float(value))
    args.meta_frames = frames
    return args


def main() -> None:
    th.set_num_threads(1)
    args = parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    tasks = ood_goals(args)
    jobs = [
        (algorithm, arm, task, index, args)
        for algorithm in args.algorithms
        for index, task in enumerate(tasks)
        for arm in ARM_LABELS
    ]
    if args.table:
        paths = {(job[0], job[1], job[3]): result_path(job[0], job[1], job[3], args) for job in jobs}
        print(table({key: json.loads(path.read_text()) for key, path in paths.items() if path.exists()}, args))
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(args.workers, initializer=th.set_num_threads, initargs=(1,)) as pool:
        # Each algorithm's checkpoint first (in parallel), then every run on it.
        pool.starmap(meta_trained, [(algorithm, args) for algorithm in args.algorithms], chunksize=1)
        records = pool.starmap(run, jobs, chunksize=1)
    print(table({(job[0], job[1], job[3]): record for job, record in zip(jobs, records, strict=True)}, args))


if __name__ == "__main__":
    main()
