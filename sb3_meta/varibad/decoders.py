"""
VariBAD's reward and state decoders, evaluated on every (latent, step) pair the ELBO asks for without materialising
the pairs.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_meta.varibad.buffers import TrialBatch
from sb3_meta.varibad.layers import embedding

#: Pairs per chunk of the decoder's (latents x decode steps) product: 4096 pairs of 64 floats are 1 MiB, which keeps
#: a chunk's activations and their gradients within a 2 MiB L2 cache (measured in ``benchmarks/speed/elbo.py``).
DEFAULT_CHUNK_PAIRS = 4096


class _PairwiseSquaredError(th.autograd.Function):
    """
    ``sum_{b,i,d} w[b,i,d] * mean_k (f(latent_part[b,i] + step_part[b,j])_k - target[b,j,k])^2`` with ``j = d`` (all
    steps) or ``j = decode_index[b,i,d]``, where ``f`` is ReLU followed by the decoder's remaining layers. Forward and
    backward run together chunk by chunk (the gradient of a sum of squares needs nothing the forward pass does not
    have at hand), in workspaces allocated once per call, so no (pairs x hidden) tensor outlives its chunk; the decode
    steps of a chunk are gathered there and their gradients scattered back, never materialised for all pairs.
    ``backward`` only scales the stored gradients.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        latent_part: th.Tensor,  # (B, N, H)
        step_part: th.Tensor,  # (B, T, H)
        targets: th.Tensor,  # (B, T, K)
        weights: th.Tensor,  # (B, N, D)
        decode_index: th.Tensor | None,  # (B, N, D) steps of each pair, or None: all T steps (D == T)
        chunk_pairs: int,
        *layer_params: th.Tensor,  # weight, bias of each layer after the first
    ) -> th.Tensor:
        weights_and_biases = list(zip(layer_params[::2], layer_params[1::2], strict=True))
        # Transposed copies: products with a contiguous right operand are faster at these sizes.
        transposed = [weight.t().contiguous() for weight, _ in weights_and_biases]
        needs_grad = any(ctx.needs_input_grad[:2]) or any(ctx.needs_input_grad[6:])
        n_trials, n_latents, n_decode = weights.shape
        scale = 1.0 / targets.shape[-1]
        block = max(1, min(n_latents, chunk_pairs // n_decode))
        # Workspaces shared by every chunk (a fresh tensor per chunk costs an allocation, with page faults, each), and
        # their views for each chunk size, made once (a view costs about as much as a small operation).
        max_pairs = block * n_decode
        sizes = [latent_part.shape[-1], *(weight.shape[0] for weight, _ in weights_and_biases)]
        hidden_buffers = [latent_part.new_empty(max_pairs, size) for size in sizes]
        grad_buffers = [latent_part.new_empty(max_pairs, size) for size in sizes[:-1]]
        ones = latent_part.new_ones(block)
        views: dict[int, tuple[list[th.Tensor], list[th.Tensor]]] = {}
        losses = []
        grad_latent = th.zeros_like(latent_part) if needs_grad else None
        grad_step = step_part.new_zeros(step_part.shape) if needs_grad else None  # contiguous, whatever step_part is
        grad_params = [th.zeros_like(param) for param in layer_params] if needs_grad else None
        for trial in range(n_trials):
            trial_steps, trial_targets, trial_weights = step_part[trial], targets[trial], weights[trial]
            for start in range(0, n_latents, block):
                stop = min(start + block, n_latents)
                n = stop - start
                if n not in views:
                    views[n] = (
                        [buffer[: n * n_decode] for buffer in hidden_buffers],
                        [buffer[: n * n_decode] for buffer in grad_buffers],
                    )
                hidden, grad_inputs = views[n]  # (n * D, size) each
                pre = hidden[0].view(n, n_decode, -1)  # (n, D, H)
                latent = latent_part[trial, start:stop, None]  # (n, 1, H)
                # The first layer's ReLU(latent half + step half), added and rectified in one memory pass.
                if decode_index is None:
                    th.ops.aten._add_relu.out(latent, trial_steps, out=pre)
                    target = trial_targets  # (D, K), the same for every latent
                else:
                    steps = decode_index[trial, start:stop].reshape(-1)  # (n * D,)
                    gathered = th.index_select(trial_steps, 0, steps, out=hidden[0]).view_as(pre)
                    th.ops.aten._add_relu.out(gathered, latent, out=pre)
                    target = trial_targets.index_select(0, steps).view(n, n_decode, -1)  # (n, D, K)
                for layer in range(len(transposed) - 1):
                    th.relu_(
                        th.addmm(weights_and_biases[layer][1], hidden[layer], transposed[layer], out=hidden[layer + 1])
                    )
                # The prediction, then in place its error: (n * D, K).
                error = th.addmm(weights_and_biases[-1][1], hidden[-2], transposed[-1], out=hidden[-1])
                error.view(n, n_decode, -1).sub_(target)
                weighted_error = error * trial_weights[start:stop].reshape(-1, 1)
                losses.append(th.dot(weighted_error.view(-1), error.view(-1)))
                if not needs_grad:
                    continue
                grad = weighted_error.mul_(2.0 * scale)  # d loss / d prediction
                for layer in range(len(transposed) - 1, -1, -1):
                    grad_params[2 * layer].addmm_(grad.t(), hidden[layer])
                    grad_params[2 * layer + 1] += grad.sum(0)
                    weight = weights_and_biases[layer][0]
                    if weight.shape[0] == 1:  # one output (the reward decoder's): an outer product, by broadcasting
                        grad_input = th.mul(grad, weight, out=grad_inputs[layer])
                    else:
                        grad_input = th.mm(grad, weight, out=grad_inputs[layer])
                    # ReLU's gradient from its output: hidden > 0 exactly where the pre-activation was; in place.
                    grad = th.ops.aten.threshold_backward.grad_input(
                        grad_input, hidden[layer], 0.0, grad_input=grad_input
                    )
                grad = grad.view(n, n_decode, -1)  # (n, D, H)
                th.sum(grad, 1, out=grad_latent[trial, start:stop])
                if decode_index is None:  # the sum over latents as a product with ones: faster than sum(0) here
                    grad_step[trial].view(-1).addmv_(grad.view(n, -1).t(), ones[:n])
                else:
                    grad_step[trial].index_add_(0, steps, grad.view(n * n_decode, -1))
        loss = th.stack(losses).sum() * scale if losses else latent_part.new_zeros(())
        if needs_grad:
            # In step_part's memory layout, so that its producer's backward needs no copy.
            grad_step = th.empty_like(step_part).copy_(grad_step)
            ctx.save_for_backward(grad_latent, grad_step, *grad_params)
        return loss

    @staticmethod
    def backward(ctx, grad_output: th.Tensor):  # type: ignore[override]
        grad_latent, grad_step, *grad_params = ctx.saved_tensors
        return (
            grad_latent * grad_output,
            grad_step * grad_output,
            None,
            None,
            None,
            None,
            *(grad * grad_output for grad in grad_params),
        )


class PairwiseDecoder(nn.Module):
    """
    An MLP with ReLU on ``(latent, step input)``, evaluated on many (latent, step) pairs. The first layer is split
    into a latent half (no bias) and a step half, so that ``pair_loss`` computes each half once per latent and once
    per step.

    :param latent_dim: size of the latent sample
    :param step_dim: size of the per-step input (see ``step_input``)
    :param hidden_sizes: hidden layer sizes
    :param output_dim: size of the prediction
    """

    def __init__(self, latent_dim: int, step_dim: int, hidden_sizes: Sequence[int], output_dim: int) -> None:
        super().__init__()
        hidden_sizes = list(hidden_sizes)
        if not hidden_sizes or min(hidden_sizes) < 1:
            raise ValueError(f"Decoder hidden_sizes must be a non-empty list of positive sizes, got {hidden_sizes}")
        self.latent_input = nn.Linear(latent_dim, hidden_sizes[0], bias=False)
        self.step_input_layer = nn.Linear(step_dim, hidden_sizes[0])
        sizes = [*hidden_sizes, output_dim]
        self.layers = nn.ModuleList(nn.Linear(size_in, size_out) for size_in, size_out in pairwise(sizes))

    def step_input(self, batch: TrialBatch) -> th.Tensor:
        """:return: ``(T, n_trials, step_dim)`` the decoder's per-step input"""
        raise NotImplementedError

    def target(self, batch: TrialBatch) -> th.Tensor:
        """:return: ``(T, n_trials, output_dim)`` what the decoder predicts at each step"""
        raise NotImplementedError

    def forward(self, latent: th.Tensor, step_input: th.Tensor) -> th.Tensor:
        """Predictions for broadcastable latents ``(..., latent_dim)`` and step inputs ``(..., step_dim)``."""
        hidden = self.latent_input(latent) + self.step_input_layer(step_input)
        for layer in self.layers:
            hidden = layer(F.relu(hidden))
        return hidden

    def pair_loss(
        self,
        latents: th.Tensor,
        step_input: th.Tensor,
        target: th.Tensor,
        weights: th.Tensor,
        decode_index: th.Tensor | None = None,
        chunk_pairs: int = DEFAULT_CHUNK_PAIRS,
    ) -> th.Tensor:
        """
        ``sum_{b,i,d} weights[b,i,d] * mean_k (decoder(latents[b,i], step_input[b,j]) - target[b,j])_k^2`` where ``j``
        is ``d`` (all steps) or ``decode_index[b,i,d]``.

        :param latents: ``(n_trials, n_latents, latent_dim)``
        :param step_input: ``(n_trials, T, step_dim)``
        :param target: ``(n_trials, T, output_dim)``
        :param weights: ``(n_trials, n_latents, n_decode)`` weight of each pair (0 for padding)
        :param decode_index: ``(n_trials, n_latents, n_decode)`` steps decoded from each latent; ``None``: all ``T``
        :param chunk_pairs: pairs per chunk
        """
        latent_part = self.latent_input(latents)  # (B, N, H)
        # In the memory order of the ELBO's step inputs (time-major, seen batch-major): no copy before the product.
        step_part = self.step_input_layer(step_input.transpose(0, 1)).transpose(0, 1)  # (B, T, H)
        params = [tensor for layer in self.layers for tensor in (layer.weight, layer.bias)]
        return _PairwiseSquaredError.apply(latent_part, step_part, target, weights, decode_index, chunk_pairs, *params)


class RewardDecoder(PairwiseDecoder):
    """
    Deterministic reward decoder on (latent sample, embedded next observation [, embedded observation, embedded
    action]), trained with squared error, as in the VariBAD reference code.

    :param latent_dim: size of the latent sample
    :param obs_dim: size of the observation
    :param action_dim: size of the action
    :param hidden_sizes: hidden layers (64, 32 in the reference code)
    :param state_embed_dim: size of the observation embedding (32)
    :param action_embed_dim: size of the action embedding (16)
    :param input_prev_obs: also feed the observation the step started from
    :param input_action: also feed the action
    """

    def __init__(
        self,
        latent_dim: int,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (64, 32),
        state_embed_dim: int = 32,
        action_embed_dim: int = 16,
        input_prev_obs: bool = False,
        input_action: bool = False,
    ) -> None:
        step_dim = state_embed_dim * (2 if input_prev_obs else 1) + (action_embed_dim if input_action else 0)
        super().__init__(latent_dim, step_dim, hidden_sizes, 1)
        self.input_prev_obs, self.input_action = input_prev_obs, input_action
        self.state_embedding = embedding(obs_dim, state_embed_dim)
        self.action_embedding = embedding(action_dim, action_embed_dim) if input_action else None

    def step_input(self, batch: TrialBatch) -> th.Tensor:
        parts = [self.state_embedding(batch.next_obs)]
        if self.input_prev_obs:
            parts.append(self.state_embedding(batch.prev_obs))
        if self.action_embedding is not None:
            parts.append(self.action_embedding(batch.actions))
        return th.cat(parts, dim=-1)

    def target(self, batch: TrialBatch) -> th.Tensor:
        return batch.rewards


class StateDecoder(PairwiseDecoder):
    """
    Deterministic transition decoder: predicts the next observation from (latent sample, embedded observation,
    embedded action), trained with squared error.

    :param latent_dim: size of the latent sample
    :param obs_dim: size of the observation
    :param action_dim: size of the action
    :param hidden_sizes: hidden layers
    :param state_embed_dim: size of the observation embedding
    :param action_embed_dim: size of the action embedding
    """

    def __init__(
        self,
        latent_dim: int,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: Sequence[int] = (64, 32),
        state_embed_dim: int = 32,
        action_embed_dim: int = 16,
    ) -> None:
        super().__init__(latent_dim, state_embed_dim + action_embed_dim, hidden_sizes, obs_dim)
        self.state_embedding = embedding(obs_dim, state_embed_dim)
        self.action_embedding = embedding(action_dim, action_embed_dim)

    def step_input(self, batch: TrialBatch) -> th.Tensor:
        return th.cat([self.state_embedding(batch.prev_obs), self.action_embedding(batch.actions)], dim=-1)

    def target(self, batch: TrialBatch) -> th.Tensor:
        return batch.next_obs
