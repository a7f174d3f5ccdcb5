"""MAML's losses as functions of the actor's outputs, with their derivatives in closed form, and the inner step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch as th

from sb3_meta.maml.linearization import OutputCurvature, OutputLoss, linearize
from sb3_meta.maml.policies import FunctionalActor, Params, actor_forward, gaussian_kl, gaussian_log_prob


class TaskSamples(NamedTuple):
    """
    The valid steps of one task's episodes, flattened, with their normalised advantages and their weights.

    Every mean over the steps is weighted so that each episode counts equally whatever its length, as
    pytorch-maml-rl's ``weighted_mean`` (per episode) followed by a mean over episodes: a step of an episode of length
    ``T`` among ``n_episodes`` weighs ``1 / (n_episodes * T)``. With episodes of equal length (navigation, cheetahs)
    that is the plain mean; only early terminations (AntDir) make a difference.
    """

    observations: th.Tensor  # (n_samples, obs_dim)
    actions: th.Tensor  # (n_samples, action_dim)
    advantages: th.Tensor  # (n_samples,)
    weights: th.Tensor  # (n_samples,), positive, summing to 1


def _kept_dimensions(log_std: th.Tensor, action_mask: th.Tensor | None) -> th.Tensor:
    # 1.0 on the meaningful action dimensions, 0.0 on the padded ones: zero derivatives there, as indexing gives.
    return th.ones_like(log_std) if action_mask is None else action_mask.to(log_std.dtype)


class ReinforceLoss(OutputLoss):
    """
    The inner-loop REINFORCE loss ``-sum(weight * log pi(a|s) * advantage)`` of one task (the episode-weighted mean,
    ``TaskSamples``), as a function of the policy's outputs on its observations, with its derivatives in closed form.

    :param samples: the task's episodes
    :param action_mask: meaningful action dimensions (``None``: all)
    """

    def __init__(self, samples: TaskSamples, action_mask: th.Tensor | None) -> None:
        self.samples, self.action_mask = samples, action_mask

    def __call__(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        log_prob = gaussian_log_prob(mean, log_std, self.samples.actions, self.action_mask)
        return -(log_prob * self.samples.advantages * self.samples.weights).sum()

    def curvature(self, mean: th.Tensor, log_std: th.Tensor, second_order: bool) -> OutputCurvature:
        # l = sum_i w_i sum_d (z_id^2 / 2 + log_std_d) + const, z = (a - mean) / std, w = advantage * weight.
        kept = _kept_dimensions(log_std, self.action_mask)
        inverse_std = th.exp(-log_std)
        z = (self.samples.actions - mean) * inverse_std
        weights = (self.samples.advantages * self.samples.weights).unsqueeze(-1)
        weighted_slope = weights * z * inverse_std  # -dl/dmean
        gradient = (-weighted_slope * kept, -(weights * (z * z - 1.0)).sum(0) * kept)
        mean_curvature = weights * inverse_std * inverse_std * kept  # d2l/dmean2
        cross_curvature = 2.0 * weighted_slope * kept  # d2l/dmean dlog_std
        log_std_curvature = 2.0 * (weights * z * z).sum(0) * kept  # d2l/dlog_std2

        def hessian_product(tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
            mean_tangent, log_std_tangent = tangent
            return (
                mean_curvature * mean_tangent + cross_curvature * log_std_tangent,
                (cross_curvature * mean_tangent).sum(0) + log_std_curvature * log_std_tangent,
            )

        return OutputCurvature(self(mean, log_std), gradient, hessian_product if second_order else None)


class KLToCurrentLoss(OutputLoss):
    """
    The weighted mean ``KL(pi || pi_current)`` to the policy whose outputs the derivatives are taken at: value and
    gradient are zero there, its Hessian in closed form (the Fisher information of the Gaussian).

    :param weights: the weight of each sample (``TaskSamples.weights``)
    :param action_mask: meaningful action dimensions (``None``: all)
    """

    def __init__(self, weights: th.Tensor, action_mask: th.Tensor | None) -> None:
        self.weights, self.action_mask = weights, action_mask

    def __call__(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        return (gaussian_kl(mean, log_std, mean.detach(), log_std.detach(), self.action_mask) * self.weights).sum()

    def curvature(self, mean: th.Tensor, log_std: th.Tensor, second_order: bool) -> OutputCurvature:
        kept = _kept_dimensions(log_std, self.action_mask)
        mean_curvature = th.exp(-2.0 * log_std) * kept * self.weights.unsqueeze(-1)
        log_std_curvature = 2.0 * kept * self.weights.sum()

        def hessian_product(tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
            return tangent[0] * mean_curvature, log_std_curvature * tangent[1]

        zeros = (th.zeros_like(mean), th.zeros_like(log_std))
        return OutputCurvature(mean.new_zeros(()), zeros, hessian_product if second_order else None)


def reinforce_loss(
    actor: FunctionalActor, params: Params, samples: TaskSamples, action_mask: th.Tensor | None
) -> th.Tensor:
    """:return: the inner-loop REINFORCE loss of one task (``ReinforceLoss``) under ``params``"""
    return ReinforceLoss(samples, action_mask)(*actor_forward(actor, params, samples.observations))


def inner_update(
    actor: FunctionalActor,
    params: Params,
    samples: TaskSamples,
    fast_lr: float,
    action_mask: th.Tensor | None,
    create_graph: bool = False,
) -> Params:
    """
    One inner gradient step ``theta' = theta - fast_lr * grad(REINFORCE loss)`` on one task.

    :param actor: the functional view of the policy
    :param params: the parameters to adapt (with ``create_graph``: tensors that require grad, or part of a graph that
        does)
    :param samples: the task's episodes
    :param fast_lr: inner step size
    :param action_mask: meaningful action dimensions (``None``: all)
    :param create_graph: keep the step differentiable (second-order MAML through autograd); without it the gradient
        is the one ``MetaObjective`` adapts with (``linearize``), so that acting, the objective and the line search
        see the same adapted parameters
    :return: the adapted parameters
    """
    if create_graph:
        with th.enable_grad():
            loss = reinforce_loss(actor, params, samples, action_mask)
            grads = th.autograd.grad(loss, tuple(params.values()), create_graph=True)
    else:
        params = {name: param.detach() for name, param in params.items()}
        loss_function = ReinforceLoss(samples, action_mask)
        grads = linearize(actor, params, samples.observations, loss_function, second_order=False).loss_gradient
    return {name: param - fast_lr * grad for (name, param), grad in zip(params.items(), grads, strict=True)}
