"""The VariBAD VAE: the batched ELBO against a per-timestep loop, the KL, the trial batch and the trial buffer."""

import numpy as np
import pytest
import torch as th
from torch import nn
from torch.distributions import Normal, kl_divergence
from torch.nn import functional as F

from sb3_meta.envs import TrialObsLayout
from sb3_meta.varibad.buffers import TrialBatch, TrialBuffer
from sb3_meta.varibad.decoders import PairwiseDecoder
from sb3_meta.varibad.vae import VariBADVAE, gaussian_kl, sample_elbo_indices, sequential_kl

LAYOUT = TrialObsLayout(obs_dim=3, action_dim=2)


def random_trial(rng: np.random.Generator, steps: int, inner_ends: tuple[int, ...] = ()) -> np.ndarray:
    """Trial observations of ``steps`` steps; done flags at the given observation indices and at the last one."""
    trial = rng.normal(size=(steps + 1, LAYOUT.size)).astype(np.float32)
    trial[:, LAYOUT.done] = 0.0
    trial[0, LAYOUT.action], trial[0, LAYOUT.reward] = 0.0, 0.0
    for index in (*inner_ends, steps):
        trial[index, LAYOUT.done] = 1.0
    return trial


def make_batch(lengths=(6, 4, 6)) -> TrialBatch:
    rng = np.random.default_rng(0)
    trials = [random_trial(rng, length, inner_ends=(3,) if length > 4 else ()) for length in lengths]
    return TrialBatch.from_trial_observations(trials, LAYOUT)


def naive_decoder(decoder: PairwiseDecoder, latent: th.Tensor, step_input: th.Tensor) -> th.Tensor:
    """The decoder as one MLP on the concatenated input, one pair at a time."""
    weight = th.cat([decoder.latent_input.weight, decoder.step_input_layer.weight], dim=1)
    hidden = F.linear(th.cat([latent, step_input]), weight, decoder.step_input_layer.bias)
    for layer in decoder.layers:
        hidden = layer(F.relu(hidden))
    return hidden


def naive_elbo(vae, batch, noise, kl_weight, state_coef, elbo_index=None, decode_index=None):
    """The ELBO with Python loops over trials, time steps, ELBO terms and decode steps."""
    encoder = vae.encoder
    reward_total, state_total, kl_total = 0.0, 0.0, 0.0
    n_trials = batch.obs.shape[1]
    decoders = [(vae.reward_decoder, 1.0)] + ([(vae.state_decoder, state_coef)] if vae.state_decoder else [])
    for trial in range(n_trials):
        length = int(batch.lengths[trial])
        hidden = th.zeros(1, 1, encoder.hidden_size)
        mean, logvar = encoder.heads(hidden[0, 0])
        posteriors = [(mean, logvar)]
        for step in range(length):
            embedded = encoder.embed(batch.actions[step, trial], batch.obs[step + 1, trial], batch.rewards[step, trial])
            _, hidden = encoder.gru(embedded[None, None], hidden)
            posteriors.append(encoder.heads(hidden[0, 0]))
        terms = range(length + 1) if elbo_index is None else elbo_index[trial].tolist()
        for position, term in enumerate(terms):
            mean, logvar = posteriors[term]
            before = posteriors[term - 1] if term > 0 else (th.zeros_like(mean), th.zeros_like(logvar))
            kl_total = (
                kl_total
                + kl_divergence(Normal(mean, th.exp(0.5 * logvar)), Normal(before[0], th.exp(0.5 * before[1]))).sum()
            )
            latent = mean + th.exp(0.5 * logvar) * noise[term, trial]
            steps = range(length) if decode_index is None else decode_index[trial, position].tolist()
            for step in steps:
                if batch.decode_mask[step, trial] == 0:
                    continue
                for decoder, _ in decoders:
                    step_input = decoder.step_input(batch)[step, trial]
                    error = (naive_decoder(decoder, latent, step_input) - decoder.target(batch)[step, trial]).pow(2)
                    if decoder is vae.reward_decoder:
                        reward_total = reward_total + error.mean()
                    else:
                        state_total = state_total + error.mean()
    # The reference sums the KL over trials and averages the reconstructions.
    reward_total, state_total = reward_total / n_trials, state_total / n_trials
    loss = reward_total + state_coef * state_total + kl_weight * kl_total
    return loss, reward_total, state_total, kl_total / n_trials


VAE_OPTIONS = [
    {},
    {"reward_decoder_prev_obs": True, "reward_decoder_action": True, "decode_state": True},
    {"reward_decoder_layers": (8,), "decode_state": True, "state_decoder_layers": (6, 5, 4)},
]


@pytest.mark.parametrize("options", VAE_OPTIONS)
@pytest.mark.parametrize("subsample", [None, (3, 4), (None, 2)])
@pytest.mark.parametrize("chunk_pairs", [1, 5, 10_000])
def test_batched_elbo_equals_loop(options, subsample, chunk_pairs):
    th.manual_seed(0)
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, latent_dim=3, encoder_hidden_size=8, **options)
    batch = make_batch()
    noise = th.randn(batch.obs.shape[0], batch.obs.shape[1], 3)
    elbo_index = decode_index = None
    if subsample is not None:
        elbo_index, decode_index = sample_elbo_indices(
            batch.lengths, *subsample, generator=th.Generator().manual_seed(1)
        )
    kwargs = {"kl_weight": 0.3, "state_loss_coef": 0.7}

    terms = vae.elbo(
        batch, **kwargs, elbo_index=elbo_index, decode_index=decode_index, noise=noise, chunk_pairs=chunk_pairs
    )
    grads = th.autograd.grad(terms.loss, list(vae.parameters()))
    expected = naive_elbo(vae, batch, noise, 0.3, 0.7, elbo_index, decode_index)
    expected_grads = th.autograd.grad(expected[0], list(vae.parameters()))

    for value, reference in zip(terms, expected, strict=True):
        th.testing.assert_close(value, th.as_tensor(reference, dtype=th.float32), rtol=1e-5, atol=1e-5)
    assert terms.reward_reconstruction > 0 and terms.kl > 0
    for (name, _), grad, reference in zip(vae.named_parameters(), grads, expected_grads, strict=True):
        th.testing.assert_close(grad, reference, rtol=1e-4, atol=1e-5, msg=lambda msg, name=name: f"{name}: {msg}")


@pytest.mark.parametrize("subsample", [False, True])
def test_pair_loss_in_either_memory_layout(subsample):
    # The ELBO passes time-major tensors seen batch-major; contiguous batch-major inputs give the same loss and grads.
    th.manual_seed(0)
    decoder = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, reward_decoder_layers=(8, 4)).reward_decoder
    latents, time_major = th.randn(3, 7, 5), th.randn(6, 3, 32)
    target, weights = th.randn(3, 6, 1), th.rand(3, 7, 4 if subsample else 6)
    decode_index = th.randint(0, 6, (3, 7, 4)) if subsample else None
    results = []
    for step_input in (time_major.transpose(0, 1), time_major.transpose(0, 1).contiguous()):
        step_input = step_input.clone().requires_grad_()
        loss = decoder.pair_loss(latents, step_input, target, weights, decode_index, chunk_pairs=10)
        parameters = [*decoder.latent_input.parameters(), *decoder.step_input_layer.parameters()]
        results.append((loss, *th.autograd.grad(loss, [step_input, *parameters, *decoder.layers.parameters()])))
    for value, expected in zip(*results, strict=True):
        th.testing.assert_close(value, expected)


def test_elbo_without_grad_matches():
    th.manual_seed(0)
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, encoder_hidden_size=8)
    batch = make_batch()
    noise = th.randn(batch.obs.shape[0], batch.obs.shape[1], 5)
    with th.no_grad():
        loss = vae.elbo(batch, noise=noise).loss
    th.testing.assert_close(loss, vae.elbo(batch, noise=noise).loss)


def test_kl_matches_torch_distributions():
    generator = th.Generator().manual_seed(0)
    mean, logvar, prior_mean, prior_logvar = (th.randn(7, 4, 5, generator=generator) for _ in range(4))
    expected = kl_divergence(Normal(mean, th.exp(0.5 * logvar)), Normal(prior_mean, th.exp(0.5 * prior_logvar)))
    th.testing.assert_close(gaussian_kl(mean, logvar, prior_mean, prior_logvar), expected.sum(-1))

    sequence = sequential_kl(mean, logvar)
    standard = kl_divergence(Normal(mean[0], th.exp(0.5 * logvar[0])), Normal(0.0, 1.0)).sum(-1)
    th.testing.assert_close(sequence[0], standard)
    previous = kl_divergence(Normal(mean[1:], th.exp(0.5 * logvar[1:])), Normal(mean[:-1], th.exp(0.5 * logvar[:-1])))
    th.testing.assert_close(sequence[1:], previous.sum(-1))


def test_trial_batch_layout_and_masks():
    rng = np.random.default_rng(0)
    long_trial, short_trial = random_trial(rng, 5, inner_ends=(2,)), random_trial(rng, 3)
    batch = TrialBatch.from_trial_observations([long_trial, short_trial], LAYOUT)
    assert batch.obs.shape == (6, 2, 3) and batch.actions.shape == (5, 2, 2) and batch.rewards.shape == (5, 2, 1)
    np.testing.assert_array_equal(batch.lengths.numpy(), [5, 3])
    np.testing.assert_array_equal(batch.actions[:, 0].numpy(), long_trial[1:, LAYOUT.action])
    np.testing.assert_array_equal(batch.rewards[:, 0, 0].numpy(), long_trial[1:, LAYOUT.reward])
    np.testing.assert_array_equal(batch.next_obs[:, 0].numpy(), long_trial[1:, LAYOUT.obs])
    # Step 1 ends an inner episode (its next obs, index 2, is the reset one); the trial's last step decodes.
    np.testing.assert_array_equal(batch.decode_mask.t().numpy(), [[1, 0, 1, 1, 1], [1, 1, 1, 0, 0]])
    assert batch.obs[4:, 1].abs().sum() == 0


def test_trial_batch_decodes_inner_ends_with_their_terminal_observations():
    rng = np.random.default_rng(0)
    trial, other = random_trial(rng, 7, inner_ends=(2, 5)), random_trial(rng, 3, inner_ends=(1,))
    terminals = rng.normal(size=(2, LAYOUT.size)).astype(np.float32)
    batch = TrialBatch.from_trial_observations([trial, other], LAYOUT, inner_terminals=[terminals, None])
    # Steps 1 and 4 reach the terminals; every other step reaches the next trial observation.
    expected = trial[1:, LAYOUT.obs].copy()
    expected[[1, 4]] = terminals[:, LAYOUT.obs]
    np.testing.assert_array_equal(batch.next_obs[:, 0].numpy(), expected)
    np.testing.assert_array_equal(batch.decode_mask.t().numpy(), [[1] * 7, [0, 1, 1, 0, 0, 0, 0]])
    # The encoder reads the trial observations either way.
    np.testing.assert_array_equal(batch.obs[1:, 0].numpy(), trial[1:, LAYOUT.obs])
    with pytest.raises(ValueError, match="Trial 0 ends 2 inner episodes but has 1 inner terminals"):
        TrialBatch.from_trial_observations([trial], LAYOUT, inner_terminals=[terminals[:1]])
    with pytest.raises(ValueError, match="The trial ends 2 inner episodes, got 3 terminals"):
        TrialBuffer(LAYOUT).add(trial, np.concatenate([terminals, terminals[:1]]))


def test_sample_elbo_indices_in_range():
    lengths = th.tensor([5, 2, 9])
    elbo_index, decode_index = sample_elbo_indices(lengths, 50, 40, th.Generator().manual_seed(0))
    assert elbo_index.shape == (3, 50) and decode_index.shape == (3, 50, 40)
    assert (elbo_index <= lengths[:, None]).all() and (elbo_index >= 0).all()
    assert set(elbo_index[1].tolist()) == {0, 1, 2}
    assert (decode_index < lengths[:, None, None]).all() and (decode_index >= 0).all()
    assert sample_elbo_indices(lengths, None, 4)[1].shape == (3, 10, 4)
    with pytest.raises(ValueError, match="n_decode_steps must be a positive integer or None"):
        sample_elbo_indices(lengths, 3, 0)


def test_posterior_prior_is_zero_hidden_state():
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, encoder_hidden_size=8)
    means, logvars = vae.encoder.posteriors(make_batch())
    prior = vae.encoder.heads(th.zeros(8))
    th.testing.assert_close(means[0], prior[0].expand(3, -1))
    th.testing.assert_close(logvars[0], prior[1].expand(3, -1))


def test_truncated_backpropagation_keeps_values_and_cuts_gradients():
    # Every 2 steps the hidden state is detached: the same posteriors, but the one after step 4 gets no gradient from
    # the observations of steps 1 and 2 (they lie in an earlier chunk); without truncation it does.
    th.manual_seed(0)
    encoder = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, encoder_hidden_size=8).encoder
    batch = make_batch()
    next_obs = batch.obs[1:].clone().requires_grad_()
    hidden = encoder.initial_hidden(3)
    whole = encoder(batch.actions, next_obs, batch.rewards, hidden)[0]
    truncated = encoder(batch.actions, next_obs, batch.rewards, hidden, bptt_steps=2)[0]
    th.testing.assert_close(truncated, whole)
    (gradient,) = th.autograd.grad(truncated[3].sum(), next_obs)
    assert gradient[:2].abs().max() == 0 and gradient[2:4].abs().max() > 0
    (gradient,) = th.autograd.grad(whole[3].sum(), next_obs)
    assert gradient[:2].abs().max() > 0


def test_trial_buffer_fifo_and_sampling():
    rng = np.random.default_rng(0)
    buffer = TrialBuffer(LAYOUT, capacity=3)
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(2, rng)
    trials = [random_trial(rng, steps) for steps in (2, 3, 4, 5)]
    for trial in trials:
        buffer.add(trial)
    assert len(buffer) == 3
    batch = buffer.sample(10, rng)
    # The oldest trial (2 steps) was replaced; all three others come back once each.
    assert sorted(batch.lengths.tolist()) == [3, 4, 5]
    with pytest.raises(ValueError, match=r"shape \(steps \+ 1 >= 2, 7\)"):
        buffer.add(np.zeros((4, 6)))
    with pytest.raises(ValueError, match="capacity must be a positive integer, got 0"):
        TrialBuffer(LAYOUT, capacity=0)


@pytest.mark.parametrize("subsample", [None, (20, 15)])
def test_elbo_at_reference_sizes_matches_nn_gru_encoder(subsample):
    # The default (reference) sizes, GRU 128 and decoder 64, 32, over trials of several chunks: the ELBO and every
    # gradient equal those of the same VAE whose encoder runs torch's nn.GRU, within float32 rounding.
    th.manual_seed(0)
    rng = np.random.default_rng(0)
    batch = TrialBatch.from_trial_observations(
        [random_trial(rng, steps, inner_ends=(20,)) for steps in (60, 45, 60)], LAYOUT
    )
    vae = VariBADVAE(LAYOUT.obs_dim, LAYOUT.action_dim, decode_state=True)
    noise = th.randn(batch.obs.shape[0], batch.obs.shape[1], vae.encoder.latent_dim)
    elbo_index = decode_index = None
    if subsample is not None:
        elbo_index, decode_index = sample_elbo_indices(
            batch.lengths, *subsample, generator=th.Generator().manual_seed(1)
        )
    results = []
    for gru in (vae.encoder.gru, nn.GRU(vae.encoder.gru.input_size, vae.encoder.hidden_size)):
        gru.load_state_dict(vae.encoder.gru.state_dict())
        vae.encoder.gru = gru
        terms = vae.elbo(batch, elbo_index=elbo_index, decode_index=decode_index, noise=noise, chunk_pairs=512)
        results.append((terms, th.autograd.grad(terms.loss, list(vae.parameters()))))
    (terms, grads), (expected_terms, expected_grads) = results
    for value, expected in zip(terms, expected_terms, strict=True):
        th.testing.assert_close(value, expected, rtol=1e-5, atol=1e-5)
    for (name, _), grad, expected in zip(vae.named_parameters(), grads, expected_grads, strict=True):
        th.testing.assert_close(grad, expected, rtol=1e-4, atol=1e-5, msg=lambda msg, name=name: f"{name}: {msg}")
