"""
Do sb3-meta's RL², VariBAD and MAML learn as the implementations the paper ran? Meta-train each algorithm with its
reference preset (``zoo_configs/``) and compare, on fresh tasks of the training split, the untrained policy, the
trained one and a reference:

- navigation: the oracle, a policy that knows the goal and walks straight to it (exact);
- MuJoCo (HalfCheetahVel, AntDir...): experts, SB3's PPO trained from scratch on one pinned task for
  ``--expert-frames`` (``PPO_EXPERT``; ``--expert-algo rl2``: RL² with its preset, a study's expert) on
  ``--expert-tasks`` tasks of the split, their peak return as a study's expert baseline measures it; and standing
  still (zero actions), the return of doing nothing.

For RL² and VariBAD the table gives the return of each episode index of a trial (in-context adaptation); for MAML
the return before and after its inner steps (its meta-test procedure). "Gap closed" is
``(trained - untrained) / (reference - untrained)`` on the last episode of a trial (RL², VariBAD) or after the inner
steps (MAML). Each run's learning curve (evaluated along meta-training) is kept with its result; ``--plots`` draws
them against the untrained and reference returns. Every evaluation of a run evaluates on common random numbers (the
same tasks each time), and the final ones record their standard errors: the table's ``SE@10`` is the standard error
an evaluation of 10 trials (tasks for MAML, a study's default) would have, as a percentage of the gap.

Runs are independent and their results are written atomically under ``--out``: the finished ones are read back, and
an interrupted run continues its meta-training from its last snapshot (``--out``/running/, every 5 minutes). One
torch thread per process; ``--workers`` runs that many in parallel processes.

    python benchmarks/experiments/reproduce.py                                   # every run at the paper's budgets
    python benchmarks/experiments/reproduce.py --runs rl2:PointNav-v0:all --frames 1e6
    python benchmarks/experiments/reproduce.py --workers 2 --plots docs/results/reproduction
    python benchmarks/experiments/reproduce.py --runs maml:PointNav-v0:all --hyperparams meta_batch_size=20 n_envs=400
    python benchmarks/experiments/reproduce.py --runs rl2:HalfCheetahVel-v0:[1,2] --expert-frames 1e6
    python benchmarks/experiments/reproduce.py --runs rl2:AntDir-v1:both --references-only  # the experts alone, cached
    python benchmarks/experiments/reproduce.py --table runs/reproduce --plots docs/results/reproduction  # finished only
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table

#: (algorithm, env id, split, frames): the paper's meta-training budgets (its Table 3) on dense navigation; sparse
#: navigation at budgets that fit in one to two hours of a core here (the paper's is 2e7 for all three).
DEFAULT_RUNS = [
    ("rl2", "sb3_meta/PointNav-v0", "all", 5_000_000),
    ("rl2", "sb3_meta/PointNav-v0", "left", 5_000_000),
    ("varibad", "sb3_meta/PointNav-v0", "all", 5_000_000),
    ("varibad", "sb3_meta/PointNav-v0", "left", 5_000_000),
    ("maml", "sb3_meta/PointNav-v0", "all", 10_000_000),
    ("maml", "sb3_meta/PointNav-v0", "left", 10_000_000),
    ("rl2", "sb3_meta/SparsePointNav-v0", "left", 20_000_000),
    ("varibad", "sb3_meta/SparsePointNav-v0", "left", 5_000_000),
    ("maml", "sb3_meta/SparsePointNav-v0", "left", 10_000_000),
    ("rl2", "sb3_meta/HalfCheetahVel-v0", "[1,2]", 10_000_000),
    ("varibad", "sb3_meta/HalfCheetahVel-v0", "[1,2]", 10_000_000),
    ("maml", "sb3_meta/HalfCheetahVel-v0", "[1,2]", 10_000_000),
    ("rl2", "sb3_meta/AntDir-v1", "both", 3_000_000),
    ("maml", "sb3_meta/AntDir-v1", "both", 3_000_000),
]
NAVIGATION = ("sb3_meta/PointNav-v0", "sb3_meta/SparsePointNav-v0")


@dataclass(frozen=True)
class Run:
    """One meta-training to reproduce: the algorithm, the env id and split, the frame budget and the seed."""

    algorithm: str
    env_id: str
    split: str
    frames: int
    seed: int
    #: hyper-parameters that replace the preset's, as ``(key, YAML value)`` pairs (rl-zoo's ``--hyperparams``)
    hyperparams: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        name = f"{self.algorithm}-{self.env_id.split('/')[-1]}-{self.split}-{self.frames:.0e}-seed{self.seed}"
        return name + "".join(f"-{key}={value}" for key, value in self.hyperparams)


def oracle_return(env_id: str, split: str, n_goals: int, seed: int) -> float:
    """
    Mean episode return of the oracle on ``n_goals`` goals of the split: it moves straight to the goal at the largest
    step the action bound allows (``STEP_SIZE`` along the larger coordinate) and stays there.
    """
    import gymnasium as gym

    from sb3_meta.envs.navigation import STEP_SIZE

    rng = np.random.default_rng(seed)
    space = gym.make(env_id, split=split).unwrapped.task_space
    returns = []
    for _ in range(n_goals):
        goal = np.asarray(space.sample(rng), dtype=np.float64)
        env = gym.make(env_id, task=goal)
        position, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            delta = goal - position
            action = delta / max(STEP_SIZE, float(np.abs(delta).max()))
            position, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def still_return(env_id: str, split: str, n_tasks: int, seed: int) -> float:
    """Mean episode return of standing still (zero actions) on ``n_tasks`` tasks of the split."""
    from sb3_meta.envs import make_meta_vec_env

    env = make_meta_vec_env(env_id, split=split, n_envs=n_tasks, seed=seed)
    env.reset()
    totals, done = np.zeros(n_tasks), np.zeros(n_tasks, dtype=bool)
    while not done.all():
        _, rewards, dones, _ = env.step(np.zeros((n_tasks, *env.action_space.shape), dtype=np.float32))
        totals += np.where(done, 0.0, rewards)
        done |= dones
    env.close()
    return float(totals.mean())


#: The single-task PPO expert of the MuJoCo references: SB3's PPO with an MLP on one pinned task (Markov there, so no
#: memory is needed) and normalised observations and rewards, the usual MuJoCo set-up of rl-baselines3-zoo; RL²'s
#: recurrent preset, a study's expert, learns too slowly per frame to serve as a reference at these budgets.
PPO_EXPERT = {
    "n_steps": 512,
    "batch_size": 256,
    "n_epochs": 10,
    "learning_rate": 3e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "policy_kwargs": {"log_std_init": -1.0, "net_arch": {"pi": [128, 128], "vf": [128, 128]}},
}
PPO_EXPERT_ENVS = 8


def _ppo_expert_curve(env_id: str, task: list[float], frames: int, n_points: int, seed: int) -> Any:
    """Train a PPO expert on one pinned task; its learning curve, evaluated on common random numbers."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_meta.common.evaluation import common_random_numbers, standard_error
    from sb3_meta.metrics import LearningCurve

    env = VecNormalize(make_vec_env(env_id, n_envs=PPO_EXPERT_ENVS, seed=seed, env_kwargs={"task": task}))
    eval_env = VecNormalize(make_vec_env(env_id, n_envs=10, env_kwargs={"task": task}), norm_reward=False)
    model = PPO("MlpPolicy", env, seed=seed, **PPO_EXPERT)

    def evaluate() -> tuple[float, float]:
        eval_env.training, eval_env.obs_rms = False, env.obs_rms
        with common_random_numbers(eval_env, seed + 10_000):
            observations, totals = eval_env.reset(), np.zeros(eval_env.num_envs)
            done = np.zeros(eval_env.num_envs, dtype=bool)
            while not done.all():
                actions, _ = model.predict(observations, deterministic=True)
                observations, rewards, dones, _ = eval_env.step(actions)
                totals += np.where(done, 0.0, rewards)
                done |= dones
        return float(totals.mean()), standard_error(totals)

    frames_done, curve_frames, returns, stderrs = 0, [], [], []
    every = max(1, frames // n_points)
    while True:
        value, stderr = evaluate()
        curve_frames.append(frames_done), returns.append(value), stderrs.append(stderr)
        if frames_done >= frames:
            return LearningCurve(curve_frames, returns, stderrs)
        model.learn(every, reset_num_timesteps=False)
        frames_done = int(model.num_timesteps)


def expert_return(
    env_id: str, split: str, frames: int, n_tasks: int, seed: int, out: Path, algorithm: str = "ppo"
) -> dict[str, Any]:
    """
    Single-task experts trained from scratch on each of ``n_tasks`` tasks of the split (on each task of a finite split),
    and the peak of each one's smoothed evaluation curve (a study's ``R`` of its expert baseline); cached in ``out``.

    :param algorithm: ``"ppo"``: ``PPO_EXPERT`` (the reference); ``"rl2"``: RL² with its preset (a study's expert)
    """
    name = f"expert-{algorithm}-{env_id.split('/')[-1]}-{split}-{frames:.0e}-{n_tasks}tasks-seed{seed}.json"
    path = out / name
    if path.exists():
        return json.loads(path.read_text())
    import gymnasium as gym
    import torch as th

    from sb3_meta.adaptation import train_baseline
    from sb3_meta.common.files import write_json_atomic
    from sb3_meta.common.presets import make_env, make_model, preset
    from sb3_meta.envs.tasks import DiscreteChoice
    from sb3_meta.metrics import peak_return

    th.set_num_threads(1)
    space = gym.make(env_id, split=split).unwrapped.task_space
    rng = np.random.default_rng(seed + 40_000)
    # A finite split (running directions) gets one expert per task: draws could repeat one and miss the other.
    draws = [[value] for value in space.values] if isinstance(space, DiscreteChoice) else None
    tasks, peaks, curves = [], [], []
    for task in draws or (np.asarray(space.sample(rng), dtype=np.float64).tolist() for _ in range(n_tasks)):
        if algorithm == "ppo":
            curve = _ppo_expert_curve(env_id, task, frames, 20, seed)
        else:
            hyperparams = preset(algorithm, env_id)
            env = make_env(hyperparams, env_id, split, seed, task)
            model = make_model(algorithm, hyperparams, env, seed)
            curve = train_baseline("expert", model, env, frames, n_eval_trials=10, seed=seed).curve
        tasks.append(task)
        peaks.append(peak_return(curve))
        curves.append(curve.to_dict())
    expert = {
        "algorithm": algorithm,
        "return": float(np.mean(peaks)),
        "peaks": peaks,
        "tasks": tasks,
        "frames": frames,
        "curves": curves,
    }
    write_json_atomic(path, expert)
    return expert


def _evaluate(model: Any, eval_env: Any, algorithm: str, n_trials: int, seed: int) -> dict[str, list[float]]:
    """
    Per-episode-index returns (RL², VariBAD) or the returns before and after the inner steps (MAML), with their
    standard errors, on the common random numbers of ``seed`` (the same tasks at every call).
    """
    if algorithm == "maml":
        before = model.evaluate_return(eval_env, n_trials, meta_test=False, seed=seed)
        after = model.evaluate_return(eval_env, n_trials, meta_test=True, seed=seed)
        return {"returns": [before.value, after.value], "stderr": [before.stderr, after.stderr]}
    from sb3_meta.common import evaluate_meta

    returns = evaluate_meta(model, eval_env, n_trials=n_trials, return_trial_returns=True, seed=seed)
    return {"returns": returns.mean(axis=0).tolist(), "stderr": (returns.std(axis=0) / np.sqrt(len(returns))).tolist()}


def _curve_callback(eval_env: Any, algorithm: str, every: int, n_trials: int, seed: int) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class CurveCallback(BaseCallback):
        """Evaluate at rollout starts, every ``every`` frames (the weights change between rollouts only)."""

        def __init__(self) -> None:
            super().__init__()
            self.frames: list[int] = []
            self.returns: list[list[float]] = []
            self.action_stds: list[float] = []
            self.next_frame = 0

        def _on_rollout_start(self) -> None:
            if self.num_timesteps >= self.next_frame:
                self.frames.append(int(self.num_timesteps))
                self.returns.append(_evaluate(self.model, eval_env, algorithm, n_trials, seed)["returns"])
                # The policy's exploration: the mean standard deviation of its Gaussian actions (state-independent).
                log_std = getattr(self.model.policy, "log_std", None)
                self.action_stds.append(float("nan") if log_std is None else float(log_std.detach().exp().mean()))
                self.next_frame = self.num_timesteps + every

        def _on_step(self) -> bool:
            return True

    return CurveCallback()


def reference_of(run: Run, n_eval_trials: int, expert: tuple[int, int, str], out: Path) -> dict[str, Any]:
    """
    The reference of a run's env and split: the oracle on navigation; experts and standing still on MuJoCo.

    :param expert: (frames, tasks, algorithm) of the MuJoCo experts
    """
    if run.env_id in NAVIGATION:
        return {"name": "oracle", "return": oracle_return(run.env_id, run.split, n_eval_trials, run.seed + 30_000)}
    frames, n_tasks, algorithm = expert
    found = expert_return(run.env_id, run.split, frames, n_tasks, run.seed, out, algorithm)
    still = still_return(run.env_id, run.split, n_eval_trials, run.seed + 30_000)
    name = f"{algorithm} expert ({len(found['tasks'])} tasks, {frames:.0e} frames)"
    return {"name": name, "return": found["return"], "still": still}


def run_one(
    run: Run, n_eval_trials: int, n_curve_points: int, progress_bar: bool = False, snapshot: Path | None = None
) -> dict[str, Any]:
    """
    Meta-train one run and evaluate the untrained and trained policies.

    :param snapshot: make the meta-training resumable: its snapshots go there, and a run killed mid-way continues from
        the last one (``TrainingSnapshot``; ``seconds`` is then the last attempt's)
    """
    import torch as th

    th.set_num_threads(1)
    from sb3_meta.common.presets import make_env, make_model, preset
    from sb3_meta.common.snapshots import TrainingSnapshot

    hyperparams = preset(run.algorithm, run.env_id)
    hyperparams.update({key: yaml.safe_load(value) for key, value in run.hyperparams})

    def env(seed: int, n_envs: int | None = None) -> Any:
        # The envs as a study builds them from the zoo entry (its n_envs unless given).
        entry = hyperparams if n_envs is None else {**hyperparams, "n_envs": n_envs}
        return make_env(entry, run.env_id, run.split, seed)

    # The sources as this run imports them: they may change on disk while it trains.
    commit = source_commit()
    model = make_model(run.algorithm, hyperparams, env(run.seed), run.seed)
    # Evaluation envs of their own seeds: the curve's and the final evaluation's tasks are not training's, and each
    # evaluation of one env runs on the same tasks (common random numbers).
    curve_env, final_env = env(run.seed + 10_000, 16), env(run.seed + 20_000, 16)
    untrained = _evaluate(model, final_env, run.algorithm, n_eval_trials, run.seed + 20_000)
    every, curve_trials = max(1, run.frames // n_curve_points), max(10, n_eval_trials // 5)
    callback = _curve_callback(curve_env, run.algorithm, every, curve_trials, run.seed + 10_000)
    start = time.perf_counter()
    if snapshot is None:
        model.learn(run.frames, callback=callback, progress_bar=progress_bar)
    else:
        TrainingSnapshot(snapshot).learn(model, run.frames, [callback], progress_bar=progress_bar)
    seconds = time.perf_counter() - start
    trained = _evaluate(model, final_env, run.algorithm, n_eval_trials, run.seed + 20_000)
    return {
        "run": run.__dict__,
        "untrained": untrained,
        "trained": trained,
        "curve": {"frames": callback.frames, "returns": callback.returns, "action_stds": callback.action_stds},
        "num_timesteps": int(model.num_timesteps),
        "seconds": seconds,
        "eval_trials": n_eval_trials,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch 1 thread",
        "commit": commit,
    }


#: What a run's numbers depend on: a change elsewhere (results, docs) does not make its sources "dirty".
SOURCE_PATHS = ("sb3_meta", "benchmarks", "pyproject.toml")


def source_commit() -> str:
    """
    :return: the commit of the sources this benchmark runs from (``git describe``), with ``-dirty`` when the package,
        the benchmarks or the project file differ from it; ``"unknown"`` outside a git checkout
    """
    import subprocess

    root = Path(__file__).resolve().parents[2]
    try:
        described = subprocess.run(["git", "describe", "--always"], cwd=root, capture_output=True, text=True)
        changed = subprocess.run(
            ["git", "status", "--porcelain", "--", *SOURCE_PATHS], cwd=root, capture_output=True, text=True
        )
    except OSError:
        return "unknown"
    commit = described.stdout.strip()
    if not commit:
        return "unknown"
    return commit + ("-dirty" if changed.stdout.strip() else "")


def _run_and_save(args: tuple[Run, Path, int, int, bool, tuple[int, int, str]]) -> dict[str, Any]:
    run, out, n_eval_trials, n_curve_points, progress_bar, expert = args
    path = out / f"{run.name}.json"
    if path.exists():
        return json.loads(path.read_text())
    from sb3_meta.common.files import write_json_atomic

    snapshot = out / "running" / f"{run.name}.pkl"
    result = run_one(run, n_eval_trials, n_curve_points, progress_bar, snapshot)
    result["reference"] = reference_of(run, n_eval_trials, expert, out)
    write_json_atomic(path, result)
    snapshot.unlink(missing_ok=True)
    return result


def reference_return(result: dict[str, Any]) -> float:
    """The reference return of a result (results of older versions name the oracle ``oracle``)."""
    return result["reference"]["return"] if "reference" in result else result["oracle"]


def gap_closed(result: dict[str, Any]) -> float:
    """``(trained - untrained) / (reference - untrained)`` on the last episode index (after the inner steps, MAML)."""
    untrained, trained = result["untrained"]["returns"][-1], result["trained"]["returns"][-1]
    return (trained - untrained) / (reference_return(result) - untrained)


def standard_error_share(result: dict[str, Any], n_units: int = 10) -> float:
    """
    The standard error of an evaluation of ``n_units`` trials (tasks for MAML's meta-test) of the trained model, as a
    fraction of the gap from untrained to reference: from the final evaluation's standard error on its
    ``eval_trials`` units, ``se * sqrt(eval_trials / n_units)``. NaN when the result has no standard errors.
    """
    stderr = result["trained"].get("stderr")
    if stderr is None:
        return float("nan")
    scaled = stderr[-1] * np.sqrt(result.get("eval_trials", 100) / n_units)
    return float(scaled / (reference_return(result) - result["untrained"]["returns"][-1]))


def print_table(results: list[dict[str, Any]]) -> None:
    header = ["algorithm", "env", "split", "frames", "untrained (per episode)", "trained (per episode)"]
    header += ["reference", "gap closed", "SE@10", "minutes"]
    rows = []
    for result in results:
        run = result["run"]
        rows.append(
            [run["algorithm"], run["env_id"].split("/")[-1], run["split"], f"{run['frames']:.0e}"]
            + [" / ".join(f"{value:.2f}" for value in result[key]["returns"]) for key in ("untrained", "trained")]
            + [f"{reference_return(result):.2f}", f"{gap_closed(result):.0%}", f"{standard_error_share(result):.1%}"]
            + [f"{result['seconds'] / 60:.1f}"]
        )
    print(markdown_table(header, rows))
    print("MAML's two columns: before and after its inner steps. RL² and VariBAD: episodes 1..k of a trial.")
    print("Reference: the oracle on navigation, single-task experts on MuJoCo (standing still in the results).")


def markdown_table_of(results: list[dict[str, Any]]) -> str:
    """The results as the Markdown table of ``docs/results/reproduction.md``, with the best curve point and its gap."""
    header = ["algorithm", "env", "split", "frames", "hyper-parameters", "seed", "untrained (per episode)"]
    header += ["trained (per episode)", "best curve point", "reference", "gap closed (final)"]
    header += ["gap closed (best point)", "minutes", "commit"]
    rows = []
    for result in results:
        run = _run_of(result["run"])
        returns = [point[-1] for point in result["curve"]["returns"]]
        best = int(np.argmax(returns))
        untrained, reference = result["untrained"]["returns"][-1], reference_return(result)
        best_gap = (returns[best] - untrained) / (reference - untrained)
        overrides = ", ".join(f"{key}={value}" for key, value in run.hyperparams) or "preset"
        rows.append(
            [run.algorithm, run.env_id.split("/")[-1], run.split, f"{run.frames:.0e}", overrides, run.seed]
            + [" / ".join(f"{v:.1f}" for v in result[key]["returns"]) for key in ("untrained", "trained")]
            + [f"{returns[best]:.1f} at {result['curve']['frames'][best] / 1e6:.1f}M", f"{reference:.1f}"]
            + [f"{gap_closed(result):.0%}", f"{best_gap:.0%}", f"{result['seconds'] / 60:.0f}"]
            + [result.get("commit", "unknown")]
        )
    return markdown_table(header, rows)


def _run_of(record: dict[str, Any]) -> Run:
    """The ``Run`` of a result's ``run`` record (JSON turns its pairs into lists)."""
    return Run(**{**record, "hyperparams": tuple(tuple(pair) for pair in record.get("hyperparams", ()))})


def plot_curves(results: list[dict[str, Any]], folder: Path) -> None:
    """One PNG per run: the evaluation return along meta-training, with the untrained and oracle returns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    for result in results:
        run = result["run"]
        frames = np.array(result["curve"]["frames"])
        returns = np.array(result["curve"]["returns"])  # (n_points, episodes per trial or 2)
        figure, axes = plt.subplots(figsize=(6, 3.6))
        labels = (
            ["before inner steps", "after inner steps"]
            if run["algorithm"] == "maml"
            else [f"episode {index + 1}" for index in range(returns.shape[1])]
        )
        for index, label in enumerate(labels):
            axes.plot(frames, returns[:, index], label=label)
        reference = result.get("reference", {"name": "oracle"})
        axes.axhline(reference_return(result), color="black", linestyle="--", label=reference["name"])
        if "still" in reference:
            axes.axhline(reference["still"], color="tab:brown", linestyle="-.", label="standing still")
        axes.axhline(result["untrained"]["returns"][-1], color="grey", linestyle=":", label="untrained")
        axes.set_xlabel("meta-training frames")
        axes.set_ylabel("return per episode")
        stds = np.array(result["curve"].get("action_stds", []), dtype=float)
        if stds.size and np.isfinite(stds).all():
            # The policy's exploration along meta-training, on a second axis.
            twin = axes.twinx()
            twin.plot(frames, stds, color="tab:purple", linestyle="-.", linewidth=1.0)
            twin.set_ylabel("action standard deviation", color="tab:purple")
            twin.set_ylim(0, max(1.05, float(stds.max()) * 1.05))
        axes.set_title(f"{run['algorithm']} on {run['env_id'].split('/')[-1]} ({run['split']})")
        axes.legend(fontsize=8)
        figure.tight_layout()
        figure.savefig(folder / f"{_run_of(run).name}.png", dpi=120)
        plt.close(figure)


def _parse_hyperparams(pairs: list[str]) -> tuple[tuple[str, str], ...]:
    parsed = []
    for pair in pairs:
        key, separator, value = pair.partition("=")
        if not separator or not key:
            raise SystemExit(f"--hyperparams {pair!r}: expected KEY=VALUE, e.g. meta_batch_size=20")
        parsed.append((key, value))
    return tuple(parsed)


def _parse_run(text: str, frames: int | None, seed: int, hyperparams: tuple[tuple[str, str], ...] = ()) -> Run:
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"run {text!r} must be ALGORITHM:ENV:SPLIT, e.g. rl2:PointNav-v0:all")
    algorithm, env, split = parts
    env_id = env if "/" in env else f"sb3_meta/{env}"
    default = {(a, e, s): f for a, e, s, f in DEFAULT_RUNS}.get((algorithm, env_id, split), 5_000_000)
    return Run(algorithm, env_id, split, frames or default, seed, hyperparams)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", nargs="+", help="ALGORITHM:ENV:SPLIT, e.g. rl2:PointNav-v0:all (default: all)")
    parser.add_argument("--frames", type=float, help="meta-training frames of every run (default: each run's own)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--hyperparams", nargs="+", default=[], metavar="KEY=VALUE", help="replace preset hyper-parameters (YAML)"
    )
    parser.add_argument("--eval-trials", type=int, default=100, help="trials (tasks for MAML) per final evaluation")
    parser.add_argument("--curve-points", type=int, default=25, help="evaluations along each meta-training")
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel, one process each")
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="folder of the runs' results")
    parser.add_argument("--plots", type=Path, help="write each run's learning curve as a PNG into this folder")
    parser.add_argument("--progress", action="store_true", help="progress bars (one worker)")
    parser.add_argument("--expert-frames", type=float, default=1e6, help="frames of each MuJoCo expert")
    parser.add_argument(
        "--table",
        type=Path,
        nargs="+",
        metavar="FOLDER",
        help="print the Markdown table of the results in FOLDERs; run nothing",
    )
    parser.add_argument("--expert-tasks", type=int, default=3, help="tasks of the split given a MuJoCo expert")
    parser.add_argument(
        "--expert-algo", choices=("ppo", "rl2"), default="ppo", help="the MuJoCo experts: PPO_EXPERT or RL²'s preset"
    )
    parser.add_argument(
        "--references-only", action="store_true", help="compute (and cache) the runs' references; train no run"
    )
    args = parser.parse_args()
    if args.table:
        paths = sorted(
            path for folder in args.table for path in folder.glob("*.json") if not path.name.startswith("expert-")
        )
        results = [json.loads(path.read_text()) for path in paths]
        print(markdown_table_of(results))
        if args.plots:
            plot_curves(results, args.plots)
        return
    frames = None if args.frames is None else int(args.frames)
    overrides = _parse_hyperparams(args.hyperparams)
    if args.runs:
        runs = [_parse_run(text, frames, seed, overrides) for seed in args.seeds for text in args.runs]
    else:
        runs = [Run(a, e, s, frames or f, seed, overrides) for seed in args.seeds for a, e, s, f in DEFAULT_RUNS]
    expert = (int(args.expert_frames), args.expert_tasks, args.expert_algo)
    if args.references_only:
        for run in runs:
            print(run.env_id, run.split, reference_of(run, args.eval_trials, expert, args.out))
        return
    jobs = [(run, args.out, args.eval_trials, args.curve_points, args.progress, expert) for run in runs]
    if args.workers > 1:
        with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
            results = pool.map(_run_and_save, jobs, chunksize=1)
    else:
        results = [_run_and_save(job) for job in jobs]
    print_table(results)
    if args.plots:
        plot_curves(results, args.plots)


if __name__ == "__main__":
    main()
