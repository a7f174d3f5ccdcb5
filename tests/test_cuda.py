"""
SB3's ``device=`` convention: RL², VariBAD (its VAE included) and MAML keep their tensors on the model's device while
they collect, train, predict, save and load. Every test runs on the CPU, named explicitly, and on CUDA where a GPU is
present (skipped otherwise), through the same code paths.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_meta.common.evaluation import evaluate_meta
from sb3_meta.envs import make_meta_vec_env
from sb3_meta.maml import MAML
from sb3_meta.rl2 import RL2
from sb3_meta.varibad import VariBAD
from sb3_meta.varibad.vae import VariBADVAE, sample_elbo_indices
from tests.helpers import VARIBAD_SMALL

NAV = "sb3_meta/PointNav-v0"
DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not th.cuda.is_available(), reason="needs a CUDA GPU")),
]


def trials(n_envs: int = 2, seed: int = 0):
    """PointNav trials of 2 episodes of 100 steps."""
    return make_meta_vec_env(NAV, n_envs=n_envs, seed=seed, episodes_per_trial=2)


def assert_on(module: nn.Module, device: str) -> None:
    tensors = [*module.parameters(), *module.buffers()]
    assert tensors and {tensor.device.type for tensor in tensors} == {device}


@pytest.mark.parametrize("device", DEVICES)
def test_rl2_on_device(device, tmp_path):
    model = RL2("MlpRL2Policy", trials(), n_steps=50, batch_size=100, device=device, seed=0)
    assert model.device.type == device
    assert_on(model.policy, device)
    model.learn(2 * model.n_steps * model.n_envs)
    assert next(model.rollout_buffer.get(None)).observations.device.type == device
    assert np.isfinite(evaluate_meta(model, trials(seed=1), n_trials=2)[0]).all()
    model.save(tmp_path / "rl2.zip")
    loaded = RL2.load(tmp_path / "rl2.zip", device=device)
    assert_on(loaded.policy, device)
    obs = trials().reset()
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-6
    )


@pytest.mark.parametrize("device", DEVICES)
def test_varibad_on_device(device, tmp_path):
    # Enough frames for whole trials of 200 steps in the VAE buffer, hence VAE updates.
    model = VariBAD("MlpVariBADPolicy", trials(), device=device, seed=0, **VARIBAD_SMALL)
    assert model.device.type == device
    assert_on(model.policy, device)
    assert_on(model.vae, device)
    vae_before = [param.detach().clone() for param in model.vae.parameters()]
    model.learn(5 * model.n_steps * model.n_envs)
    assert len(model.vae_buffer) > 0
    assert any(not th.equal(before, after) for before, after in zip(vae_before, model.vae.parameters(), strict=True))
    assert next(model.rollout_buffer.get(None)).observations.device.type == device
    for optimizer in (model.policy.optimizer, model.vae_optimizer):  # fused Adam: its step counts too
        states = [value for state in optimizer.state.values() for value in state.values()]
        assert states and {value.device.type for value in states} == {device}
    assert np.isfinite(evaluate_meta(model, trials(seed=1), n_trials=2)[0]).all()
    # The rollout's fused step on the device gives the modules' step.
    obs = th.as_tensor(model.rollout_buffer.observations[7], device=device)
    state = (th.as_tensor(model.rollout_buffer.states[0][7], device=device),)
    starts = th.zeros(model.n_envs, device=device)
    with th.no_grad():
        with model.policy.fused_steps():
            fused = model.policy(obs, state, starts, deterministic=True)
        modules = model.policy(obs, state, starts, deterministic=True)
    for value, expected in zip(fused[:3], modules[:3], strict=True):
        assert value.device.type == device
        th.testing.assert_close(value, expected, rtol=1e-5, atol=1e-5)
    model.save(tmp_path / "varibad.zip")
    loaded = VariBAD.load(tmp_path / "varibad.zip", device=device)
    assert_on(loaded.policy, device)
    for param, expected in zip(loaded.vae.parameters(), model.vae.parameters(), strict=True):
        th.testing.assert_close(param, expected)


@pytest.mark.parametrize("subsample", [(None, None), (5, 7)])
@pytest.mark.parametrize("device", DEVICES)
def test_elbo_on_device_equals_cpu(device, subsample):
    model = VariBAD("MlpVariBADPolicy", trials(), device=device, seed=0, **VARIBAD_SMALL)
    model.learn(5 * model.n_steps * model.n_envs)
    batch = model.vae_buffer.sample(4, np.random.default_rng(0), device)
    assert {tensor.device.type for tensor in batch} == {device}
    elbo_index, decode_index = sample_elbo_indices(batch.lengths, *subsample)
    noise = th.randn(*batch.obs.shape[:2], model.vae.encoder.latent_dim, device=device)
    cpu_vae = VariBADVAE(2, 2, encoder_hidden_size=16)
    cpu_vae.load_state_dict(model.vae.state_dict())
    results = []
    for vae, to in ((model.vae, device), (cpu_vae, "cpu")):
        indices = [None if index is None else index.to(to) for index in (elbo_index, decode_index)]
        terms = vae.elbo(
            batch._replace(**{name: tensor.to(to) for name, tensor in batch._asdict().items()}),
            elbo_index=indices[0],
            decode_index=indices[1],
            noise=noise.to(to),
        )
        assert terms.loss.device.type == to
        results.append([terms.loss, *th.autograd.grad(terms.loss, list(vae.parameters()))])
    for value, expected in zip(*results, strict=True):
        th.testing.assert_close(value.cpu(), expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_maml_on_device(device, tmp_path):
    model = MAML(
        "MlpPolicy",
        make_meta_vec_env(NAV, n_envs=4, seed=0),
        meta_batch_size=2,
        fast_batch_size=2,
        device=device,
        seed=0,
    )
    assert model.device.type == device
    assert_on(model.policy, device)
    before = [param.detach().clone() for param in model.policy.parameters()]
    model.learn(800)
    assert_on(model.policy, device)
    assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    adapted = model.adapt(make_meta_vec_env(NAV, n_envs=2, seed=5, task=[0.0, 1.0]), n_steps=1)
    assert_on(adapted, device)
    model.save(tmp_path / "maml.zip")
    loaded = MAML.load(tmp_path / "maml.zip", device=device)
    assert_on(loaded.policy, device)
    for name, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[name], value), name
    obs = np.zeros((1, 2), dtype=np.float32)
    # The same weights; the products may still round apart by an ulp (the kernel can depend on memory alignment).
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0], rtol=1e-6, atol=1e-8
    )
