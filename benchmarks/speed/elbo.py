"""Seconds per VariBAD VAE update (ELBO forward, backward, Adam step) at the reference pointrobot sizes; prints a table.

    python benchmarks/speed/elbo.py [--repeats 3] [--chunk-pairs 1024 4096 16384] [--threads 1 2] [--device cpu]
        [--dense]

15 trials of 300 steps (3 episodes of 100), 2D observations and actions, latent 5, GRU 128, reward decoder 64, 32:
the full ELBO decodes all 300 rewards from each of the 301 posteriors of a trial (1.35M decoder passes per update),
the subsampled one 50 decode steps from each of 50 posteriors. Rows run one after another in this process, so ratios
between rows of one run are the figures to quote on a shared machine.

Besides the whole update, each row times the decoder's pairs alone (``PairwiseDecoder.pair_loss``, forward and
backward) and their roofline: the decoder's layers after the first cost ``6 * sum(inputs * outputs)`` FLOPs per pair
(forward, weight gradient, input gradient), and the same matrix products as plain ``torch.mm`` calls on preallocated
tensors, chunk by chunk as the decoder runs them, take the "matmul floor" seconds; "x floor" is the decoder's time over
that floor. ``--dense`` adds the plain autograd evaluation of the materialised (latent, step) pairs for comparison
(about 3 GB).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch as th
from torch.nn import functional as F

from sb3_meta.envs import TrialObsLayout
from sb3_meta.varibad.buffers import TrialBatch
from sb3_meta.varibad.decoders import DEFAULT_CHUNK_PAIRS, PairwiseDecoder
from sb3_meta.varibad.vae import VariBADVAE, sample_elbo_indices

# The benchmarks' shared helpers (benchmarks/benchmark_utils.py), importable when this script runs as a file.
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))
from benchmark_utils import best_seconds

LAYOUT = TrialObsLayout(obs_dim=2, action_dim=2)
N_TRIALS, STEPS, EPISODE = 15, 300, 100

#: ELBO terms and decode steps per trial of each variant (``None``: all).
SUBSAMPLING = {"full": (None, None), "subsampled 50 x 50": (50, 50)}


def pointrobot_batch(rng: np.random.Generator, device: str = "cpu") -> TrialBatch:
    trials = []
    for _ in range(N_TRIALS):
        trial = rng.normal(size=(STEPS + 1, LAYOUT.size)).astype(np.float32)
        trial[:, LAYOUT.done] = 0.0
        trial[EPISODE::EPISODE, LAYOUT.done] = 1.0
        trials.append(trial)
    return TrialBatch.from_trial_observations(trials, LAYOUT, device)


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


def decoder_pairs(variant: str) -> tuple[int, int]:
    """:return: latents and decode steps per trial of ``variant``"""
    elbo_terms, decode_steps = SUBSAMPLING[variant]
    return elbo_terms or STEPS + 1, decode_steps or STEPS


def decoder_flops(decoder: PairwiseDecoder, n_pairs: int) -> float:
    """:return: FLOPs of forward and backward through the decoder's layers after the first, for ``n_pairs`` pairs"""
    return 6.0 * n_pairs * sum(layer.in_features * layer.out_features for layer in decoder.layers)


def matmul_floor(decoder: PairwiseDecoder, variant: str, chunk_pairs: int, repeats: int, device: str) -> float:
    """
    :return: seconds of the decoder's matrix products alone, as plain ``torch.mm`` on preallocated tensors, in the
        chunks the decoder computes (per trial, ``chunk_pairs // decode steps`` latents at a time)
    """
    n_latents, n_decode = decoder_pairs(variant)
    block = max(1, min(n_latents, chunk_pairs // n_decode))
    chunks = [min(block, n_latents - start) * n_decode for start in range(0, n_latents, block)] * N_TRIALS
    products = []  # (left, right, out) of the forward, weight-gradient and input-gradient products of each layer
    for layer in decoder.layers:
        size_in, size_out = layer.in_features, layer.out_features
        inputs, grads = th.rand(max(chunks), size_in, device=device), th.rand(max(chunks), size_out, device=device)
        weight = th.rand(size_in, size_out, device=device)
        products.append((inputs, weight, th.empty(max(chunks), size_out, device=device)))
        products.append((grads, weight.t().contiguous(), th.empty(max(chunks), size_in, device=device)))
        products.append((grads, inputs, th.empty(size_out, size_in, device=device)))

    def run() -> None:
        for n_pairs in chunks:
            for left, right, out in products:
                if out.shape[0] == left.shape[0]:
                    th.mm(left[:n_pairs], right, out=out[:n_pairs])
                else:  # the weight gradient: a sum over the chunk's pairs
                    th.mm(left[:n_pairs].t(), right[:n_pairs], out=out)

    return best_seconds(run, repeats, device)


def measure(variant: str, threads: int, chunk_pairs: int, repeats: int, device: str) -> dict[str, float]:
    """:return: seconds per VAE update, of the decoder's pairs alone and of their matmul floor, and the pairs' FLOPs"""
    th.set_num_threads(threads)
    th.manual_seed(0)
    batch = pointrobot_batch(np.random.default_rng(0), device)
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim).to(device)
    optimizer = th.optim.Adam(vae.parameters(), lr=1e-3, fused=True)
    subsample = SUBSAMPLING.get(variant, (None, None))

    def update() -> None:
        if variant == "dense autograd":
            loss = dense_reward_loss(vae, batch, th.randn(STEPS + 1, N_TRIALS, 5, device=device))
        else:
            elbo_index, decode_index = sample_elbo_indices(batch.lengths, *subsample)
            loss = vae.elbo(batch, elbo_index=elbo_index, decode_index=decode_index, chunk_pairs=chunk_pairs).loss
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    result = {"update": best_seconds(update, repeats, device)}
    if variant in SUBSAMPLING:
        decoder = vae.reward_decoder
        n_latents, n_decode = decoder_pairs(variant)
        latents = th.randn(N_TRIALS, n_latents, vae.encoder.latent_dim, device=device)
        step_input = decoder.step_input(batch).transpose(0, 1).detach()
        target, weights = decoder.target(batch).transpose(0, 1), th.ones(N_TRIALS, n_latents, n_decode, device=device)
        decode_index = None if subsample[1] is None else sample_elbo_indices(batch.lengths, *subsample)[1]

        def pairs() -> None:
            decoder.pair_loss(latents, step_input, target, weights, decode_index, chunk_pairs).backward()

        result["decoder"] = best_seconds(pairs, repeats, device)
        result["floor"] = matmul_floor(decoder, variant, chunk_pairs, repeats, device)
        result["flops"] = decoder_flops(decoder, N_TRIALS * n_latents * n_decode)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per figure (the best is reported)")
    parser.add_argument("--chunk-pairs", type=int, nargs="+", default=[DEFAULT_CHUNK_PAIRS], help="chunk sizes")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads of each row")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--dense", action="store_true", help="add the materialised-pairs autograd row")
    args = parser.parse_args()

    rows = [("full", chunk) for chunk in args.chunk_pairs] + [("subsampled 50 x 50", DEFAULT_CHUNK_PAIRS)]
    if args.dense:
        rows.append(("dense autograd", 0))
    print(
        "| ELBO | chunk pairs | torch threads | s / update | decoder s | decoder GFLOP/s | matmul floor s | x floor |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for threads in args.threads:
        for variant, chunk in rows:
            result = measure(variant, threads, chunk, args.repeats, args.device)
            cells = [variant, chunk or "-", threads, f"{result['update']:.3f}"]
            if "decoder" in result:
                rate = result["flops"] / result["decoder"] / 1e9
                ratio = result["decoder"] / result["floor"]
                cells += [f"{result['decoder']:.3f}", f"{rate:.0f}", f"{result['floor']:.3f}", f"{ratio:.1f}"]
            else:
                cells += ["-"] * 4
            print("| " + " | ".join(str(cell) for cell in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
