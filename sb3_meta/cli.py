"""
The ``sb3-meta`` command: ``train``, ``adapt``, ``study``, ``report`` and ``enjoy``.

``train`` reads rl-baselines3-zoo hyper-parameter files itself (rl_zoo3's own train script rejects algorithms it does
not know before any package could register them) and writes rl-zoo's logs layout::

    LOGS/ALGO/ENV_N/best_model.zip, evaluations.npz, ENV.zip (final model), ENV/config.yml, ENV/args.yml

where ``ENV`` is the env id with ``/`` replaced by ``-`` (as rl-zoo names it). ``adapt`` and ``enjoy`` read a model
back from that layout.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_meta.adaptation import BestModelCallback, adapt_ood
from sb3_meta.common.curves import write_json_atomic
from sb3_meta.common.evaluation import evaluate_meta
from sb3_meta.consistency.backends import BACKENDS, run_study
from sb3_meta.consistency.jobs import Condition
from sb3_meta.consistency.report import write_report
from sb3_meta.consistency.spec import StudySpec
from sb3_meta.consistency.zoo import algorithm_class, load_zoo_hyperparams, make_env, make_model
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.registry import ADAPTATION_MODES, ALGORITHMS


def _number(text: str) -> int:
    # Budgets are written as 2e6 as often as 2000000.
    value = float(text)
    if value <= 0 or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a positive whole number of frames, got {text!r}")
    return int(value)


def _key_values(items: Sequence[str]) -> dict[str, Any]:
    """``key:value`` pairs as rl-zoo's ``--env-kwargs``, each value read as YAML (``split:left``, ``task:[1,0]``)."""
    parsed = {}
    for item in items:
        key, separator, value = item.partition(":")
        if not separator or not key:
            raise SystemExit(f"error: expected key:value, got {item!r}")
        parsed[key] = yaml.safe_load(value)
    return parsed


def env_folder_name(env_id: str) -> str:
    """rl-zoo's folder name of an env id: ``sb3_meta/PointNav-v0`` -> ``sb3_meta-PointNav-v0``."""
    return env_id.replace("/", "-")


def _next_run_folder(log_root: Path, env_name: str) -> Path:
    numbers = [
        int(p.name.rsplit("_", 1)[1]) for p in log_root.glob(f"{env_name}_*") if p.name.rsplit("_", 1)[1].isdigit()
    ]
    return log_root / f"{env_name}_{max(numbers, default=0) + 1}"


def train(args: argparse.Namespace) -> Path:
    """Train one model from a zoo config into the rl-zoo logs layout; :return: its run folder"""
    hyperparams = load_zoo_hyperparams(args.conf, args.env)
    env_kwargs = {**(hyperparams.get("env_kwargs") or {}), **_key_values(args.env_kwargs)}
    split = env_kwargs.pop("split", None)
    task = env_kwargs.pop("task", None)
    hyperparams["env_kwargs"] = env_kwargs
    for item, value in _key_values(args.hyperparams).items():
        hyperparams[item] = value
    budget = args.n_timesteps or int(float(hyperparams["n_timesteps"]))
    hyperparams["n_timesteps"] = budget
    # The envs are built as the study builds them; split None is the env's default split.
    env = make_env(hyperparams, args.env, split, args.seed, task, args.pad_to)
    eval_env = make_env(hyperparams, args.env, split, args.seed + 10_000, task, args.pad_to)
    model = make_model(args.algo, hyperparams, env, args.seed, verbose=args.verbose)
    env_name = env_folder_name(args.env)
    run = _next_run_folder(Path(args.log_folder) / args.algo, env_name)
    params = run / env_name
    params.mkdir(parents=True)
    (params / "config.yml").write_text(
        yaml.safe_dump({**hyperparams, "env_kwargs": {**env_kwargs, "split": split, "task": task}}, sort_keys=True)
    )
    (params / "args.yml").write_text(
        yaml.safe_dump({key: value for key, value in sorted(vars(args).items()) if key != "func"})
    )
    eval_freq = args.eval_freq or max(1, budget // 20)
    callback = BestModelCallback(
        eval_env, eval_freq=eval_freq, save_path=run, n_eval_trials=args.eval_trials, eval_seed=args.seed + 10_000
    )
    model.learn(budget, callback=callback, progress_bar=args.progress)
    model.save(run / env_name)
    print(f"Saved to {run}")
    if callback.learnt_nothing:
        print(
            f"Warning: meta-training learnt nothing: its best evaluation ({callback.best_return:.2f} at "
            f"{callback.best_frame} frames) is within the evaluation noise of the untrained model's "
            f"({callback.returns[0]:.2f}); best_model.zip is an untrained model"
        )
    return run


def _run_folder_config(model_path: Path) -> tuple[str, str, dict[str, Any]]:
    """:return: (algorithm, env id, hyper-parameters) of a model saved in the rl-zoo logs layout"""
    run = model_path.parent
    configs = list(run.glob("*/config.yml"))
    if not configs or run.parent.name not in ALGORITHMS:
        raise SystemExit(
            f"error: {model_path} is not in an rl-zoo logs folder LOGS/ALGO/ENV_N/ (with ENV/config.yml) written by "
            "`sb3-meta train`; give --algo and --env"
        )
    hyperparams = yaml.safe_load(configs[0].read_text())
    env_id = configs[0].parent.name.replace("-", "/", 1)
    return run.parent.name, env_id, hyperparams


def _load(args: argparse.Namespace) -> tuple[Any, str, dict[str, Any], str]:
    path = Path(args.model)
    if not path.exists():
        raise SystemExit(f"error: no model file {path}")
    if args.algo and args.env:
        hyperparams: dict[str, Any] = {}
        algo, env_id = args.algo, args.env
    else:
        algo, env_id, hyperparams = _run_folder_config(path)
        algo, env_id = args.algo or algo, args.env or env_id
    return algorithm_class(algo), env_id, hyperparams, algo


def adapt(args: argparse.Namespace) -> dict[str, Any]:
    """Adapt a saved model out of distribution and write the ``AdaptationResult`` as JSON."""
    cls, env_id, hyperparams, _ = _load(args)
    task = yaml.safe_load(args.task) if args.task else None
    if task is None and args.mode == "gradient":
        # Gradient adaptation needs one task: draw it from the test split, as a study does.
        space = Condition(env_id, args.split).task_space()
        task = [float(x) for x in space.sample(np.random.default_rng(args.seed))]
        print(f"Test task drawn from split {args.split!r} with seed {args.seed}: {task}")
    n_envs = args.n_envs or hyperparams.get("n_envs", 1)
    episodes_per_trial = hyperparams.get("episodes_per_trial")
    env = make_meta_vec_env(
        env_id,
        split=args.split,
        n_envs=n_envs,
        seed=args.seed,
        episodes_per_trial=episodes_per_trial,
        pad_to=args.pad_to,
        **({"task": task} if task is not None else {}),
    )
    model = cls.load(args.model, env=env)
    result = adapt_ood(
        model,
        env,
        args.mode,
        args.budget,
        eval_freq=args.eval_freq,
        n_eval_trials=args.eval_trials,
        progress_bar=args.progress,
        seed=args.seed,
    )
    data = result.to_dict()
    if args.output:
        write_json_atomic(args.output, data)
        print(f"Wrote {args.output}")
    print(json.dumps({"frames": data["curve"]["frames"], "returns": data["curve"]["returns"]}))
    return data


def study(args: argparse.Namespace) -> Path:
    """Run a study spec (resuming a previous run in the same folder), then write and print its report."""
    spec = StudySpec.from_yaml(args.spec)
    out = Path(args.output or Path("runs") / spec.name)
    print(f"Study {spec.name}: {len(spec.jobs())} jobs, results under {out}")
    run_study(
        spec, out, backend=args.backend, n_workers=args.workers, address=args.address, progress_bar=not args.no_progress
    )
    report = write_report(out, paper_rows_only=not args.all_rows)
    print((report / "summary.md").read_text())
    print(f"Report: {report / 'index.html'}")
    return report


def report(args: argparse.Namespace) -> Path:
    """Write the report of a study folder and print its summary."""
    folder = write_report(args.folder, args.output, paper_rows_only=not args.all_rows)
    print((folder / "summary.md").read_text())
    print(f"Report: {folder / 'index.html'}")
    return folder


def enjoy(args: argparse.Namespace) -> Any:
    """Run a saved model on a split and print the mean return of each episode index within a trial."""
    cls, env_id, hyperparams, _ = _load(args)
    episodes_per_trial = hyperparams.get("episodes_per_trial")
    env = make_meta_vec_env(
        env_id, split=args.split, n_envs=1, seed=args.seed, pad_to=args.pad_to, episodes_per_trial=episodes_per_trial
    )
    model = cls.load(args.model, env=env)
    if episodes_per_trial is None:
        # MAML acts on plain episodes: SB3's evaluation, one episode at a time.
        episode_mean, episode_std = evaluate_policy(
            model, env, n_eval_episodes=args.n_trials, deterministic=not args.stochastic
        )
        print(f"episode return {episode_mean:.2f} +/- {episode_std:.2f}")
        return episode_mean
    means, stds = evaluate_meta(model, env, n_trials=args.n_trials, deterministic=not args.stochastic)
    for index, (m, s) in enumerate(zip(means, stds, strict=True)):
        print(f"episode {index + 1} of the trial: return {m:.2f} +/- {s:.2f}")
    return means


def make_parser() -> argparse.ArgumentParser:
    """:return: the ``sb3-meta`` argument parser"""
    algorithms = tuple(ALGORITHMS)
    parser = argparse.ArgumentParser(prog="sb3-meta", description="Meta-RL and out-of-distribution adaptation for SB3")
    commands = parser.add_subparsers(dest="command", required=True)

    command = commands.add_parser("train", help="meta-train from an rl-zoo hyper-parameter file into logs/ALGO/ENV_N/")
    command.add_argument("--algo", required=True, choices=algorithms)
    command.add_argument("--env", required=True, help="env id, e.g. sb3_meta/PointNav-v0")
    command.add_argument(
        "-conf", "--conf-file", dest="conf", required=True, help="zoo config, e.g. zoo_configs/rl2.yml"
    )
    command.add_argument("--env-kwargs", nargs="*", default=[], help="key:value, e.g. split:left")
    command.add_argument("-params", "--hyperparams", nargs="*", default=[], help="override key:value, e.g. n_envs:8")
    command.add_argument("-n", "--n-timesteps", type=_number, default=None, help="frames (default: the config's)")
    command.add_argument("--seed", type=int, default=0)
    command.add_argument("-f", "--log-folder", default="logs")
    command.add_argument("--eval-freq", type=_number, default=None, help="frames between evaluations (budget / 20)")
    command.add_argument("--eval-trials", type=int, default=10, help="trials (episodes for MAML) per evaluation")
    command.add_argument("--pad-to", default=None, help="pad observation and action to those of this env id")
    command.add_argument("--progress", action="store_true", help="show a progress bar")
    command.add_argument("--verbose", type=int, default=1)
    command.set_defaults(func=train)

    command = commands.add_parser("adapt", help="adapt a saved model out of distribution, write the curve as JSON")
    command.add_argument("model", help="a model zip, e.g. logs/rl2/sb3_meta-PointNav-v0_1/best_model.zip")
    command.add_argument("--split", required=True, help="the test split, e.g. right")
    command.add_argument("--mode", required=True, choices=ADAPTATION_MODES)
    command.add_argument("--budget", required=True, type=_number, help="adaptation frames, e.g. 2e6")
    command.add_argument(
        "--task", default=None, help="the test task for --mode gradient, e.g. [1.0,0.0] (default: drawn from the split)"
    )
    command.add_argument("--algo", choices=algorithms, default=None, help="default: read from the logs folder")
    command.add_argument("--env", default=None, help="default: read from the logs folder")
    command.add_argument("--n-envs", type=int, default=None, help="default: the model's config")
    command.add_argument("--eval-freq", type=_number, default=None, help="frames between evaluations")
    command.add_argument("--eval-trials", type=int, default=10)
    command.add_argument("--pad-to", default=None)
    command.add_argument("--seed", type=int, default=0)
    command.add_argument("-o", "--output", default=None, help="write the AdaptationResult JSON here")
    command.add_argument("--progress", action="store_true")
    command.set_defaults(func=adapt)

    command = commands.add_parser("study", help="run a study spec (resumable), then write and print its report")
    command.add_argument("spec", help="a study spec, e.g. studies/navigation-quick.yml")
    command.add_argument("-o", "--output", default=None, help="output folder (default runs/NAME)")
    command.add_argument("--backend", choices=BACKENDS, default="local")
    command.add_argument("--address", default=None, help="Ray cluster address, e.g. auto")
    command.add_argument("--workers", type=int, default=None, help="jobs at once (default: one per core)")
    command.add_argument("--no-progress", action="store_true", help="no progress bars")
    command.add_argument(
        "--all-rows", action="store_true", help="also show rows that are not the paper's (MAML-frozen) in the report"
    )
    command.set_defaults(func=study)

    command = commands.add_parser("report", help="write heatmaps, summary tables and curves of a study folder")
    command.add_argument("folder", help="the study's output folder, e.g. runs/navigation-quick")
    command.add_argument("-o", "--output", default=None, help="report folder (default FOLDER/report)")
    command.add_argument(
        "--all-rows", action="store_true", help="also show rows that are not the paper's (MAML-frozen) in the report"
    )
    command.set_defaults(func=report)

    command = commands.add_parser("enjoy", help="run a saved model and print its return per episode of a trial")
    command.add_argument("model", help="a model zip in an rl-zoo logs folder")
    command.add_argument("--split", default=None, help="the split to run on (default: the env's)")
    command.add_argument("--algo", choices=algorithms, default=None)
    command.add_argument("--env", default=None)
    command.add_argument("--n-trials", type=int, default=10)
    command.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    command.add_argument("--pad-to", default=None)
    command.add_argument("--seed", type=int, default=0)
    command.set_defaults(func=enjoy)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sb3-meta`` console script."""
    args = make_parser().parse_args(argv)
    try:
        args.func(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
