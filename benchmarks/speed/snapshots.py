"""Size and write time of a training snapshot for each packaged preset; prints a table.

    python benchmarks/speed/snapshots.py [--envs PointNav-v0 HalfCheetahVel-v0] [--repeats 3]

Each row builds the preset (``Algorithm.from_preset``) with its training env and an evaluation callback on an env of
its own, trains it for one update (VariBAD: until a trial has ended; rollout buffers and optimiser moments in use),
fills VariBAD's VAE buffer to its capacity with copies of the trials collected (a snapshot late in a run carries a
full buffer), then writes
the snapshot ``--repeats`` times (``TrainingSnapshot.save``, pickling and an fsync'd atomic write) and keeps the best
time. "Cost at 300 s" is that time over ``DEFAULT_SNAPSHOT_SECONDS``, the default interval: the share of a job's
time that snapshots take.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch as th

from sb3_meta.adaptation.callbacks import AdaptationCallback
from sb3_meta.common.presets import algorithm_class
from sb3_meta.common.snapshots import DEFAULT_SNAPSHOT_SECONDS, TrainingSnapshot
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.varibad import VariBAD

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import best_seconds, markdown_table

ENVS = ("PointNav-v0", "HalfCheetahVel-v0", "HalfCheetahDir-v0", "AntDir-v1")
ALGORITHMS = ("rl2", "varibad", "maml")


def fill_vae_buffer(model: VariBAD) -> None:
    """Fill the VAE buffer to capacity with copies of the trials collected so far (a buffer late in a run)."""
    collected = list(model.vae_buffer._trials)
    while len(model.vae_buffer) < model.vae_buffer.capacity:
        model.vae_buffer.add(*collected[len(model.vae_buffer) % len(collected)])


def measure(algorithm: str, env_id: str, repeats: int, folder: Path) -> dict[str, float]:
    cls = algorithm_class(algorithm)
    model = cls.from_preset(f"sb3_meta/{env_id}", seed=0)
    description = {"env_id": f"sb3_meta/{env_id}", "split": model.meta_env["split"]}
    trials = model.meta_env["episodes_per_trial"]
    eval_env = make_meta_vec_env(**description, n_envs=2, seed=1, episodes_per_trial=trials)
    callback = AdaptationCallback(eval_env, eval_freq=10**9, n_eval_trials=2, meta_test=True, eval_seed=1)
    frames = getattr(model, "n_steps", 1) * model.n_envs
    model.learn(frames, callback=[callback])
    if isinstance(model, VariBAD):
        while len(model.vae_buffer) == 0:  # until a trial has ended
            model.learn(frames, callback=[callback], reset_num_timesteps=False)
        fill_vae_buffer(model)
    snapshot = TrainingSnapshot(folder / f"{algorithm}-{env_id}.pkl")
    seconds = best_seconds(lambda: snapshot.save(model, [callback]), repeats)
    size = snapshot.path.stat().st_size
    snapshot.remove()
    return {"megabytes": size / 2**20, "seconds": seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for env_id in args.envs:
            for algorithm in args.algorithms:
                figures = measure(algorithm, env_id, args.repeats, Path(folder))
                cost = figures["seconds"] / DEFAULT_SNAPSHOT_SECONDS
                size, seconds = f"{figures['megabytes']:.1f}", f"{figures['seconds']:.2f}"
                rows.append([algorithm, env_id, size, seconds, f"{100 * cost:.2f}%"])
    print(markdown_table(["algorithm", "env", "snapshot MB", "write s", "cost at 300 s"], rows))


if __name__ == "__main__":
    main()
