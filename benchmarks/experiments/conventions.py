"""
How much the conventions a paper leaves open move a study's Table 1 row, computed from a study folder's report
(``report/pairs.csv``) and results, nothing rerun.

- Rates: sb3-meta's means leave out the rates of flagged pairs (an adapted curve that never rises above ``R_init``,
  or one with ``score <= 0`` and ``rate > 1``: it peaks early because it then falls); the paper keeps every pair's
  rate, at most 100 (``t_scratch / (t_adapted + 0.01)``). Both means are printed.
- In-context return: sb3-meta scores the mean return of a trial's episodes; the scores of its first and of its last
  episode are printed beside it.

    python benchmarks/experiments/conventions.py docs/results/navigation [--seeds 0]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table


def _slug(env_id: str) -> str:
    return env_id.split("/")[-1].replace("-", "_")


def episode_returns(folder: Path, row: dict[str, str]) -> list[float]:
    """:return: the mean return of each episode of the trials of an in-context pair's last evaluation"""
    name = (
        f"{row['algorithm']}_in_context_{_slug(row['train_env'])}_{row['train_split']}_to_"
        f"{_slug(row['test_env'])}_{row['test_split']}_s{row['seed']}-*.json"
    )
    (path,) = sorted((folder / "results" / "adapt").glob(name))
    episodes = json.loads(path.read_text())["result"]["episode_returns"][-1]
    # The trial mean is the return the report scored: a check that the file is the pair's.
    assert math.isclose(np.mean(episodes), float(row["adapted_return"]), rel_tol=1e-9), path
    return [float(value) for value in episodes]


def _score(value: float, row: dict[str, str]) -> float:
    init = float(row["init_return"])
    return (value - init) / (float(row["baseline_return"]) - init)


def _mean(values: list[float]) -> str:
    values = [value for value in values if not math.isnan(value)]
    return f"{np.mean(values):.2f} ({len(values)})" if values else "n/a"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a study folder with a report (sb3-meta report FOLDER)")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="these seeds only (default: all)")
    args = parser.parse_args()
    with open(args.folder / "report" / "pairs.csv") as file:
        rows = [row for row in csv.DictReader(file) if row["ood"] == "True" and row["meta_learnt_nothing"] != "True"]
    if args.seeds is not None:
        rows = [row for row in rows if int(row["seed"]) in args.seeds]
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
    print(f"{args.folder}: means over OOD pairs (the number of pairs each mean takes in brackets)\n")
    print(markdown_table(header, table))


if __name__ == "__main__":
    main()
