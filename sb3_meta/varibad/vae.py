"""
The VariBAD belief model (Zintgraf et al. 2020, section 3): a recurrent encoder giving a Gaussian posterior over a task
latent after every step of a trial, decoders that reconstruct the trial's rewards (and optionally its transitions)
from latent samples, and the ELBO over every prefix of stored trials.

Everything here is plain torch, independent of PPO: ``VariBADVAE`` (encoder and decoders), ``TrialBatch`` (padded
trials), ``TrialBuffer`` (whole trials for the VAE updates), ``sample_elbo_indices`` and ``sequential_kl``.

The ELBO term ``t`` decodes all steps of the trial (past and future) from a sample of the posterior after ``t``
steps, so a trial of ``T`` steps gives ``(T + 1) x T`` decoder evaluations: 1.35M per update for 15 pointrobot trials
of 300 steps. ``PairwiseDecoder.pair_loss`` computes them without materialising the pairs: the first decoder layer is
linear in (latent, step input), so its two halves are computed once per latent and once per step and added by
broadcasting, and the rest of the network runs forward and backward chunk by chunk, each chunk small enough to stay
in cache, with the gradients written in closed form (the loss is a sum of squares, so no graph is kept).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from typing import NamedTuple

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_meta.common.gru import GRU
from sb3_meta.envs.wrappers import TrialObsLayout

#: Pairs per chunk of the decoder's (latents x decode steps) product: 4096 pairs of 64 floats are 1 MiB, which keeps
#: a chunk's activations and their gradients within a 2 MiB L2 cache (measured in ``benchmarks/elbo.py``).
DEFAULT_CHUNK_PAIRS = 4096


def inner_end_steps(trial: np.ndarray, layout: TrialObsLayout) -> np.ndarray:
    """
    :param trial: ``(steps + 1, layout.size)`` trial observations
    :return: the steps that end an inner episode within the trial: those after which the trial observation carries
        the done flag, the trial's last step excepted
    """
    return np.flatnonzero(trial[1:-1, layout.done] > 0.5)


class TrialBatch(NamedTuple):
    """
    Padded trials, time-major. Step ``t`` is the transition ``(obs[t], actions[t], rewards[t], next_obs[t])``; the
    encoder reads ``obs[t + 1]``, the observation the policy sees after the step, which at an inner episode's end is
    already the next episode's first one.

    :param obs: ``(T + 1, n_trials, obs_dim)`` the observations of the trial observations, from the first to the last
    :param actions: ``(T, n_trials, action_dim)``
    :param rewards: ``(T, n_trials, 1)``
    :param lengths: ``(n_trials,)`` number of steps of each trial (steps past it are padding)
    :param next_obs: ``(T, n_trials, obs_dim)`` the observation each step reached: ``obs[t + 1]``, except at the end of
        an inner episode within the trial, where it is that episode's last observation when known
    :param decode_mask: ``(T, n_trials)`` 1.0 where step ``t`` is a real step whose ``next_obs`` is the true one, 0.0 on
        padding and on inner episodes' last steps whose last observation is unknown
    """

    obs: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    lengths: th.Tensor
    next_obs: th.Tensor
    decode_mask: th.Tensor

    @property
    def prev_obs(self) -> th.Tensor:
        return self.obs[:-1]

    @classmethod
    def from_trial_observations(
        cls,
        trials: Sequence[np.ndarray],
        layout: TrialObsLayout,
        device: th.device | str = "cpu",
        inner_terminals: Sequence[np.ndarray | None] | None = None,
    ) -> TrialBatch:
        """
        Pad trials of trial observations ``[obs, previous action, previous reward, done flag]`` into a batch.

        :param trials: arrays of shape ``(steps + 1, layout.size)``: every trial observation from the first one
            (previous action and reward zero) to the terminal one
        :param layout: where the parts of a trial observation lie
        :param device: torch device of the batch
        :param inner_terminals: for each trial, the trial observations ending its inner episodes within the trial
            (``info["inner_terminal_observation"]`` of ``TrialWrapper``), ``(n_inner_ends, layout.size)`` in order, or
            ``None`` where unknown (those steps are then not decoded); ``None``: unknown for all trials
        """
        if not trials:
            raise ValueError("A TrialBatch needs at least one trial")
        lengths = np.array([len(trial) - 1 for trial in trials])
        if lengths.min() < 1 or any(trial.ndim != 2 or trial.shape[1] != layout.size for trial in trials):
            shapes = [trial.shape for trial in trials]
            raise ValueError(f"Trials must be arrays of shape (steps + 1 >= 2, {layout.size}), got {shapes}")
        if inner_terminals is not None and len(inner_terminals) != len(trials):
            raise ValueError(f"Got inner terminal observations for {len(inner_terminals)} trials, not {len(trials)}")
        padded = np.zeros((lengths.max() + 1, len(trials), layout.size), dtype=np.float32)
        # Where an inner episode ends, obs[t + 1] is already the next episode's first observation.
        inner_end = np.zeros((lengths.max(), len(trials)), dtype=bool)
        next_obs = np.zeros((lengths.max(), len(trials), layout.obs_dim), dtype=np.float32)
        for index, trial in enumerate(trials):
            padded[: len(trial), index] = trial
            next_obs[: len(trial) - 1, index] = trial[1:, layout.obs]
            ends = inner_end_steps(trial, layout)
            terminals = None if inner_terminals is None else inner_terminals[index]
            if terminals is None:
                inner_end[ends, index] = True
                continue
            terminals = np.asarray(terminals, dtype=np.float32).reshape(-1, layout.size)
            if len(terminals) != len(ends):
                n_ends, n_terminals = len(ends), len(terminals)
                raise ValueError(f"Trial {index} ends {n_ends} inner episodes but has {n_terminals} inner terminals")
            next_obs[ends, index] = terminals[:, layout.obs]
        data = th.as_tensor(padded, device=device)
        steps = th.arange(lengths.max(), device=device)[:, None]  # (T, 1)
        length = th.as_tensor(lengths, device=device)
        decode_mask = ((steps < length) & ~th.as_tensor(inner_end, device=device)).float()
        return cls(
            obs=data[:, :, layout.obs],
            actions=data[1:, :, layout.action],
            rewards=data[1:, :, layout.reward : layout.reward + 1],
            lengths=length,
            next_obs=th.as_tensor(next_obs, device=device),
            decode_mask=decode_mask,
        )


class ELBOTerms(NamedTuple):
    """
    The VAE loss and its parts, each summed over ELBO terms and decode steps and averaged over trials.

    :param loss: the weighted sum minimised by the VAE update (negative ELBO)
    :param reward_reconstruction: reward reconstruction loss (squared error)
    :param state_reconstruction: next-observation reconstruction loss (zero without a state decoder)
    :param kl: sum of ``KL(q_t || q_{t-1})`` over the ELBO terms
    """

    loss: th.Tensor
    reward_reconstruction: th.Tensor
    state_reconstruction: th.Tensor
    kl: th.Tensor


def gaussian_kl(mean: th.Tensor, logvar: th.Tensor, prior_mean: th.Tensor, prior_logvar: th.Tensor) -> th.Tensor:
    """:return: ``KL(N(mean, exp(logvar)) || N(prior_mean, exp(prior_logvar)))`` of diagonal Gaussians, summed over
    the last dimension"""
    prior_precision = th.exp(-prior_logvar)
    return 0.5 * (prior_logvar - logvar - 1.0 + (th.exp(logvar) + (mean - prior_mean).pow(2)) * prior_precision).sum(-1)


def sequential_kl(means: th.Tensor, logvars: th.Tensor) -> th.Tensor:
    """
    ``KL(q_t || q_{t-1})`` for every posterior of a sequence, with ``q_{-1} = N(0, I)`` (VariBAD's KL to the previous
    posterior, section 3.3).

    :param means: ``(T + 1, ..., latent_dim)`` posterior means, the prior first
    :param logvars: posterior log-variances, shaped as ``means``
    :return: ``(T + 1, ...)`` KL of each posterior to the one before it
    """
    zeros = th.zeros_like(means[:1])
    return gaussian_kl(means, logvars, th.cat([zeros, means[:-1]]), th.cat([zeros, logvars[:-1]]))


def sample_elbo_indices(
    lengths: th.Tensor, n_elbo_terms: int | None, n_decode_steps: int | None, generator: th.Generator | None = None
) -> tuple[th.Tensor | None, th.Tensor | None]:
    """
    Draw the ELBO terms and decode steps a subsampled ELBO evaluates, uniformly with replacement as the VariBAD
    reference code does: for each trial, ``n_elbo_terms`` posteriors among its ``length + 1`` (prior included) and for
    each of them ``n_decode_steps`` steps among its ``length``.

    :param lengths: ``(n_trials,)`` trial lengths
    :param n_elbo_terms: ELBO terms per trial, or ``None`` for all of them
    :param n_decode_steps: decode steps per ELBO term, or ``None`` for all steps
    :param generator: torch random generator (``None``: the global one)
    :return: ``elbo_index`` ``(n_trials, n_elbo_terms)`` (or ``None``) and ``decode_index``
        ``(n_trials, n_elbo, n_decode_steps)`` (or ``None``), where ``n_elbo`` is ``T + 1`` without ELBO subsampling
    """
    for name, value in (("n_elbo_terms", n_elbo_terms), ("n_decode_steps", n_decode_steps)):
        if value is not None and (not isinstance(value, int | np.integer) or value < 1):
            raise ValueError(f"{name} must be a positive integer or None (all), got {value!r}")
    n_trials, device = len(lengths), lengths.device
    elbo_index = None
    n_elbo = int(lengths.max()) + 1
    if n_elbo_terms is not None:
        draws = th.rand(n_trials, n_elbo_terms, generator=generator, device=device)
        elbo_index = (draws * (lengths[:, None] + 1)).long()
        n_elbo = n_elbo_terms
    decode_index = None
    if n_decode_steps is not None:
        draws = th.rand(n_trials, n_elbo, n_decode_steps, generator=generator, device=device)
        decode_index = (draws * lengths[:, None, None]).long()
    return elbo_index, decode_index


class _PairwiseSquaredError(th.autograd.Function):
    """
    ``sum_{b,i,d} w[b,i,d] * mean_k (f(latent_part[b,i] + step_part[b,i|0,d])_k - target[b,i|0,d,k])^2`` where ``f`` is
    ReLU followed by the decoder's remaining layers. Forward and backward run together chunk by chunk (the gradient of
    a sum of squares needs nothing the forward pass does not have at hand), so no (pairs x hidden) tensor outlives its
    chunk; ``backward`` only scales the stored gradients.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        latent_part: th.Tensor,  # (B, N, H)
        step_part: th.Tensor,  # (B, M, D, H), M == 1 (shared by all latents of a trial) or M == N
        targets: th.Tensor,  # (B, M, D, K)
        weights: th.Tensor,  # (B, N, D)
        chunk_pairs: int,
        *layer_params: th.Tensor,  # weight, bias of each layer after the first
    ) -> th.Tensor:
        weights_and_biases = list(zip(layer_params[::2], layer_params[1::2], strict=True))
        needs_grad = any(ctx.needs_input_grad[:2]) or any(ctx.needs_input_grad[5:])
        n_trials, n_latents, n_steps = weights.shape
        shared_steps = step_part.shape[1] == 1
        scale = 1.0 / targets.shape[-1]
        loss = latent_part.new_zeros(())
        grad_latent = th.zeros_like(latent_part) if needs_grad else None
        grad_step = th.zeros_like(step_part) if needs_grad else None
        grad_params = [th.zeros_like(param) for param in layer_params] if needs_grad else None
        block = max(1, chunk_pairs // n_steps)
        for trial in range(n_trials):
            for start in range(0, n_latents, block):
                stop = min(start + block, n_latents)
                steps = slice(0, 1) if shared_steps else slice(start, stop)
                pre = latent_part[trial, start:stop, None, :] + step_part[trial, steps]  # (n, D, H)
                hidden = [th.relu_(pre).view(-1, pre.shape[-1])]  # (n * D, H) each
                for weight, bias in weights_and_biases[:-1]:
                    hidden.append(th.relu_(th.addmm(bias, hidden[-1], weight.t())))
                weight, bias = weights_and_biases[-1]
                prediction = th.addmm(bias, hidden[-1], weight.t())  # (n * D, K)
                target = targets[trial, steps].expand(stop - start, -1, -1).reshape(prediction.shape)
                error = prediction - target
                pair_weight = weights[trial, start:stop].reshape(-1, 1)
                weighted_error = error * pair_weight
                loss += (weighted_error * error).sum() * scale
                if not needs_grad:
                    continue
                grad = weighted_error.mul_(2.0 * scale)  # d loss / d prediction
                for layer in range(len(weights_and_biases) - 1, -1, -1):
                    weight = weights_and_biases[layer][0]
                    grad_params[2 * layer].addmm_(grad.t(), hidden[layer])
                    grad_params[2 * layer + 1] += grad.sum(0)
                    # ReLU's gradient from its output: hidden > 0 exactly where the pre-activation was.
                    grad = th.ops.aten.threshold_backward(grad @ weight, hidden[layer], 0.0)
                grad = grad.view(stop - start, n_steps, -1)  # (n, D, H)
                grad_latent[trial, start:stop] = grad.sum(1)
                if shared_steps:
                    grad_step[trial, 0] += grad.sum(0)
                else:
                    grad_step[trial, start:stop] = grad
        if needs_grad:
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
        step_part = self.step_input_layer(step_input)  # (B, T, H)
        if decode_index is None:
            step_part, target = step_part[:, None], target[:, None]  # one set of steps shared by every latent
        else:
            trials = th.arange(len(decode_index), device=decode_index.device)[:, None, None]
            step_part, target = step_part[trials, decode_index], target[trials, decode_index]  # (B, N, D, .)
        params = [tensor for layer in self.layers for tensor in (layer.weight, layer.bias)]
        return _PairwiseSquaredError.apply(latent_part, step_part, target, weights, chunk_pairs, *params)


def _embedding(input_dim: int, embed_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(input_dim, embed_dim), nn.ReLU())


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
        self.state_embedding = _embedding(obs_dim, state_embed_dim)
        self.action_embedding = _embedding(action_dim, action_embed_dim) if input_action else None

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
        self.state_embedding = _embedding(obs_dim, state_embed_dim)
        self.action_embedding = _embedding(action_dim, action_embed_dim)

    def step_input(self, batch: TrialBatch) -> th.Tensor:
        return th.cat([self.state_embedding(batch.prev_obs), self.action_embedding(batch.actions)], dim=-1)

    def target(self, batch: TrialBatch) -> th.Tensor:
        return batch.next_obs


class BeliefEncoder(nn.Module):
    """
    GRU over embedded (action, next observation, reward), with linear heads giving the posterior mean and
    log-variance of the latent after every step. The prior is the posterior of the zero hidden state.

    :param obs_dim: size of the observation
    :param action_dim: size of the action
    :param latent_dim: size of the latent (5 in the VariBAD reference code)
    :param hidden_size: GRU hidden size (128)
    :param state_embed_dim: observation embedding (32)
    :param action_embed_dim: action embedding (16)
    :param reward_embed_dim: reward embedding (16)
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        latent_dim: int = 5,
        hidden_size: int = 128,
        state_embed_dim: int = 32,
        action_embed_dim: int = 16,
        reward_embed_dim: int = 16,
    ) -> None:
        super().__init__()
        self.latent_dim, self.hidden_size = latent_dim, hidden_size
        self.action_embedding = _embedding(action_dim, action_embed_dim)
        self.state_embedding = _embedding(obs_dim, state_embed_dim)
        self.reward_embedding = _embedding(1, reward_embed_dim)
        # nn.GRU's function and parameters, trained on CPU several times faster than nn.GRU over long trials.
        self.gru = GRU(action_embed_dim + state_embed_dim + reward_embed_dim, hidden_size)
        # Orthogonal recurrent weights and zero biases, as the reference encoder initialises its GRU.
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.zeros_(param)
            else:
                nn.init.orthogonal_(param)
        self.mean_head = nn.Linear(hidden_size, latent_dim)
        self.logvar_head = nn.Linear(hidden_size, latent_dim)

    def heads(self, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:return: posterior (mean, log-variance) for hidden states ``(..., hidden_size)``"""
        return self.mean_head(hidden), self.logvar_head(hidden)

    def initial_hidden(self, batch_size: int) -> th.Tensor:
        """:return: ``(1, batch_size, hidden_size)`` zeros, the hidden state at the start of a trial"""
        return th.zeros(1, batch_size, self.hidden_size, device=self.mean_head.weight.device)

    def embed(self, actions: th.Tensor, next_obs: th.Tensor, rewards: th.Tensor) -> th.Tensor:
        """:return: the GRU input of transitions (action ``(..., action_dim)``, next obs, reward ``(..., 1)``)"""
        return th.cat(
            [self.action_embedding(actions), self.state_embedding(next_obs), self.reward_embedding(rewards)], dim=-1
        )

    def forward(
        self, actions: th.Tensor, next_obs: th.Tensor, rewards: th.Tensor, hidden: th.Tensor
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        Run the encoder over ``T`` steps.

        :param actions: ``(T, B, action_dim)``
        :param next_obs: ``(T, B, obs_dim)``
        :param rewards: ``(T, B, 1)``
        :param hidden: ``(1, B, hidden_size)`` hidden state before the first step
        :return: means and log-variances ``(T, B, latent_dim)`` after each step, and the last hidden state
        """
        outputs, hidden = self.gru(self.embed(actions, next_obs, rewards), hidden)
        return *self.heads(outputs), hidden

    def posteriors(self, batch: TrialBatch) -> tuple[th.Tensor, th.Tensor]:
        """:return: means and log-variances ``(T + 1, n_trials, latent_dim)`` of the posterior after each prefix of
        the trials, the prior first"""
        hidden = self.initial_hidden(batch.obs.shape[1])
        # The encoder reads what the policy read after each step (obs[t + 1]), so that both give the same posteriors.
        means, logvars, _ = self(batch.actions, batch.obs[1:], batch.rewards, hidden)
        prior_mean, prior_logvar = self.heads(hidden)
        return th.cat([prior_mean, means]), th.cat([prior_logvar, logvars])


class VariBADVAE(nn.Module):
    """
    VariBAD's VAE: a ``BeliefEncoder``, a ``RewardDecoder`` and an optional ``StateDecoder``. Defaults are the VariBAD
    reference code's.

    :param obs_dim: size of the observation
    :param action_dim: size of the action
    :param latent_dim: size of the latent
    :param encoder_hidden_size: GRU hidden size
    :param state_embed_dim: observation embedding of encoder and decoders
    :param action_embed_dim: action embedding of encoder and decoders
    :param reward_embed_dim: reward embedding of the encoder
    :param reward_decoder_layers: hidden layers of the reward decoder
    :param reward_decoder_prev_obs: feed the reward decoder the observation the step started from
    :param reward_decoder_action: feed the reward decoder the action
    :param decode_state: add a state decoder
    :param state_decoder_layers: hidden layers of the state decoder
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        latent_dim: int = 5,
        encoder_hidden_size: int = 128,
        state_embed_dim: int = 32,
        action_embed_dim: int = 16,
        reward_embed_dim: int = 16,
        reward_decoder_layers: Sequence[int] = (64, 32),
        reward_decoder_prev_obs: bool = False,
        reward_decoder_action: bool = False,
        decode_state: bool = False,
        state_decoder_layers: Sequence[int] = (64, 32),
    ) -> None:
        super().__init__()
        self.encoder = BeliefEncoder(
            obs_dim, action_dim, latent_dim, encoder_hidden_size, state_embed_dim, action_embed_dim, reward_embed_dim
        )
        self.reward_decoder = RewardDecoder(
            latent_dim,
            obs_dim,
            action_dim,
            reward_decoder_layers,
            state_embed_dim,
            action_embed_dim,
            reward_decoder_prev_obs,
            reward_decoder_action,
        )
        self.state_decoder = (
            StateDecoder(latent_dim, obs_dim, action_dim, state_decoder_layers, state_embed_dim, action_embed_dim)
            if decode_state
            else None
        )

    def elbo(
        self,
        batch: TrialBatch,
        kl_weight: float = 1.0,
        reward_loss_coef: float = 1.0,
        state_loss_coef: float = 1.0,
        elbo_index: th.Tensor | None = None,
        decode_index: th.Tensor | None = None,
        noise: th.Tensor | None = None,
        chunk_pairs: int = DEFAULT_CHUNK_PAIRS,
    ) -> ELBOTerms:
        """
        The negative ELBO over every prefix of the trials (VariBAD section 3.3): the posterior after each prefix (the
        prior included) decodes every step of its trial, past and future, and is pulled towards the posterior before
        it. Sums over ELBO terms and decode steps, means over trials, as the reference code does.

        :param batch: the trials
        :param kl_weight: weight of the KL term
        :param reward_loss_coef: weight of the reward reconstruction
        :param state_loss_coef: weight of the state reconstruction
        :param elbo_index: ``(n_trials, n_elbo_terms)`` the ELBO terms to evaluate (``None``: all); see
            ``sample_elbo_indices``
        :param decode_index: ``(n_trials, n_elbo, n_decode_steps)`` the steps each term decodes (``None``: all)
        :param noise: ``(T + 1, n_trials, latent_dim)`` standard normal noise of the latent samples (``None``: drawn)
        :param chunk_pairs: (latent, step) pairs per chunk of the decoders
        """
        means, logvars = self.encoder.posteriors(batch)  # (T + 1, B, latent)
        if noise is None:
            noise = th.randn_like(means)
        latents = (means + th.exp(0.5 * logvars) * noise).transpose(0, 1)  # (B, T + 1, latent)
        kl = sequential_kl(means, logvars).t()  # (B, T + 1)
        n_trials, n_latents = kl.shape
        latent_weight = (th.arange(n_latents, device=kl.device) <= batch.lengths[:, None]).float()  # (B, T + 1)
        if elbo_index is not None:
            latents = latents.gather(1, elbo_index[..., None].expand(-1, -1, latents.shape[-1]))
            kl = kl.gather(1, elbo_index)
            latent_weight = th.ones_like(kl)
        step_mask = batch.decode_mask.t()  # (B, T)
        if decode_index is None:
            weights = latent_weight[:, :, None] * step_mask[:, None, :]
        else:
            weights = latent_weight[:, :, None] * step_mask.gather(1, decode_index.flatten(1)).view(decode_index.shape)

        def reconstruction(decoder: PairwiseDecoder) -> th.Tensor:
            step_input = decoder.step_input(batch).transpose(0, 1)
            target = decoder.target(batch).transpose(0, 1)
            return decoder.pair_loss(latents, step_input, target, weights, decode_index, chunk_pairs) / n_trials

        reward_loss = reconstruction(self.reward_decoder)
        state_loss = (
            reconstruction(self.state_decoder) if self.state_decoder is not None else th.zeros_like(reward_loss)
        )
        kl_loss = (kl * latent_weight).sum() / n_trials
        loss = reward_loss_coef * reward_loss + state_loss_coef * state_loss + kl_weight * kl_loss
        return ELBOTerms(loss, reward_loss, state_loss, kl_loss)


class TrialBuffer:
    """
    Whole trials for the VAE updates, kept first-in first-out (VariBAD's VAE buffer). A trial is stored as its trial
    observations ``[obs, previous action, previous reward, done flag]`` from the first to the terminal one, which
    hold every transition of the trial, and the trial observations that ended its inner episodes, where known.

    :param layout: where the parts of a trial observation lie
    :param capacity: number of trials kept (10,000 in the VariBAD reference code)
    """

    def __init__(self, layout: TrialObsLayout, capacity: int = 10_000) -> None:
        if not isinstance(capacity, int | np.integer) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        self.layout, self.capacity = layout, int(capacity)
        self._trials: list[tuple[np.ndarray, np.ndarray | None]] = []
        self._next = 0

    def __len__(self) -> int:
        return len(self._trials)

    def add(self, trial: np.ndarray, inner_terminals: np.ndarray | None = None) -> None:
        """
        Store one trial, replacing the oldest when full.

        :param trial: ``(steps + 1, layout.size)`` trial observations
        :param inner_terminals: ``(n_inner_ends, layout.size)`` the trial observations ending its inner episodes within
            the trial, in order (``info["inner_terminal_observation"]``); ``None`` if unknown
        """
        trial = np.asarray(trial, dtype=np.float32)
        if trial.ndim != 2 or trial.shape[1] != self.layout.size or len(trial) < 2:
            raise ValueError(f"A trial must have shape (steps + 1 >= 2, {self.layout.size}), got {trial.shape}")
        if inner_terminals is not None:
            inner_terminals = np.asarray(inner_terminals, dtype=np.float32).reshape(-1, self.layout.size)
            n_ends = len(inner_end_steps(trial, self.layout))
            if len(inner_terminals) != n_ends:
                raise ValueError(f"The trial ends {n_ends} inner episodes, got {len(inner_terminals)} terminals")
        if len(self._trials) < self.capacity:
            self._trials.append((trial, inner_terminals))
        else:
            self._trials[self._next] = (trial, inner_terminals)
        self._next = (self._next + 1) % self.capacity

    def sample(self, n_trials: int, rng: np.random.Generator, device: th.device | str = "cpu") -> TrialBatch:
        """
        Draw distinct trials (all of them when fewer are stored).

        :param n_trials: number of trials
        :param rng: random generator
        :param device: torch device of the batch
        """
        if not self._trials:
            raise ValueError("The trial buffer is empty: collect at least one whole trial before sampling")
        indices = rng.choice(len(self._trials), size=min(n_trials, len(self._trials)), replace=False)
        trials, inner_terminals = zip(*(self._trials[index] for index in indices), strict=True)
        return TrialBatch.from_trial_observations(trials, self.layout, device, inner_terminals)
