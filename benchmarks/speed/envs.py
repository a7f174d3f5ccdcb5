"""Frames per second of the meta-envs' vectorised forms; prints a table.

    python benchmarks/speed/envs.py [--seconds 3]

Each row steps its VecEnv with pre-drawn random actions for about ``--seconds`` of wall time. Rows run one after
another in this process, so ratios between rows of one run are the figures to quote on a shared machine.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from sb3_meta.envs import make_meta_vec_env

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import markdown_table


def frames_per_second(make: Callable[[], VecEnv], seconds: float) -> float:
    env = make()
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (256, env.num_envs, env.action_space.shape[0])).astype(np.float32)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for block in range(0, 256, 64):
            for action in actions[block : block + 64]:
                env.step(action)
            steps += 64
    elapsed = time.perf_counter() - start
    env.close()
    return steps * env.num_envs / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0, help="wall time per row")
    args = parser.parse_args()

    nav = "sb3_meta/PointNav-v0"
    rows: list[tuple[str, str, int, Callable[[], VecEnv]]] = [
        ("PointNav", "native PointNavVecEnv", 16, lambda: make_meta_vec_env(nav, n_envs=16, seed=0)),
        ("PointNav", "DummyVecEnv", 16, lambda: make_meta_vec_env(nav, n_envs=16, seed=0, vec_env_cls=DummyVecEnv)),
        # One step costs the same Python overhead whatever the number of envs: more envs, more frames per call.
        ("PointNav", "native PointNavVecEnv", 256, lambda: make_meta_vec_env(nav, n_envs=256, seed=0)),
        (
            "PointNav, trials of 3",
            "native PointNavVecEnv",
            16,
            lambda: make_meta_vec_env(nav, n_envs=16, seed=0, episodes_per_trial=3),
        ),
        (
            "PointNav, trials of 3",
            "DummyVecEnv",
            16,
            lambda: make_meta_vec_env(nav, n_envs=16, seed=0, episodes_per_trial=3, vec_env_cls=DummyVecEnv),
        ),
    ]
    for name, env_id in [("HalfCheetahVel", "sb3_meta/HalfCheetahVel-v0"), ("AntDir", "sb3_meta/AntDir-v1")]:
        for cls in (DummyVecEnv, SubprocVecEnv):
            make = lambda env_id=env_id, cls=cls: make_meta_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=cls)  # noqa: E731
            rows.append((name, cls.__name__, 2, make))

    results = [(name, kind, n_envs, frames_per_second(make, args.seconds)) for name, kind, n_envs, make in rows]
    baseline = {name: fps for name, kind, _, fps in results if kind == "DummyVecEnv"}
    header = ["env", "vectorisation", "envs", "frames/s", "vs DummyVecEnv"]
    cells = [(name, kind, n_envs, f"{fps:,.0f}", f"{fps / baseline[name]:.1f}x") for name, kind, n_envs, fps in results]
    print(markdown_table(header, cells))


if __name__ == "__main__":
    main()
