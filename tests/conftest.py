"""Test-wide settings and fixtures: one torch thread per process (more made reference implementations several times
slower here)."""

from pathlib import Path
from typing import Any

import pytest
import torch

torch.set_num_threads(1)


@pytest.fixture
def undrawn_figures(monkeypatch):
    """
    A report's figures are built but not drawn, each written as an empty PNG and PDF: for tests of which figures a
    report writes, not of how they look (``test_report_files`` and ``test_figures.py`` draw them).
    """
    from sb3_meta.consistency import figures

    def save(figure: Any, path: Path) -> list[Path]:
        path.parent.mkdir(parents=True, exist_ok=True)
        paths = [path, path.with_suffix(".pdf")]
        for written in paths:
            written.touch()
        return paths

    monkeypatch.setattr(figures, "save", save)
