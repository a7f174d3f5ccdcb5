"""
What the benchmark scripts share: the best wall time of repeated calls, and Markdown tables.

The scripts under ``speed/`` measure how fast the package runs; those under ``experiments/`` measure what it learns.
Each script puts this folder on its import path to import this module, so that it runs as a file from anywhere.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence

import torch as th


def best_seconds(function: Callable[[], object], repeats: int = 3, device: str = "cpu") -> float:
    """
    :param function: what to time
    :param repeats: timed calls
    :param device: the torch device ``function`` runs on (CUDA is synchronised before each clock read)
    :return: the best wall time of ``repeats`` calls of ``function``, after one untimed call (allocator, first-call
        costs)
    """

    def timed() -> float:
        start = time.perf_counter()
        function()
        if device.startswith("cuda"):
            th.cuda.synchronize()
        return time.perf_counter() - start

    timed()
    return min(timed() for _ in range(repeats))


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """
    :param header: the column names
    :param rows: the cells of each row (formatted already, or anything ``str`` formats)
    :return: a Markdown table, its columns padded to their widest cell so that it also reads as plain text
    """
    cells = [[str(cell) for cell in row] for row in rows]
    for row in cells:
        if len(row) != len(header):
            raise ValueError(f"A row of {len(row)} cells for {len(header)} columns: {row}")
    widths = [max([len(name), *(len(row[i]) for row in cells)]) for i, name in enumerate(header)]
    lines = ["| " + " | ".join(name.ljust(width) for name, width in zip(header, widths, strict=True)) + " |"]
    lines.append("|" + "|".join("-" * (width + 2) for width in widths) + "|")
    lines += [
        "| " + " | ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True)) + " |" for row in cells
    ]
    return "\n".join(lines)
