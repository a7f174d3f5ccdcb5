"""
The VariBAD belief model (Zintgraf et al. 2020, section 3): ``VariBADVAE`` and the ELBO over every prefix of stored
trials.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch as th
from torch import nn

from sb3_meta.varibad.buffers import TrialBatch
from sb3_meta.varibad.decoders import DEFAULT_CHUNK_PAIRS, PairwiseDecoder, RewardDecoder, StateDecoder
from sb3_meta.varibad.encoder import BeliefEncoder


class ELBOTerms(NamedTuple):
    """
    The VAE loss and its parts, each summed over ELBO terms and decode steps and averaged over trials.

    :param loss: the weighted sum minimised by the VAE update (negative ELBO), in which the KL term is summed over the
        trials, not averaged: the reconstruction weighs ``1 / n_trials`` per trial and the KL ``kl_weight``, as in the
        VariBAD reference code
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
        bptt_steps: int | None = None,
    ) -> ELBOTerms:
        """
        The negative ELBO over every prefix of the trials (VariBAD section 3.3): the posterior after each prefix (the
        prior included) decodes every step of its trial, past and future, and is pulled towards the posterior before
        it. Sums over ELBO terms and decode steps; the reconstruction is averaged over the trials and the KL summed over
        them in the loss, as the reference code does (its ``compute_loss``).

        :param batch: the trials
        :param kl_weight: weight of the KL term
        :param reward_loss_coef: weight of the reward reconstruction
        :param state_loss_coef: weight of the state reconstruction
        :param elbo_index: ``(n_trials, n_elbo_terms)`` the ELBO terms to evaluate (``None``: all); see
            ``sample_elbo_indices``
        :param decode_index: ``(n_trials, n_elbo, n_decode_steps)`` the steps each term decodes (``None``: all)
        :param noise: ``(T + 1, n_trials, latent_dim)`` standard normal noise of the latent samples (``None``: drawn)
        :param chunk_pairs: (latent, step) pairs per chunk of the decoders
        :param bptt_steps: truncate the encoder's backpropagation every this many steps (``None``: whole trials)
        """
        means, logvars = self.encoder.posteriors(batch, bptt_steps)  # (T + 1, B, latent)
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
        kl_sum = (kl * latent_weight).sum()
        loss = reward_loss_coef * reward_loss + state_loss_coef * state_loss + kl_weight * kl_sum
        return ELBOTerms(loss, reward_loss, state_loss, kl_sum / n_trials)
