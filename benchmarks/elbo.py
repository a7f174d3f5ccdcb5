"""Seconds per VariBAD VAE update (ELBO forward, backward, Adam step) at the reference pointrobot sizes; prints a table.

    python benchmarks/elbo.py [--repeats 3] [--chunk-pairs 1024 4096 16384] [--dense]

15 trials of 300 steps (3 episodes of 100), 2D observations and actions, latent 5, GRU 128, reward decoder 64, 32:
the full ELBO decodes all 300 rewards from each of the 301 posteriors of a trial (1.35M decoder passes per update),
the subsampled one 50 decode steps from each of 50 posteriors. Rows run one after another in this process, with one
torch thread and then two, so ratios between rows of one run are the figures to quote on a shared machine.
``--dense`` adds the plain autograd evaluation of the materialised (latent, step) pairs for comparison (about 3 GB).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch as th
from torch.nn import functional as F

from sb3_meta.envs import TrialObsLayout
from sb3_meta.varibad.buffers import TrialBatch
from sb3_meta.varibad.decoders import DEFAULT_CHUNK_PAIRS
from sb3_meta.varibad.vae import VariBADVAE, sample_elbo_indices

LAYOUT = TrialObsLayout(obs_dim=2, action_dim=2)
N_TRIALS, STEPS, EPISODE = 15, 300, 100


def pointrobot_batch(rng: np.random.Generator) -> TrialBatch:
    trials = []
    for _ in range(N_TRIALS):
        trial = rng.normal(size=(STEPS + 1, LAYOUT.size)).astype(np.float32)
        trial[:, LAYOUT.done] = 0.0
        trial[EPISODE::EPISODE, LAYOUT.done] = 1.0
        trials.append(trial)
    return TrialBatch.from_trial_observations(trials, LAYOUT)


def dense_reward_loss(vae: VariBADVAE, batch: TrialBatch, noise: th.Tensor) -> th.Tensor:
    """The full ELBO's reward term on materialised (trial, latent, step) pairs through autograd, for comparison."""
    means, logvars = vae.encoder.posteriors(batch)
    latents = (means + th.exp(0.5 * logvars) * noise).transpose(0, 1)  # (B, T + 1, latent)
    decoder = vae.reward_decoder
    step_input = decoder.step_input(batch).transpose(0, 1)  # (B, T, F)
    pairs = th.cat(
        [latents[:, :, None].expand(-1, -1, STEPS, -1), step_input[:, None].expand(-1, STEPS + 1, -1, -1)], dim=-1
    )
    weight = th.cat([decoder.latent_input.weight, decoder.step_input_layer.weight], dim=1)
    hidden = F.linear(pairs, weight, decoder.step_input_layer.bias)
    for layer in decoder.layers:
        hidden = layer(F.relu(hidden))
    target = batch.rewards.transpose(0, 1)[:, None]
    mask = batch.decode_mask.t()[:, None, :, None]
    return ((hidden - target).pow(2) * mask).sum() / N_TRIALS


def seconds_per_update(variant: str, threads: int, chunk_pairs: int, repeats: int) -> float:
    th.set_num_threads(threads)
    th.manual_seed(0)
    batch = pointrobot_batch(np.random.default_rng(0))
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim)
    optimizer = th.optim.Adam(vae.parameters(), lr=1e-3)
    subsample = (50, 50) if variant == "subsampled 50 x 50" else (None, None)

    def update() -> None:
        if variant == "dense autograd":
            loss = dense_reward_loss(vae, batch, th.randn(STEPS + 1, N_TRIALS, 5))
        else:
            elbo_index, decode_index = sample_elbo_indices(batch.lengths, *subsample)
            loss = vae.elbo(batch, elbo_index=elbo_index, decode_index=decode_index, chunk_pairs=chunk_pairs).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    update()  # warm-up: allocator, first-call costs
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        update()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="timed updates per row (the best is reported)")
    parser.add_argument("--chunk-pairs", type=int, nargs="+", default=[DEFAULT_CHUNK_PAIRS], help="chunk sizes")
    parser.add_argument("--dense", action="store_true", help="add the materialised-pairs autograd row")
    args = parser.parse_args()

    rows = [("full", chunk) for chunk in args.chunk_pairs] + [("subsampled 50 x 50", DEFAULT_CHUNK_PAIRS)]
    if args.dense:
        rows.append(("dense autograd", 0))
    print("| ELBO | chunk pairs | torch threads | s / update |\n|---|---|---|---|")
    for threads in (1, 2):
        for variant, chunk in rows:
            seconds = seconds_per_update(variant, threads, chunk, args.repeats)
            print(f"| {variant} | {chunk or '-'} | {threads} | {seconds:.3f} |", flush=True)


if __name__ == "__main__":
    main()
