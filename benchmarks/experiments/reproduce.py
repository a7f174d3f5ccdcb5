"""
Do sb3-meta's RL², VariBAD and MAML learn as the implementations the paper ran? A reproduction is a study of
meta-trainings with the reference presets (``studies/reproduction-*.yml``, ``kinds: [meta_train]``), run, resumed
and distributed as every study is; this script reads its folder back and measures each meta-training, on tasks of
its own train split, against the untrained policy (the curve's frame 0) and a reference
(``sb3_meta.consistency.study.references``, computed once and kept in the folder's ``references/``):

- navigation: the oracle, a policy that knows the goal and walks straight to it (exact);
- MuJoCo (HalfCheetahVel, AntDir...): single-task PPO experts trained from scratch on ``--expert-tasks`` tasks of the
  split for ``--expert-frames`` (their peak return, as a study's expert baseline measures it), and standing still.

For RL² and VariBAD the table gives the return of each episode index of a trial (in-context adaptation), for MAML the
return after its inner step (its meta-test procedure), at the last evaluation ("trained") and at the best one, the
checkpoint the study keeps. "Gap closed" is ``(trained - untrained) / (reference - untrained)`` on the last episode of
a trial (RL², VariBAD) or after the inner step (MAML); ``SE@10`` is the standard error an evaluation of 10 trials
(tasks for MAML) would have, as a share of the gap. ``--plots`` draws each curve against the references.

    sb3-meta study studies/reproduction-navigation.yml -o results/reproduction-navigation
    python benchmarks/experiments/reproduce.py results/reproduction-navigation --plots docs/results/reproduction

Folders of earlier versions of this script (one JSON per run, ``results/reproduction/results``) are read as well.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sb3_meta.common.presets import algorithm_class, constructor_parameters, preset
from sb3_meta.consistency.study import ResultStore
from sb3_meta.consistency.study.references import reference

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table


def differences(algorithm: str, env_id: str, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    :return: the hyper-parameters of a run that are not the current preset's: those it set otherwise, and those the
        preset sets that it left at the algorithm's default (a run of an earlier preset), with that default
    """
    current = preset(algorithm, env_id)
    found = {key: value for key, value in hyperparams.items() if current.get(key) != value}
    parameters = constructor_parameters(algorithm_class(algorithm))
    for key in current.keys() - hyperparams.keys():
        default = parameters[key].default if key in parameters else inspect.Parameter.empty
        if default is not inspect.Parameter.empty and default != current[key]:
            found[key] = default
    return found


def study_rows(folder: Path, expert_frames: int, expert_tasks: int) -> list[dict[str, Any]]:
    """
    :return: one row per meta-training of a study folder: its run, the per-episode returns of its evaluations and its
        reference (computed and kept in the folder where missing)
    """
    runs = {job.name: run for job, run in ResultStore(folder).runs()}
    rows = []
    for job, result in ResultStore(folder).records():
        if job.kind != "meta_train":
            continue
        assert job.train is not None
        curve = result["curve"]
        # Results of before episode_returns was kept: the trial mean of each evaluation.
        episodes = result.get("episode_returns") or [[value] for value in curve["returns"]]
        overrides = differences(job.algorithm, job.train.env_id, job.settings["hyperparams"])
        rows.append(
            {
                "algorithm": job.algorithm,
                "env_id": job.train.env_id,
                "split": job.train.split,
                "frames": job.budget,
                "seed": job.seed,
                "hyperparams": ", ".join(f"{key}={value}" for key, value in overrides.items()) or "preset",
                "curve_frames": curve["frames"],
                "episodes": episodes,
                "stderrs": curve.get("stderrs"),
                "eval_trials": job.settings["n_eval_trials"],
                "reference": reference(folder, job.train, job.seed, expert_frames, expert_tasks),
                "minutes": runs.get(job.name, {}).get("cpu_seconds", float("nan")) / 60,
                "commit": folder.name,
            }
        )
    return rows


def legacy_rows(folder: Path) -> list[dict[str, Any]]:
    """:return: the rows of a folder of earlier versions of this script (one JSON per run, experts beside them)"""
    rows = []
    for path in sorted(folder.glob("*.json")):
        if path.name.startswith("expert-"):
            continue
        result = json.loads(path.read_text())
        run = result["run"]
        curve = result["curve"]
        rows.append(
            {
                "algorithm": run["algorithm"],
                "env_id": run["env_id"],
                "split": run["split"],
                "frames": run["frames"],
                "seed": run["seed"],
                "hyperparams": ", ".join(f"{key}={value}" for key, value in run.get("hyperparams", ())) or "preset",
                "curve_frames": curve["frames"],
                "episodes": [list(point) for point in curve["returns"]],
                # The final evaluation, on 100 trials of tasks of its own, apart from the curve's.
                "final": result["trained"]["returns"],
                "untrained": result["untrained"]["returns"],
                "final_stderr": result["trained"].get("stderr", [float("nan")])[-1],
                "eval_trials": result.get("eval_trials", 100),
                "reference": result.get("reference", {"name": "oracle", "return": result.get("oracle")}),
                "minutes": result["seconds"] / 60,  # wall-clock: these results kept no CPU time
                "commit": result.get("commit", "unknown"),
            }
        )
    return rows


def untrained(row: dict[str, Any]) -> list[float]:
    """:return: the untrained policy's return of each episode index (the curve's frame 0)"""
    return row.get("untrained") or row["episodes"][0]


def final(row: dict[str, Any]) -> list[float]:
    """:return: the trained policy's return of each episode index (the curve's last point, at the end of training)"""
    return row.get("final") or row["episodes"][-1]


def gap(row: dict[str, Any], value: float) -> float:
    """:return: ``(value - untrained) / (reference - untrained)`` on the last episode index"""
    start = untrained(row)[-1]
    return (value - start) / (row["reference"]["return"] - start)


def standard_error_share(row: dict[str, Any], n_units: int = 10) -> float:
    """
    :return: the standard error of an evaluation of ``n_units`` trials (tasks for MAML) of the trained model, as a
        share of the gap from untrained to reference: the last evaluation's, scaled from its ``eval_trials`` units
    """
    stderr = row.get("final_stderr")
    if stderr is None:
        stderrs = row.get("stderrs")
        stderr = float("nan") if not stderrs else stderrs[-1]
    return float(stderr * np.sqrt(row["eval_trials"] / n_units) / (row["reference"]["return"] - untrained(row)[-1]))


def markdown_table_of(rows: list[dict[str, Any]]) -> str:
    """The rows as the Markdown table of ``docs/results/reproduction.md``."""
    header = ["algorithm", "env", "split", "frames", "hyper-parameters", "seed", "untrained (per episode)"]
    header += ["trained (per episode)", "best curve point", "reference", "gap closed (final)"]
    header += ["gap closed (best point)", "SE@10", "minutes", "commit or folder"]
    lines = []
    for row in rows:
        last = [point[-1] for point in row["episodes"]]
        best = int(np.argmax(last))
        env, start, trained = row["env_id"].split("/")[-1], untrained(row), final(row)
        lines.append(
            [
                row["algorithm"],
                env,
                row["split"],
                f"{row['frames']:.0e}",
                row["hyperparams"],
                row["seed"],
                " / ".join(f"{v:.1f}" for v in start),
                " / ".join(f"{v:.1f}" for v in trained),
                f"{last[best]:.1f} at {row['curve_frames'][best] / 1e6:.1f}M",
                f"{row['reference']['return']:.1f}",
                f"{gap(row, trained[-1]):.0%}",
                f"{gap(row, last[best]):.0%}",
                f"{standard_error_share(row):.1%}",
                f"{row['minutes']:.0f}",
                row["commit"],
            ]
        )
    return markdown_table(header, lines)


def plot_curves(rows: list[dict[str, Any]], folder: Path) -> None:
    """One PNG per meta-training: the return of each episode index along it, the untrained and reference returns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    for row in rows:
        frames = np.array(row["curve_frames"])
        returns = np.array(row["episodes"])  # (n_points, episodes per trial; 1 for MAML)
        figure, axes = plt.subplots(figsize=(6, 3.6))
        labels = (
            ["after its inner step"]
            if row["algorithm"] == "maml"
            else [f"episode {i + 1}" for i in range(returns.shape[1])]
        )
        for index, label in enumerate(labels):
            axes.plot(frames, returns[:, index], label=label)
        axes.axhline(row["reference"]["return"], color="black", linestyle="--", label=row["reference"]["name"])
        if "still" in row["reference"]:
            axes.axhline(row["reference"]["still"], color="tab:brown", linestyle="-.", label="standing still")
        axes.axhline(untrained(row)[-1], color="grey", linestyle=":", label="untrained")
        axes.set_xlabel("meta-training frames")
        axes.set_ylabel("return per episode")
        env = row["env_id"].split("/")[-1]
        # A run with overrides of its preset is named by them: beside the preset's run, neither overwrites the other.
        changed = "" if row["hyperparams"] == "preset" else row["hyperparams"].replace(", ", "-")
        axes.set_title(f"{row['algorithm']} on {env} ({row['split']})" + (f", {row['hyperparams']}" if changed else ""))
        axes.legend(fontsize=8)
        figure.tight_layout()
        suffix = f"-{changed}" if changed else ""
        name = f"{row['algorithm']}-{env}-{row['split']}-{row['frames']:.0e}{suffix}-seed{row['seed']}"
        figure.savefig(folder / f"{name}.png", dpi=120)
        plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", type=Path, nargs="+", help="reproduction study folders (or earlier results folders)")
    parser.add_argument("--plots", type=Path, help="write each meta-training's curve as a PNG into this folder")
    parser.add_argument("--expert-frames", type=float, default=1e6, help="frames of each MuJoCo PPO expert")
    parser.add_argument("--expert-tasks", type=int, default=3, help="tasks of the split given a MuJoCo expert")
    args = parser.parse_args()
    rows = []
    for folder in args.folders:
        if not folder.is_dir():
            raise SystemExit(f"{folder} is not a folder")
        if (folder / "study.json").exists():
            rows += study_rows(folder, int(args.expert_frames), args.expert_tasks)
        else:
            rows += legacy_rows(folder)
    print(markdown_table_of(rows))
    print("RL² and VariBAD: episodes 1..k of a trial; MAML: after its inner step (earlier results: before / after).")
    print("Minutes: CPU minutes of a study's meta-training; wall-clock ones for earlier results.")
    if args.plots:
        plot_curves(rows, args.plots)


if __name__ == "__main__":
    main()
