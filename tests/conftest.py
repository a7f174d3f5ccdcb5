"""Test-wide settings and fixtures: one torch thread per process (more made reference implementations several times
slower here)."""

import multiprocessing
import os
from pathlib import Path
from typing import Any

import pytest
import torch

torch.set_num_threads(1)
# SB3's SubprocVecEnv forks its workers from a forkserver: with SB3 and the envs imported there once, a worker starts
# in a fraction of a second rather than importing torch anew (about 1.5 s each).
multiprocessing.set_forkserver_preload(["stable_baselines3.common.vec_env.subproc_vec_env", "sb3_meta.envs"])


@pytest.fixture
def undrawn_figures(monkeypatch):
    """
    A report's figures are built but not drawn, each written as an empty PNG and PDF: for tests of which figures a
    report writes, not of how they look (``test_report_files`` and ``test_figures.py`` draw them).
    """
    from sb3_meta.consistency.report import figures

    def save(figure: Any, path: Path) -> list[Path]:
        path.parent.mkdir(parents=True, exist_ok=True)
        paths = [path, path.with_suffix(".pdf")]
        for written in paths:
            written.touch()
        return paths

    monkeypatch.setattr(figures, "save", save)


@pytest.fixture
def local_ray(monkeypatch):
    """
    A local Ray cluster of 2 CPUs for the test. Its workers import this repository (the job functions of
    ``tests.helpers`` and the test modules): they inherit ``PYTHONPATH`` from this process, which starts them about
    4 s sooner than a ``runtime_env`` that sets it.
    """
    import ray

    repo = str(Path(__file__).resolve().parents[1])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [repo, os.environ.get("PYTHONPATH")])))
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        yield ray
    finally:
        ray.shutdown()
