"""
The ``sb3-meta`` command: rl-zoo's ``train``, ``enjoy`` and ``record-video`` with sb3-meta's algorithms, and
``adapt``, ``calibrate``, ``study`` and ``report``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn
from unittest import mock

import gymnasium as gym
import numpy as np
import yaml

from sb3_meta.adaptation import adapt_ood
from sb3_meta.common.checkpoints import checkpoint_algorithm
from sb3_meta.common.files import write_json_atomic
from sb3_meta.common.presets import algorithm_class
from sb3_meta.common.snapshots import DEFAULT_SNAPSHOT_SECONDS
from sb3_meta.consistency.report.values import MEASURES
from sb3_meta.consistency.report.write import write_report
from sb3_meta.consistency.study.backends import BACKENDS, StudyError, run_study
from sb3_meta.consistency.study.estimate import estimate_study, estimate_table
from sb3_meta.consistency.study.jobs import JOB_KINDS, Condition
from sb3_meta.consistency.study.spec import SETTINGS, StudySpec
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.metrics.aggregates import N_RESAMPLES
from sb3_meta.registry import ADAPT_OOD_MODES, ALGORITHMS, AUTO_MODE, GRADIENT_MODES

#: What a wrong input raises besides a bad argument (``UsageError``): rl-zoo's checks (``ValueError`` and asserts), the
#: algorithms (``TypeError`` for an unknown hyper-parameter) and the Python expressions rl-zoo evaluates in
#: ``--env-kwargs``, ``--hyperparams`` and ``policy_kwargs`` (``NameError``, ``SyntaxError``).
INPUT_ERRORS = (ValueError, TypeError, OSError, AssertionError, NameError, SyntaxError, yaml.YAMLError, gym.error.Error)
#: What ``sb3-meta --help`` says of rl-zoo's scripts (``sb3_meta.rl_zoo.SCRIPTS``).
SCRIPT_HELP = {
    "train": "meta-train with rl-zoo's train script into LOGS/ALGO/ENV_N/ (rl-zoo's arguments: see --help)",
    "enjoy": "run a trained model with rl-zoo's enjoy script (rl-zoo's arguments: see --help)",
    "record-video": "save a video of a trained model with rl-zoo's record_video script (navigation draws its frames)",
}


class UsageError(Exception):
    """A bad command-line argument, with argparse's message (``PROG: error: ...``)."""


def _raise_usage_error(parser: argparse.ArgumentParser, message: str) -> NoReturn:
    raise UsageError(f"{parser.prog}: error: {message}")


def _number(text: str) -> int:
    # Budgets are written as 2e6 as often as 2000000.
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0 or value != int(value):
        raise argparse.ArgumentTypeError(f"expected a positive whole number of frames, got {text!r}")
    return int(value)


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _seconds(text: str, zero: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero):
        accepted = "a number of seconds, 0 or more" if zero else "a positive number of seconds"
        raise argparse.ArgumentTypeError(f"expected {accepted}, got {text!r}")
    return value


def _check_output_file(output: str | None) -> None:
    """Refuse an output path where no file can be written, before any work is done."""
    if output is not None and Path(output).is_dir():
        raise ValueError(f"-o {output} is a folder; give the result file's path, e.g. {Path(output) / 'result.json'}")


def _check_task(task: Any, env_id: str, split: str) -> None:
    """Refuse a ``--task`` that is not a task of the test split (a typo would otherwise adapt to another task)."""
    space = Condition(env_id, split).task_space()
    try:
        inside = space.contains(np.asarray(task, dtype=np.float64))
    except (TypeError, ValueError):
        inside = False
    if not inside:
        raise ValueError(
            f"--task {task!r} is not a task of split {split!r} of {env_id} ({space!r}); give one of its tasks, "
            "or the split it belongs to"
        )


def _algorithm_of(path: Path) -> str:
    """:return: the registry name of the algorithm that saved a checkpoint; ``ValueError`` for another package's"""
    found = checkpoint_algorithm(path)
    for name in ALGORITHMS:
        if algorithm_class(name).__name__ == found:
            return name
    raise ValueError(f"{path} is not a checkpoint of an sb3-meta algorithm ({', '.join(ALGORITHMS)})")


def _logs_env(args: argparse.Namespace, env_id: str, hyperparams: dict[str, Any], task: Any) -> Any:
    """The test env of a model without a recorded env, from its rl-zoo run's config (trials and padding)."""
    if task is None and args.mode in (*GRADIENT_MODES, AUTO_MODE):
        # Gradient (and auto) adaptation needs one task: draw it from the test split, as a study does.
        space = Condition(env_id, args.split).task_space()
        task = [float(x) for x in space.sample(np.random.default_rng(args.seed))]
    env_kwargs = hyperparams.get("env_kwargs") or {}
    return make_meta_vec_env(
        env_id,
        split=args.split,
        n_envs=args.n_envs or hyperparams.get("n_envs", 1),
        seed=args.seed,
        episodes_per_trial=env_kwargs.get("episodes_per_trial"),
        pad_to=args.pad_to or env_kwargs.get("pad_to"),
        **({"task": task} if task is not None else {}),
    )


def adapt(args: argparse.Namespace) -> dict[str, Any]:
    """
    Adapt a saved model out of distribution and write the ``AdaptationResult`` as JSON. The checkpoint records the
    env it was meta-trained on (env id, trials, padding), so it adapts from anywhere; an older checkpoint needs its
    rl-zoo logs folder (``config.yml``) or ``--algo`` and ``--env``.
    """
    path = Path(args.model)
    if not path.is_file():
        raise FileNotFoundError(f"No model file {path}")
    _check_output_file(args.output)
    model = algorithm_class(args.algo or _algorithm_of(path)).load(path)
    task = yaml.safe_load(args.task) if args.task else None
    options = {
        "eval_freq": args.eval_freq,
        "n_eval_trials": args.eval_trials,
        "progress_bar": args.progress,
        "seed": args.seed,
        "switch_to": args.switch_to,
    }
    if model.meta_env is not None and args.n_envs is None and args.pad_to is None:
        if task is not None:
            _check_task(task, args.env or model.meta_env["env_id"], args.split)
        result = adapt_ood(model, None, args.mode, args.budget, split=args.split, task=task, env_id=args.env, **options)
    else:
        if args.env is None and model.meta_env is None:
            from sb3_meta.rl_zoo import trained_run  # rl-zoo's logs reader, loaded when used (see _run)

            _, env_id, hyperparams = trained_run(path)
        else:
            env_id = args.env or model.meta_env["env_id"]
            hyperparams = {"n_envs": model.n_envs, "env_kwargs": dict(model.meta_env or {})}
        if task is not None:
            _check_task(task, env_id, args.split)
        env = _logs_env(args, env_id, hyperparams, task)
        result = adapt_ood(model, env, args.mode, args.budget, **options)
    if result.task is not None and task is None:
        print(f"Test task drawn from split {args.split!r} with seed {args.seed}: {result.task}")
    data = result.to_dict()
    if args.output:
        write_json_atomic(args.output, data)
        print(f"Wrote {args.output}")
    print(json.dumps({"frames": data["curve"]["frames"], "returns": data["curve"]["returns"]}))
    return data


def calibrate(args: argparse.Namespace) -> dict[str, Any]:
    """
    Calibrate the OOD detector of ``adapt --mode auto`` on held-in tasks of the checkpoint's meta-training split
    (``model.calibrate_ood``) and save the checkpoint with it, in place or to ``--output``.
    """
    path = Path(args.model)
    if not path.is_file():
        raise FileNotFoundError(f"No model file {path}")
    model = algorithm_class(args.algo or _algorithm_of(path)).load(path)
    calibration = model.calibrate_ood(
        n_tasks=args.n_tasks,
        max_trials=args.max_trials,
        min_trials=args.min_trials,
        false_alarm_rate=args.false_alarm_rate,
        seed=args.seed,
    )
    output = Path(args.output or path)
    model.save(output)
    print(f"OOD threshold {calibration.threshold:.3f} on {args.n_tasks} held-in tasks of split {calibration.split!r}")
    print(f"Wrote {output}")
    return calibration.to_dict()


def study(args: argparse.Namespace) -> Path | None:
    """
    Run a study spec (resuming a previous run in the same folder), then write and print its report; with
    ``--dry-run``, print its jobs and the core-hours they need at this machine's speeds instead.
    """
    spec = StudySpec.from_yaml(args.spec)
    if any(option is not None for option in (args.seeds, args.setting, args.kinds, args.algorithms)):
        spec = spec.restricted(args.seeds, args.setting, args.kinds, args.algorithms)
    out = Path(args.output or Path("runs") / spec.name)
    if args.dry_run:
        # The folder keeps the calibrations even before any job has run, so that the run's next dry-run measures
        # nothing again (minutes per algorithm on Meta-World).
        estimates = estimate_study(spec, progress=True, root=out, recalibrate=args.recalibrate)
        print(f"Study {spec.name}: {len(spec.jobs())} jobs")
        print(estimate_table(estimates, args.workers or os.cpu_count() or 1))
        return None
    print(f"Study {spec.name}: {len(spec.jobs())} jobs, results under {out}")
    run_study(
        spec,
        out,
        backend=args.backend,
        n_workers=args.workers,
        address=args.address,
        progress_bar=not args.no_progress,
        time_limit=args.job_time_limit,
        snapshot_every=None if args.snapshot_every == 0 else args.snapshot_every,
    )
    report = write_report(
        out, paper_rows_only=not args.all_rows, measure=args.measure, learned_shift=not args.no_learned_shift
    )
    print((report / "overview.md").read_text())
    print(f"Report: {report / 'index.html'}")
    return report


def report(args: argparse.Namespace) -> Path:
    """Write the report of a study folder and print its summary."""
    folder = write_report(
        args.folder,
        args.output,
        paper_rows_only=not args.all_rows,
        resamples=args.resamples,
        figures=not args.no_figures,
        measure=args.measure,
        learned_shift=not args.no_learned_shift,
    )
    print((folder / "overview.md").read_text())
    print(f"Report: {folder / 'index.html'}")
    return folder


def _add_learned_shift_flag(command: argparse.ArgumentParser) -> None:
    command.add_argument(
        "--no-learned-shift",
        action="store_true",
        help="leave out the report's learned shift, which runs the study's VariBAD checkpoints on every test split the "
        "first time (many minutes on Meta-World's long trials); its columns are then empty",
    )


def make_parser() -> argparse.ArgumentParser:
    """:return: the ``sb3-meta`` argument parser (``train`` and ``enjoy`` leave their arguments to rl-zoo's scripts)"""
    algorithms = tuple(ALGORITHMS)
    verbose = argparse.ArgumentParser(add_help=False)
    verbose.add_argument(
        "--verbose", action="store_true", default=argparse.SUPPRESS, help="print the traceback of an error"
    )
    parser = argparse.ArgumentParser(
        prog="sb3-meta", description="Meta-RL and out-of-distribution adaptation for SB3", parents=[verbose]
    )
    parser.set_defaults(verbose=False)
    commands = parser.add_subparsers(dest="command", required=True)
    for script, text in SCRIPT_HELP.items():
        commands.add_parser(script, help=text, add_help=False)

    command = commands.add_parser(
        "adapt", help="adapt a saved model out of distribution, write the curve as JSON", parents=[verbose]
    )
    command.add_argument("model", help="a model zip, e.g. logs/rl2/sb3_meta-PointNav-v0_1/best_model.zip")
    command.add_argument("--split", required=True, help="the test split, e.g. right")
    command.add_argument(
        "--mode",
        required=True,
        choices=ADAPT_OOD_MODES,
        help="auto calibrates on the meta-training split if the model has no calibration (sb3-meta calibrate)",
    )
    command.add_argument("--budget", required=True, type=_number, help="adaptation frames, e.g. 2e6")
    command.add_argument(
        "--switch-to", choices=GRADIENT_MODES, default="gradient", help="the mode --mode auto switches to"
    )
    command.add_argument(
        "--task",
        default=None,
        help="the test task for --mode gradient or auto, e.g. [1.0,0.0] (default: drawn from the split)",
    )
    command.add_argument("--algo", choices=algorithms, default=None, help="default: read from the checkpoint")
    command.add_argument("--env", default=None, help="the test env id (default: the meta-training env)")
    command.add_argument("--n-envs", type=_count, default=None, help="default: the model's config")
    command.add_argument("--eval-freq", type=_number, default=None, help="frames between evaluations")
    command.add_argument("--eval-trials", type=_count, default=10, help="trials per evaluation (default 10)")
    command.add_argument("--pad-to", default=None, help="default: the pad_to env kwarg of the training run")
    command.add_argument("--seed", type=int, default=0)
    command.add_argument("-o", "--output", default=None, help="write the AdaptationResult JSON here")
    command.add_argument("--progress", action="store_true")
    command.set_defaults(func=adapt)

    command = commands.add_parser(
        "calibrate",
        help="calibrate the OOD detector of adapt --mode auto on held-in tasks, save it in the checkpoint",
        parents=[verbose],
    )
    command.add_argument("model", help="a model zip, e.g. logs/rl2/sb3_meta-PointNav-v0_1/best_model.zip")
    command.add_argument("--algo", choices=algorithms, default=None, help="default: read from the checkpoint")
    command.add_argument("--n-tasks", type=_count, default=20, help="held-in tasks of the meta-training split")
    command.add_argument("--max-trials", type=_count, default=5, help="interaction trials of the in-context phase")
    command.add_argument("--min-trials", type=_count, default=1, help="the first trial after which auto may switch")
    command.add_argument("--false-alarm-rate", type=float, default=0.05, help="at least 1 / (n_tasks + 1)")
    command.add_argument("--seed", type=int, default=0)
    command.add_argument("-o", "--output", default=None, help="save the calibrated model here (default: in place)")
    command.set_defaults(func=calibrate)

    command = commands.add_parser(
        "study", help="run a study spec (resumable), then write and print its report", parents=[verbose]
    )
    command.add_argument("spec", help="a study spec, e.g. studies/navigation-quick.yml")
    command.add_argument("-o", "--output", default=None, help="output folder (default runs/NAME)")
    command.add_argument("--backend", choices=BACKENDS, default="local")
    command.add_argument("--address", default=None, help="Ray cluster address, e.g. auto")
    command.add_argument("--workers", type=_count, default=None, help="jobs at once (default: one per core)")
    command.add_argument("--no-progress", action="store_true", help="no progress bars")
    command.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="run these seeds of the study only (default: all)"
    )
    command.add_argument(
        "--setting", choices=tuple(SETTINGS), default=None, help="run one of the paper's settings only (default: both)"
    )
    command.add_argument(
        "--algorithms", nargs="+", default=None, help="run these algorithms of the study only (default: all)"
    )
    command.add_argument(
        "--kinds",
        nargs="+",
        choices=JOB_KINDS,
        default=None,
        help="run the jobs of these kinds only, e.g. expert for the single-task baselines (default: all)",
    )
    command.add_argument(
        "--job-time-limit",
        type=_seconds,
        default=None,
        metavar="SECONDS",
        help="a job running longer fails (reported with the others; a rerun retries it); default: no limit",
    )
    command.add_argument(
        "--snapshot-every",
        type=functools.partial(_seconds, zero=True),
        default=DEFAULT_SNAPSHOT_SECONDS,
        metavar="SECONDS",
        help="seconds between the training snapshots from which a killed job resumes (0: none, it starts over); "
        f"default {DEFAULT_SNAPSHOT_SECONDS:g}",
    )
    command.add_argument(
        "--dry-run",
        action="store_true",
        help="print the jobs and an estimate of their core-hours from a short calibration on this machine; run nothing "
        "(with an existing output folder: what is left, and the calibrations kept in its calibration.json)",
    )
    command.add_argument(
        "--recalibrate",
        action="store_true",
        help="with --dry-run: measure the calibrations again instead of reading those the output folder keeps",
    )
    command.add_argument(
        "--all-rows", action="store_true", help="also show rows that are not the paper's (MAML-frozen) in the report"
    )
    command.add_argument(
        "--measure",
        choices=MEASURES,
        default="return",
        help="compute the report's metrics on the evaluation return (default) or on the success rate (Meta-World)",
    )
    _add_learned_shift_flag(command)
    command.set_defaults(func=study)

    command = commands.add_parser(
        "report", help="write heatmaps, summary tables and curves of a study folder", parents=[verbose]
    )
    command.add_argument("folder", help="the study's output folder, e.g. runs/navigation-quick")
    command.add_argument("-o", "--output", default=None, help="report folder (default FOLDER/report)")
    command.add_argument(
        "--all-rows", action="store_true", help="also show rows that are not the paper's (MAML-frozen) in the report"
    )
    command.add_argument(
        "--no-figures", action="store_true", help="the tables and CSVs only, without heatmaps, curves and plots"
    )
    _add_learned_shift_flag(command)
    command.add_argument(
        "--resamples",
        type=_count,
        default=N_RESAMPLES,
        metavar="N",
        help=f"bootstrap resamples of the confidence intervals (default {N_RESAMPLES}; fewer: quicker, rougher)",
    )
    command.add_argument(
        "--measure",
        choices=MEASURES,
        default="return",
        help="compute the metrics on the evaluation return (the paper's, default) or on the success rate (Meta-World)",
    )
    command.set_defaults(func=report)
    return parser


def _run(args: argparse.Namespace, rest: Sequence[str]) -> None:
    if args.command in SCRIPT_HELP:
        # rl-zoo (its hub and optimisation code too) is loaded for its scripts only: studies and reports need none.
        from sb3_meta.rl_zoo import run

        run(args.command, rest, prog=f"sb3-meta {args.command}")
    elif rest:
        raise UsageError(f"sb3-meta {args.command}: error: unrecognized arguments: {' '.join(rest)}")
    else:
        args.func(args)


def _one_line(error: BaseException) -> str:
    message = " ".join(str(error).split()) or type(error).__name__
    if isinstance(error, NameError | SyntaxError):
        message += (
            " (rl-zoo reads the values of --env-kwargs and --hyperparams as Python: quote strings, "
            "e.g. split:\"'left'\")"
        )
    return message


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sb3-meta`` console script; :return: the exit status, 2 for an error in the input"""
    verbose = False
    # argparse's error() prints the usage and exits; raising instead makes a bad argument, to our parser or to
    # rl-zoo's, one line.
    with mock.patch.object(argparse.ArgumentParser, "error", _raise_usage_error):
        try:
            args, rest = make_parser().parse_known_args(argv)
            verbose = args.verbose
            _run(args, rest)
        except UsageError as error:
            print(error, file=sys.stderr)
            return 2
        except StudyError as error:
            # Jobs failed after the others ran: their list is the message (a rerun retries them).
            if verbose:
                traceback.print_exc()
            print(f"sb3-meta: error: {error}", file=sys.stderr)
            return 1
        except INPUT_ERRORS as error:
            if verbose:
                traceback.print_exc()
            print(f"sb3-meta: error: {_one_line(error)}", file=sys.stderr)
            return 2
    return 0
