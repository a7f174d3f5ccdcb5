"""``MetaObjective``: the TRPO problem of one MAML meta-iteration, differentiated through the inner steps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch as th

from sb3_meta.maml.linearization import ActorLinearization, linearize
from sb3_meta.maml.losses import KLToCurrentLoss, ReinforceLoss, TaskSamples, inner_update
from sb3_meta.maml.policies import FunctionalActor, actor_forward, gaussian_kl, gaussian_log_prob


def _flat(tensors: Sequence[th.Tensor]) -> th.Tensor:
    return th.cat([tensor.reshape(-1) for tensor in tensors])


class _AdaptedTask(NamedTuple):
    """What the meta-gradient and the Hessian-vector products of one task differentiate."""

    inner_steps: list[ActorLinearization]  # per inner step: the inner loss around that step's parameters
    kl: ActorLinearization  # the KL to the old post-adaptation policy, around theta'
    old: tuple[th.Tensor, th.Tensor, th.Tensor]  # the old policy's mean, log_std and log-probabilities


class MetaObjective:
    """
    The TRPO problem of one meta-iteration at the current parameters ``theta``: the post-adaptation surrogate loss, its
    meta-gradient, the Hessian-vector product of the mean ``KL(pi_theta' || pi_old)`` and the line-search evaluation.

    Per task, ``theta'(theta)`` runs the inner steps and ``J = d theta' / d theta`` is the product over the steps of
    ``I - fast_lr * H_k``, ``H_k`` the Hessian of the inner loss at that step's parameters. The KL is a function of the
    policy's outputs (mean, log_std) on the post-adaptation batch, and it and its gradient in those outputs are zero at
    ``theta``, where the new policy is the old one. Its Hessian in ``theta`` is therefore exactly ``J^T G^T H_out G J``,
    ``G`` the Jacobian of the outputs in ``theta'`` and ``H_out`` the KL's Hessian in the outputs: every term with a
    second derivative of the network or of the adaptation is multiplied by a zero gradient. The product is computed as
    such, task by task, from linearisations of the actor (``linearize``): ``J`` and ``J^T`` by Hessian-vector products
    of the inner losses, the middle by a Gauss-Newton product at ``theta'``. That gives what double backpropagation
    through the whole adaptation (pytorch-maml-rl) gives, for a fraction of the work, and keeps each task's tensors
    small enough to stay in cache.

    :param actor: the functional view of the policy; its current parameters are ``theta``
    :param train_samples: for each inner step, the episodes of every task (``[step][task]``)
    :param valid_samples: the post-adaptation episodes of every task
    :param fast_lr: inner step size
    :param first_order: treat ``J`` as the identity (first-order MAML)
    :param action_mask: meaningful action dimensions (``None``: all)
    """

    def __init__(
        self,
        actor: FunctionalActor,
        train_samples: Sequence[Sequence[TaskSamples]],
        valid_samples: Sequence[TaskSamples],
        fast_lr: float,
        first_order: bool,
        action_mask: th.Tensor | None,
    ) -> None:
        self.actor, self.train_samples, self.valid_samples = actor, train_samples, valid_samples
        self.fast_lr, self.first_order, self.action_mask = fast_lr, first_order, action_mask
        theta = {name: param.detach() for name, param in actor.parameter_dict().items()}
        self._shapes = [param.shape for param in theta.values()]
        self._names = list(theta)
        self._tasks: list[_AdaptedTask] = []
        losses, gradient = [], th.zeros_like(_flat(list(theta.values())))
        for task, samples in enumerate(valid_samples):
            params, inner_steps = theta, []
            for step_samples in train_samples:
                inner = linearize(
                    actor,
                    params,
                    step_samples[task].observations,
                    ReinforceLoss(step_samples[task], action_mask),
                    second_order=not first_order,
                )
                inner_steps.append(inner)
                params = {
                    name: param - fast_lr * grad
                    for (name, param), grad in zip(params.items(), inner.loss_gradient, strict=True)
                }
            kl = linearize(actor, params, samples.observations, KLToCurrentLoss(samples.weights, action_mask))
            with th.enable_grad():
                mean, log_std = (output.clone().requires_grad_() for output in kl.outputs)
                log_prob = gaussian_log_prob(mean, log_std, samples.actions, action_mask)
                # The ratio is 1 here; its gradient is that of the importance-sampled surrogate.
                surrogate = -(th.exp(log_prob - log_prob.detach()) * samples.advantages * samples.weights).sum()
                surrogate_output_grads = th.autograd.grad(surrogate, (mean, log_std))
            self._tasks.append(
                _AdaptedTask(inner_steps if not first_order else [], kl, (*kl.outputs, log_prob.detach()))
            )
            losses.append(surrogate.detach())
            meta_gradient = self._transpose_jacobian_product(task, kl.vjp(surrogate_output_grads))
            gradient += _flat(meta_gradient) / len(valid_samples)
        #: the surrogate loss at ``theta``, averaged over tasks
        self.loss = float(th.stack(losses).mean())
        #: its gradient with respect to ``theta`` (flat), through the adaptation
        self.gradient = gradient

    def _unflatten(self, vector: th.Tensor) -> tuple[th.Tensor, ...]:
        chunks = th.split(vector, [int(np.prod(shape)) for shape in self._shapes])
        return tuple(chunk.view(shape) for chunk, shape in zip(chunks, self._shapes, strict=True))

    def _jacobian_product(self, task: int, vector: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        # J v, the steps in order: each multiplies by (I - fast_lr * H_k).
        for inner in self._tasks[task].inner_steps:
            hessian_vector = inner.hessian_vector_product(vector)
            vector = tuple(th.add(v, hv, alpha=-self.fast_lr) for v, hv in zip(vector, hessian_vector, strict=True))
        return vector

    def _transpose_jacobian_product(self, task: int, vector: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        # J^T v, the steps in reverse order; each Hessian is symmetric.
        for inner in reversed(self._tasks[task].inner_steps):
            hessian_vector = inner.hessian_vector_product(vector)
            vector = tuple(th.add(v, hv, alpha=-self.fast_lr) for v, hv in zip(vector, hessian_vector, strict=True))
        return vector

    def hessian_vector_product(self, vector: th.Tensor, damping: float = 0.0) -> th.Tensor:
        """
        :param vector: a flat vector of the size of ``theta``
        :param damping: added multiple of ``vector`` (conjugate-gradient damping)
        :return: ``(H + damping I) vector``, ``H`` the Hessian of the task-averaged KL with respect to ``theta``
        """
        product = th.zeros_like(vector)
        tangent = self._unflatten(vector)
        for task, graphs in enumerate(self._tasks):
            kl_product = graphs.kl.gauss_newton_product(self._jacobian_product(task, tangent))
            product += _flat(self._transpose_jacobian_product(task, kl_product))
        return product / len(self._tasks) + damping * vector

    def evaluate(self, theta: th.Tensor) -> tuple[float, float]:
        """
        :param theta: candidate parameters (flat)
        :return: the task-averaged surrogate loss and KL to the old post-adaptation policies, adapting from ``theta``
        """
        start = dict(zip(self._names, self._unflatten(theta), strict=True))
        losses, kls = [], []
        for task, samples in enumerate(self.valid_samples):
            params = start
            for step_samples in self.train_samples:
                params = inner_update(self.actor, params, step_samples[task], self.fast_lr, self.action_mask)
            with th.no_grad():
                mean, log_std = actor_forward(self.actor, params, samples.observations)
                old_mean, old_log_std, old_log_prob = self._tasks[task].old
                log_prob = gaussian_log_prob(mean, log_std, samples.actions, self.action_mask)
                losses.append(-(th.exp(log_prob - old_log_prob) * samples.advantages * samples.weights).sum())
                kl = gaussian_kl(mean, log_std, old_mean, old_log_std, self.action_mask)
                kls.append((kl * samples.weights).sum())
        return float(th.stack(losses).mean()), float(th.stack(kls).mean())
