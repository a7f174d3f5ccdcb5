"""Frames per second of VariBAD at the reference pointrobot settings, and where the time goes; prints a table.

    python benchmarks/varibad.py [--rounds 8] [--threads 2 1] [--nn-gru]
    python benchmarks/varibad.py --profile "subsampled 50 x 50" --threads 1

SparsePointNav, trials of 3 episodes of 100 steps, 16 envs x 200 steps per update, 2 epochs of 8 minibatches,
3 VAE updates of 15 trials per PPO update (the package defaults), with the full ELBO (15 x 301 x 300 decoder passes
per VAE update) and with the ELBO subsampled 50 x 50. Every iteration updates (no pre-collection), so the figures are
those of steady training. ``--nn-gru`` adds rows whose encoder runs torch's ``nn.GRU`` (the same weights) instead of
sb3_meta's ``GRU``. Each row first learns one update untimed (start-up), then the rows of a thread count take turns
for ``--rounds`` timed updates, so that a varying load on a shared machine hits them alike (two threads suffer most
from other jobs on the cores). ``--profile ELBO`` runs that row alone
(the first of ``--threads``) under cProfile instead and prints the functions that took the most time, with the time
spent inside them and below.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time
from collections import defaultdict

import torch as th
from torch import nn

from sb3_meta.envs import make_meta_vec_env
from sb3_meta.varibad import VariBAD

#: The rows' ELBO settings: all terms and decode steps, or 50 of each per trial (the reference's MuJoCo setting).
ELBO_SUBSAMPLING: dict[str, dict[str, int]] = {"full": {}, "subsampled 50 x 50": {"elbo_terms": 50, "decode_steps": 50}}


class TimedVariBAD(VariBAD):
    """VariBAD that accumulates the wall time of collection, PPO update and VAE updates."""

    def _setup_model(self) -> None:
        super()._setup_model()
        self.timings: dict[str, float] = defaultdict(float)
        self.n_vae_updates = 0

    def collect_rollouts(self, *args, **kwargs) -> bool:
        start = time.perf_counter()
        result = super().collect_rollouts(*args, **kwargs)
        self.timings["collection"] += time.perf_counter() - start
        return result

    def train(self) -> None:
        start = time.perf_counter()
        super().train()
        self.timings["PPO update and normalisers"] += time.perf_counter() - start - self._vae_time

    def train_vae(self) -> None:
        start = time.perf_counter()
        if len(self.vae_buffer):
            self.n_vae_updates += self.vae_updates
        super().train_vae()
        self._vae_time = time.perf_counter() - start
        self.timings["VAE updates"] += self._vae_time


#: Frames of one update: 16 envs x 200 steps.
FRAMES_PER_UPDATE = 16 * 200

#: A row: ELBO setting, encoder GRU ("sb3_meta" or "nn.GRU"), torch threads.
Row = tuple[str, str, int]


def build(elbo: str, encoder_gru: str = "sb3_meta") -> TimedVariBAD:
    """:return: the model of a row, after one untimed update"""
    env = make_meta_vec_env("sb3_meta/SparsePointNav-v0", n_envs=16, seed=0, episodes_per_trial=3)
    model = TimedVariBAD("MlpVariBADPolicy", env, seed=0, vae_precollect_frames=0, **ELBO_SUBSAMPLING[elbo])
    if encoder_gru == "nn.GRU":
        encoder = model.vae.encoder
        torch_gru = nn.GRU(encoder.gru.input_size, encoder.hidden_size)
        torch_gru.load_state_dict(encoder.gru.state_dict())
        encoder.gru = torch_gru
        model.vae_optimizer = th.optim.Adam(model.vae.parameters(), lr=model.vae_learning_rate)
    model._vae_time = 0.0
    model.learn(FRAMES_PER_UPDATE)  # start-up, untimed
    model.timings.clear()
    model.n_vae_updates = 0
    return model


def measure(rows: list[Row], rounds: int) -> dict[Row, tuple[float, TimedVariBAD]]:
    """
    Time one update of every row of a thread count in turn, ``rounds`` times.

    :return: per row, the wall seconds of its timed updates and its model (with the time shares)
    """
    results = {}
    # Rows of one thread count at a time: resizing torch's thread pool at every turn would cost time of its own.
    for threads in dict.fromkeys(row[2] for row in rows):
        th.set_num_threads(threads)
        models = {row: build(row[0], row[1]) for row in rows if row[2] == threads}
        seconds = dict.fromkeys(models, 0.0)
        for _ in range(rounds):
            for row, model in models.items():
                start = time.perf_counter()
                model.learn(FRAMES_PER_UPDATE, reset_num_timesteps=False)
                seconds[row] += time.perf_counter() - start
        results.update({row: (seconds[row], model) for row, model in models.items()})
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=8, help="timed updates of 3,200 frames per row")
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1], help="torch threads of each row")
    parser.add_argument("--nn-gru", action="store_true", help="add rows with torch's nn.GRU in the encoder")
    parser.add_argument("--profile", choices=ELBO_SUBSAMPLING, help="profile this row instead of printing the table")
    args = parser.parse_args()
    if args.profile:
        th.set_num_threads(args.threads[0])
        model = build(args.profile)
        profiler = cProfile.Profile()
        profiler.runcall(model.learn, args.rounds * FRAMES_PER_UPDATE, reset_num_timesteps=False)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(40)
        return
    encoders = ("sb3_meta", "nn.GRU") if args.nn_gru else ("sb3_meta",)
    rows = [(elbo, encoder, threads) for threads in args.threads for elbo in ELBO_SUBSAMPLING for encoder in encoders]
    results = measure(rows, args.rounds)
    print(f"{args.rounds} timed updates of {FRAMES_PER_UPDATE:,} frames per row; rows of a thread count take turns")
    print("| ELBO | encoder GRU | torch threads | frames/s | s / VAE update | collection | PPO update | VAE updates |")
    print("|---|---|---|---|---|---|---|---|")
    for (elbo, encoder_gru, threads), (seconds, model) in results.items():
        share = {key: f"{100 * value / seconds:.0f}%" for key, value in model.timings.items()}
        per_update = model.timings["VAE updates"] / max(model.n_vae_updates, 1)
        fps = args.rounds * FRAMES_PER_UPDATE / seconds
        print(
            f"| {elbo} | {encoder_gru} | {threads} | {fps:,.0f} | {per_update:.3f} | "
            f"{share['collection']} | {share['PPO update and normalisers']} | {share['VAE updates']} |"
        )


if __name__ == "__main__":
    main()
