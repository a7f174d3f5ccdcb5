"""``FusedStep``: the VariBAD policy's collection step in a fraction of the torch operations."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from torch import nn

from sb3_meta.common.policies import _HALF_LOG_2PI
from sb3_meta.common.recurrent import RecurrentState

if TYPE_CHECKING:
    from sb3_meta.varibad.policies import VariBADPolicy

#: In-place forms of the usual activations (the step owns its intermediate tensors).
_IN_PLACE_ACTIVATIONS: dict[type[nn.Module], Callable[[th.Tensor], th.Tensor]] = {nn.Tanh: th.tanh_, nn.ReLU: th.relu_}


def _linear_layers(network: nn.Sequential) -> list[nn.Linear]:
    return [module for module in network if isinstance(module, nn.Linear)]


class FusedStep:
    """
    One step of a ``VariBADPolicy`` (``forward`` without autograd) from merged copies of its weights.

    :param policy: the ``VariBADPolicy``; ``FusedStep.supports(policy)`` must hold
    """

    def __init__(self, policy: VariBADPolicy) -> None:
        layout, encoder = policy.layout, policy.vae.encoder
        self.done, self.obs = layout.done, layout.obs
        with th.no_grad():
            # The encoder's embeddings of (action, obs, reward), in the GRU's input order, from [obs, action, reward].
            action, state, reward = (
                module[0] for module in (encoder.action_embedding, encoder.state_embedding, encoder.reward_embedding)
            )
            action_size, state_size = action.out_features, state.out_features
            weight = action.weight.new_zeros(action_size + state_size + reward.out_features, layout.done)
            weight[:action_size, layout.action] = action.weight
            weight[action_size : action_size + state_size, layout.obs] = state.weight
            weight[action_size + state_size :, layout.reward] = reward.weight[:, 0]
            self.embedding = (th.cat([action.bias, state.bias, reward.bias]), weight.t().contiguous())
            gru = encoder.gru
            self.gru = tuple(
                param.clone() for param in (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
            )
            heads = (encoder.mean_head, encoder.logvar_head)
            self.heads = (
                th.cat([head.bias for head in heads]),
                th.cat([head.weight for head in heads]).t().contiguous(),
            )
            # Normalisers: (x - mean) / sqrt(var + eps) over [obs, posterior] at once; identity where disabled.
            shifts, scales = [], []
            for normalizer, size in (
                (policy.obs_normalizer, layout.obs_dim),
                (policy.latent_normalizer, len(self.heads[0])),
            ):
                if isinstance(normalizer, nn.Identity):
                    shifts.append(weight.new_zeros(size))
                    scales.append(weight.new_ones(size))
                else:
                    shifts.append(normalizer.mean)
                    scales.append(th.sqrt(normalizer.var + normalizer.epsilon))
            self.normalizer = (th.cat(shifts), th.cat(scales))
            embeddings = (policy.obs_embedding[0], policy.latent_embedding[0])
            self.features = (
                th.cat([layer.bias for layer in embeddings]),
                th.block_diag(*(layer.weight for layer in embeddings)).t().contiguous(),
            )
            actor, critic = (
                _linear_layers(net) for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net)
            )
            self.width = actor[0].out_features
            self.first = (
                th.cat([actor[0].bias, critic[0].bias]),
                th.cat([actor[0].weight, critic[0].weight]).t().contiguous(),
            )
            self.later = [
                (th.stack([pi.bias, vf.bias])[:, None], th.stack([pi.weight.t(), vf.weight.t()]).contiguous())
                for pi, vf in zip(actor[1:], critic[1:], strict=True)
            ]
            self.action_head = (policy.action_net.bias.clone(), policy.action_net.weight.t().contiguous())
            self.tanh_action_mean = policy.tanh_action_mean
            self.value_head = (policy.value_net.bias.clone(), policy.value_net.weight.t().contiguous())
            mask = th.ones_like(policy.log_std) if policy.action_mask is None else policy.action_mask
            self.std = policy.log_std.exp()
            # log N(mean + std * noise; mean, std) = -0.5 * sum(mask * noise^2) - sum(mask * (log_std + log(2 pi) / 2))
            self.log_prob = (-(mask * (policy.log_std + _HALF_LOG_2PI)).sum(), -0.5 * mask)
        self.activation = _IN_PLACE_ACTIVATIONS.get(policy.activation_fn) or policy.activation_fn()

    @staticmethod
    def supports(policy: VariBADPolicy) -> bool:
        """:return: whether ``policy``'s step can be fused: a Gaussian policy whose actor and critic MLPs have the same
        widths, at least one layer"""
        if not isinstance(policy.action_dist, DiagGaussianDistribution) or policy.squash_output:
            return False
        actor, critic = (
            _linear_layers(net) for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net)
        )
        widths = [[layer.out_features for layer in layers] for layers in (actor, critic)]
        return bool(widths[0]) and widths[0] == widths[1]

    def __call__(
        self, obs: th.Tensor, state: RecurrentState, episode_starts: th.Tensor, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, RecurrentState]:
        """Arguments and results as ``RecurrentTrialPolicy.forward``."""
        embedded = th.relu_(th.addmm(self.embedding[0], obs[:, : self.done], self.embedding[1]))
        hidden = state[0][0]
        starts = (episode_starts > 0)[:, None]
        any_start = bool(starts.any())
        if any_start:  # a trial's first observation: no encoder step, the posterior is the prior (zero state)
            hidden = hidden.masked_fill(starts, 0.0)
        hidden = th.gru_cell(embedded, hidden, *self.gru)
        if any_start:
            hidden = hidden.masked_fill(starts, 0.0)
        posterior = th.addmm(self.heads[0], hidden, self.heads[1])
        inputs = th.cat([obs[:, self.obs], posterior], dim=1).sub_(self.normalizer[0]).div_(self.normalizer[1])
        features = self.activation(th.addmm(self.features[0], inputs, self.features[1]))
        latent = self.activation(th.addmm(self.first[0], features, self.first[1]))  # (n, 2 * width): actor, critic
        latent = latent.view(-1, 2, self.width).transpose(0, 1)  # (2, n, width)
        for bias, weight in self.later:
            latent = self.activation(th.baddbmm(bias, latent, weight))
        mean = th.addmm(self.action_head[0], latent[0], self.action_head[1])
        if self.tanh_action_mean:
            mean = th.tanh_(mean)
        values = th.addmm(self.value_head[0], latent[1], self.value_head[1])
        if deterministic:
            return mean, values, self.log_prob[0].expand(len(mean)).clone(), (hidden[None],)
        noise = th.randn_like(mean)
        actions = th.addcmul(mean, noise, self.std)
        log_prob = th.addmv(self.log_prob[0], noise.square_(), self.log_prob[1])
        return actions, values, log_prob, (hidden[None],)
