"""
How much the conventions a paper leaves open move a study's Table 1 row, computed from a study folder's report
(``report/pairs.csv``) and results, nothing rerun.

- Rates: sb3-meta's means leave out the rates of flagged pairs (an adapted curve that never rises above ``R_init``,
  or one with ``score <= 0`` and ``rate > 1``: it peaks early because it then falls); the paper keeps every pair's
  rate, at most 100 (``t_scratch / (t_adapted + 0.01)``). Both means are printed.
- In-context return: sb3-meta scores the mean return of a trial's episodes; the scores of its first and of its last
  episode are printed beside it.
- The anchor: with ``--experts FOLDER``, every pair is scored again against the experts of another study folder on
  the same test tasks (their ``R_init`` and peak), the adapted returns and curves unchanged, e.g. against experts
  retrained under another initialisation.

    python benchmarks/experiments/conventions.py results/navigation [--seeds 0] [--experts FOLDER] [--report DIR]

It reads the folder's report as written: adaptations that ran after it are left out, and it says how many.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import sys
from pathlib import Path

import numpy as np

from sb3_meta.consistency.study import Condition, Job, ResultStore
from sb3_meta.metrics import (
    LearningCurve,
    consistency_rate,
    consistency_score,
    fast_without_gain,
    never_above_init,
    peak_return,
)

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table


@functools.cache
def _adaptations(folder: Path) -> list[tuple[Job, dict]]:
    return [(job, result) for job, result in ResultStore(folder).records() if job.kind == "adapt"]


def adaptation_result(folder: Path, row: dict[str, str], mode: str) -> dict:
    """:return: the stored result of a ``pairs.csv`` row's adaptation in ``mode``, found by its job record"""
    train, test = Condition(row["train_env"], row["train_split"]), Condition(row["test_env"], row["test_split"])
    pair = (row["algorithm"], mode, train, test, int(row["seed"]))
    (result,) = (
        result
        for job, result in _adaptations(folder)
        if (job.algorithm, job.mode, job.train, job.test, job.seed) == pair
    )
    return result


def episode_returns(folder: Path, row: dict[str, str]) -> list[float]:
    """:return: the mean return of each episode of the trials of an in-context pair's last evaluation"""
    episodes = adaptation_result(folder, row, "in_context")["episode_returns"][-1]
    # The trial mean is the return the report scored: a check that the result is the pair's.
    assert math.isclose(np.mean(episodes), float(row["adapted_return"]), rel_tol=1e-9), row
    return [float(value) for value in episodes]


def _score(value: float, row: dict[str, str]) -> float:
    init = float(row["init_return"])
    return (value - init) / (float(row["baseline_return"]) - init)


def _curve(result: dict) -> LearningCurve:
    curve = result["curve"]
    return LearningCurve(curve["frames"], curve["returns"], curve.get("stderrs"))


def expert_curves(folder: Path) -> dict[tuple[str, str, str], LearningCurve]:
    """:return: the expert curves of a study folder by ``(algorithm, test split, seed)``"""
    curves = {}
    for path in sorted((folder / "results" / "expert").glob("*.json")):
        job = json.loads(path.read_text())
        curves[(job["job"]["algorithm"], job["job"]["test"]["split"], str(job["job"]["seed"]))] = _curve(job["result"])
    return curves


def rescored(folder: Path, rows: list[dict[str, str]], experts: dict) -> list[dict[str, str]]:
    """:return: the rows with score, rate, ``init_return`` and ``baseline_return`` from ``experts`` (where they have
    the pair's expert; other rows are left out)"""
    out = []
    for row in rows:
        expert = experts.get((row["algorithm"], row["test_split"], row["seed"]))
        if expert is None:
            continue
        init = expert.returns[0]
        mode = row["mode"]
        result = adaptation_result(folder, row, mode)
        adapted, budget = _curve(result), float(result["budget"])
        score = consistency_score(float(row["adapted_return"]), expert, init)
        rate = math.nan if mode == "in_context" else consistency_rate(adapted, expert, init, budget)
        out.append(
            {
                **row,
                "score": str(score),
                "rate": str(rate),
                "init_return": str(init),
                "baseline_return": str(peak_return(expert)),
                "never_above_init": str(never_above_init(adapted, init)),
                "fast_without_gain": str(fast_without_gain(score, rate)),
            }
        )
    return out


def _mean(values: list[float]) -> str:
    values = [value for value in values if not math.isnan(value)]
    return f"{np.mean(values):.2f} ({len(values)})" if values else "n/a"


def missing_from_report(folder: Path, rows: list[dict[str, str]]) -> int:
    """:return: how many scored adaptations (in context, gradient) of the folder's results have no row in ``rows``"""
    reported = {
        (row["algorithm"], row["mode"], row["train_split"], row["test_split"], int(row["seed"])) for row in rows
    }
    return sum(
        (job.algorithm, job.mode, job.train.split, job.test.split, job.seed) not in reported
        for job, _ in _adaptations(folder)
        if job.mode in ("in_context", "gradient")
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a study folder with a report (sb3-meta report FOLDER)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="these seeds only (default: all)")
    parser.add_argument("--experts", type=Path, default=None, help="score against this study folder's experts")
    parser.add_argument(
        "--report", type=Path, default=None, help="the folder's report, if written elsewhere (default: FOLDER/report)"
    )
    args = parser.parse_args()
    report = args.report or args.folder / "report"
    with open(report / "pairs.csv") as file:
        every = list(csv.DictReader(file))
    # A report written before the last jobs landed leaves them out of every mean below without a word.
    missing = missing_from_report(args.folder, every)
    if missing:
        print(
            f"Warning: {missing} adaptations of {args.folder} have no row in {report / 'pairs.csv'}, written before "
            f"they ran; `sb3-meta report {args.folder}` brings it up to date.",
            file=sys.stderr,
        )
    rows = [row for row in every if row["ood"] == "True" and row["meta_learnt_nothing"] != "True"]
    if args.seeds is not None:
        rows = [row for row in rows if int(row["seed"]) in args.seeds]
    if args.experts is not None:
        rows = rescored(args.folder, rows, expert_curves(args.experts))
    table = []
    for method in dict.fromkeys(row["method"] for row in rows):
        pairs = [row for row in rows if row["method"] == method]
        scores = [float(row["score"]) for row in pairs]
        cells = [method, str(len(pairs)), _mean(scores)]
        if pairs[0]["mode"] == "in_context":
            trials = [episode_returns(args.folder, row) for row in pairs]
            cells += [_mean([_score(t[0], r) for t, r in zip(trials, pairs, strict=True)])]
            cells += [_mean([_score(t[-1], r) for t, r in zip(trials, pairs, strict=True)]), "", ""]
        else:
            flagged = [row["never_above_init"] == "True" or row["fast_without_gain"] == "True" for row in pairs]
            rates = [float(row["rate"]) for row in pairs]
            kept = [rate for rate, flag in zip(rates, flagged, strict=True) if not flag]
            cells += ["", "", _mean(kept), _mean(rates)]
        table.append(cells)
    header = [
        "method",
        "OOD pairs",
        "score (trial mean)",
        "score (first episode)",
        "score (last episode)",
        "rate, flagged left out",
        "rate, every pair",
    ]
    against = "" if args.experts is None else f", scored against the experts of {args.experts}"
    print(f"{args.folder}{against}: means over OOD pairs (the number of pairs each mean takes in brackets)\n")
    print(markdown_table(header, table))


if __name__ == "__main__":
    main()
