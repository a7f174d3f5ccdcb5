"""The paper's published results (its Tables 1 to 3), to print beside a study's own."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

#: Table 1 (single task) and Table 2 (multi task): mean consistency score over OOD pairs, per domain and method.
PAPER_SCORES: dict[str, dict[str, float]] = {
    "navigation": {
        "MAML": 0.80,
        "RL²-default": -0.49,
        "RL²-GA": 0.52,
        "VariBAD-default": -0.20,
        "VariBAD-GA": 0.91,
        "MAML-CMT": 0.70,
        "RL²-CMT": 0.84,
        "VariBAD-CMT": 0.99,
    },
    "sparse-navigation": {
        "MAML": 0.00,
        "RL²-default": 0.05,
        "RL²-GA": 0.42,
        "VariBAD-default": 0.03,
        "VariBAD-GA": 0.29,
        "MAML-CMT": -0.02,
        "RL²-CMT": 0.71,
        "VariBAD-CMT": 0.79,
    },
    "cheetah-vel": {
        "MAML": 0.99,
        "RL²-default": 0.00,
        "RL²-GA": 0.78,
        "VariBAD-default": -0.05,
        "VariBAD-GA": 0.99,
        "MAML-CMT": 0.80,
        "RL²-CMT": 0.98,
        "VariBAD-CMT": 1.05,
    },
    "cheetah-vel-to-dir": {
        "MAML": 0.92,
        "RL²-default": 0.22,
        "RL²-GA": 0.80,
        "VariBAD-default": 0.27,
        "VariBAD-GA": 0.93,
        "MAML-CMT": 0.73,
        "RL²-CMT": 1.04,
        "VariBAD-CMT": 1.06,
    },
    "cheetah-ant-dir": {
        "MAML": 0.91,
        "RL²-default": 0.00,
        "RL²-GA": 0.39,
        "VariBAD-default": 0.09,
        "VariBAD-GA": 0.66,
        "MAML-CMT": 0.59,
        "RL²-CMT": 0.35,
        "VariBAD-CMT": 0.66,
    },
}

#: Table 3: frames of meta-training, single-task and multi-task adaptation per domain (MAML's own where it differs).
PAPER_BUDGETS: dict[str, dict[str, dict[str, int]]] = {
    "navigation": {
        "default": {"meta_train": 5_000_000, "adaptation": 2_000_000, "multi_task": 5_000_000},
        "maml": {"meta_train": 10_000_000, "adaptation": 2_000_000, "multi_task": 10_000_000},
    },
    "sparse-navigation": {"default": {"meta_train": 20_000_000, "adaptation": 5_000_000, "multi_task": 20_000_000}},
    "cheetah-vel": {"default": {"meta_train": 10_000_000, "adaptation": 2_000_000, "multi_task": 10_000_000}},
    "cheetah-vel-to-dir": {"default": {"meta_train": 10_000_000, "adaptation": 5_000_000, "multi_task": 10_000_000}},
    "cheetah-ant-dir": {"default": {"meta_train": 20_000_000, "adaptation": 10_000_000, "multi_task": 20_000_000}},
}

#: The paper's seeds per cell.
PAPER_SEEDS = 3

_NAMES = {
    "navigation": "2D navigation",
    "sparse-navigation": "sparse 2D navigation",
    "cheetah-vel": "cheetah velocity",
    "cheetah-vel-to-dir": "cheetah velocity -> direction",
    "cheetah-ant-dir": "cheetah direction <-> ant direction",
}


def paper_domain(train_env_ids: Sequence[str], test_env_ids: Sequence[str]) -> str | None:
    """
    :param train_env_ids: the env ids of a study's train conditions
    :param test_env_ids: the env ids of its test conditions
    :return: the paper's domain of a study with these env ids (a key of ``PAPER_SCORES``), or ``None``
    """
    train, test = (
        {env_id.split("/")[-1] for env_id in train_env_ids},
        {env_id.split("/")[-1] for env_id in test_env_ids},
    )
    if train == test == {"PointNav-v0"}:
        return "navigation"
    if train == test == {"SparsePointNav-v0"}:
        return "sparse-navigation"
    if train == test == {"HalfCheetahVel-v0"}:
        return "cheetah-vel"
    if train == {"HalfCheetahVel-v0"} and test == {"HalfCheetahDir-v0"}:
        return "cheetah-vel-to-dir"
    bodies = {"HalfCheetahDir-v0", "AntDir-v1"}
    if train <= bodies and test <= bodies and train | test == bodies:
        return "cheetah-ant-dir"
    return None


def paper_score(domain: str | None, method: str) -> float | None:
    """:return: the paper's mean consistency score of a method (its name in the tables, e.g. ``RL²-GA``), or None"""
    return None if domain is None else PAPER_SCORES[domain].get(method)


def paper_budgets(domain: str, algorithm: str) -> dict[str, int]:
    """:return: the paper's budgets of an algorithm on a domain (``meta_train``, ``adaptation``, ``multi_task``)"""
    budgets = PAPER_BUDGETS[domain]
    return budgets.get(algorithm, budgets["default"])


def frames_text(frames: float) -> str:
    """
    :return: a number of frames as a spec writes it, in the shortest exact scientific form (``1.5e6``, ``3e5``),
        or whole where that is shorter or none is exact (``800``, ``123457``)
    """
    number = int(frames)
    for digits in range(3):
        mantissa, exponent = f"{number:.{digits}e}".split("e")
        text = f"{mantissa.rstrip('0').rstrip('.') if '.' in mantissa else mantissa}e{int(exponent)}"
        if float(text) == number:
            return text if len(text) < len(str(number)) else str(number)
    return str(number)


def budget_comparison(domain: str, budgets: Mapping[str, Mapping[str, Any]], n_seeds: int) -> list[str]:
    """
    Lines that compare a study's budgets and seeds with the paper's on its domain.

    :param domain: the paper's domain (``paper_domain``)
    :param budgets: the study's budgets per algorithm (``{"rl2": {"meta_train": ..., ...}}``)
    :param n_seeds: the study's number of seeds
    """
    lines = [f"The study is on the paper's {_NAMES[domain]} domain. Its budgets against the paper's (Table 3):"]
    for algorithm, own in budgets.items():
        paper = paper_budgets(domain, algorithm)
        parts = []
        for stage in ("meta_train", "adaptation", "multi_task"):
            ratio = float(own[stage]) / paper[stage]
            parts.append(f"{stage} {frames_text(own[stage])} ({ratio:.0%} of {frames_text(paper[stage])})")
        lines.append(f"- {algorithm}: " + ", ".join(parts))
    lines.append(f"- seeds: {n_seeds} (the paper: {PAPER_SEEDS})")
    return lines
