"""MAML-TRPO (Finn et al. 2017) on an SB3 ``ActorCriticPolicy``, with the defaults of pytorch-maml-rl (DESIGN.md 4)."""

from __future__ import annotations

import copy
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.common.meta_algorithm import MetaAlgorithmMixin
from sb3_meta.envs import describe_meta_vec_env, get_action_mask, make_meta_vec_env, pinned_task
from sb3_meta.maml.baseline import LinearFeatureBaseline
from sb3_meta.maml.linearization import ActorLinearization, OutputCurvature, OutputLoss, linearize
from sb3_meta.maml.policies import (
    FunctionalActor,
    MlpPolicy,
    Params,
    actor_forward,
    batched_actor_forward,
    gaussian_kl,
    gaussian_log_prob,
)

SelfMAML = TypeVar("SelfMAML", bound="MAML")


class EpisodeBatch(NamedTuple):
    """One episode from every env, grouped by task; steps after an episode's end are masked out."""

    observations: th.Tensor  # (n_tasks, n_steps, n_episodes, obs_dim)
    actions: th.Tensor  # (n_tasks, n_steps, n_episodes, action_dim), as sampled (before clipping)
    rewards: th.Tensor  # (n_tasks, n_steps, n_episodes)
    mask: th.Tensor  # (n_tasks, n_steps, n_episodes), 1.0 on the steps of the episode

    def mean_return(self) -> float:
        """:return: the undiscounted episode return, averaged over all episodes"""
        return float((self.rewards * self.mask).sum(1).mean())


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


def discounted_returns(rewards: th.Tensor, mask: th.Tensor, gamma: float) -> th.Tensor:
    """
    :param rewards: ``(n_tasks, n_steps, n_episodes)``
    :param mask: same shape, 1 on the steps of an episode
    :param gamma: discount factor
    :return: reward-to-go ``sum_k gamma^k r_{t+k}`` within each episode, same shape
    """
    returns = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    for step in reversed(range(rewards.shape[1])):
        running = (rewards[:, step] + gamma * running) * mask[:, step]
        returns[:, step] = running
    return returns


def gae_advantages(
    rewards: th.Tensor, values: th.Tensor, mask: th.Tensor, gamma: float, gae_lambda: float
) -> th.Tensor:
    """
    Generalised advantage estimation; an episode end is a terminal (the value after it is 0), as in pytorch-maml-rl.

    :param rewards: ``(n_tasks, n_steps, n_episodes)``
    :param values: baseline values, same shape
    :param mask: same shape, 1 on the steps of an episode
    :param gamma: discount factor
    :param gae_lambda: GAE lambda (1.0: return minus baseline)
    :return: advantages, same shape, 0 on masked-out steps
    """
    advantages = th.zeros_like(rewards)
    running = th.zeros_like(rewards[:, 0])
    next_values = th.zeros_like(rewards[:, 0])
    for step in reversed(range(rewards.shape[1])):
        delta = rewards[:, step] + gamma * next_values - values[:, step]
        running = (delta + gamma * gae_lambda * running) * mask[:, step]
        advantages[:, step] = running
        next_values = values[:, step] * mask[:, step]
    return advantages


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


def _flat(tensors: Sequence[th.Tensor]) -> th.Tensor:
    return th.cat([tensor.reshape(-1) for tensor in tensors])


def conjugate_gradient(
    matrix_vector_product: Callable[[th.Tensor], th.Tensor],
    b: th.Tensor,
    max_iter: int,
    residual_tol: float = 1e-10,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Conjugate gradient for ``A x = b`` from ``x = 0`` (as pytorch-maml-rl and Schulman et al. 2015): one product with
    ``A`` per iteration. sb3-contrib's solver starts from noise instead, which costs one product more and draws from
    torch's global random generator.

    :param matrix_vector_product: ``v -> A v``, ``A`` symmetric positive definite
    :param b: the right-hand side (flat)
    :param max_iter: iterations, hence products with ``A``
    :param residual_tol: stop once the squared norm of the residual falls below this (also before the first product:
        ``b = 0`` gives ``x = 0``)
    :return: ``x`` and ``x^T A x``. The latter is ``x^T (b - r)`` with the residual ``r = b - A x`` that the iterations
        update, so that TRPO's step size needs no further product with ``A``.
    """
    x = th.zeros_like(b)
    residual = b.clone()
    direction = b.clone()
    residual_norm = residual @ residual
    for _ in range(max_iter):
        if residual_norm < residual_tol:
            break
        product = matrix_vector_product(direction)
        step = residual_norm / (direction @ product)
        x += step * direction
        residual -= step * product
        new_residual_norm = residual @ residual
        direction = residual + (new_residual_norm / residual_norm) * direction
        residual_norm = new_residual_norm
    return x, x @ (b - residual)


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


class MAML(MetaAlgorithmMixin, BaseAlgorithm):
    """
    Model-Agnostic Meta-Learning with a TRPO outer loop (Finn et al. 2017), on an SB3 ``ActorCriticPolicy``.

    Each iteration draws ``meta_batch_size`` tasks from the env's split and pins ``fast_batch_size`` envs to each; all
    envs collect one episode together, in one vectorised step at a time. Per task, ``num_inner_steps`` REINFORCE steps
    (linear feature baseline refit per task, GAE, normalised advantages) adapt the parameters through
    ``torch.func.functional_call`` on the policy's own layers; TRPO then updates the initial parameters on the
    post-adaptation episodes. Only the actor is meta-learned: the policy's value head is not used (the linear baseline
    takes its place) and keeps its initial weights. ``num_timesteps`` counts the steps of the episodes collected, in
    every env; test-time adaptation repeats the inner step, on ``fast_batch_size`` episodes each (``adapt``).

    Defaults: meta_batch_size, fast_batch_size and fast_lr as in the MAML paper; the rest as pytorch-maml-rl.

    :param policy: the policy model (``"MlpPolicy"``: ``sb3_meta.maml.MlpPolicy``, net_arch 64,64, tanh, initialised as
        pytorch-maml-rl's), or another ``ActorCriticPolicy`` with Gaussian actions
    :param env: a vectorised meta-env of ``meta_batch_size * fast_batch_size`` envs (``make_meta_vec_env``), or a
        meta-env id, for which that env is made (seeded with ``seed``)
    :param fast_lr: inner-loop step size
    :param meta_batch_size: tasks per meta-iteration
    :param fast_batch_size: episodes per task and per inner step (and for the post-adaptation batch)
    :param num_inner_steps: inner gradient steps per task, each on freshly collected episodes
    :param first_order: first-order MAML (no second derivatives through the inner steps)
    :param gamma: discount factor
    :param gae_lambda: GAE lambda of the advantages (1.0: return minus baseline)
    :param normalize_advantage: normalise the advantages of each task's batch
    :param baseline_reg_coeff: ridge coefficient of the linear feature baseline
    :param target_kl: TRPO's trust region: the largest mean KL between old and new post-adaptation policies
    :param cg_max_steps: conjugate-gradient iterations, one KL Hessian-vector product each (the step size needs no more)
    :param cg_damping: damping added to the Hessian in the conjugate gradient
    :param line_search_shrinking_factor: step-size factor between line-search trials
    :param line_search_max_iter: line-search trials
    :param stats_window_size: window of SB3's episode statistics
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: keyword arguments of the policy
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: seed of the task draws, the policy and the env
    :param device: the torch device (CPU by default: these networks are small)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[ActorCriticPolicy]]] = {"MlpPolicy": MlpPolicy}
    #: the TRPO problem of a meta-iteration: surrogate, meta-gradient and KL Hessian-vector products
    meta_objective_class: ClassVar[type[MetaObjective]] = MetaObjective
    policy: ActorCriticPolicy

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str | None,
        fast_lr: float = 0.1,
        meta_batch_size: int = 10,
        fast_batch_size: int = 10,
        num_inner_steps: int = 1,
        first_order: bool = False,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
        normalize_advantage: bool = True,
        baseline_reg_coeff: float = 1e-5,
        target_kl: float = 0.01,
        cg_max_steps: int = 10,
        cg_damping: float = 1e-5,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 15,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ) -> None:
        for name, value in (
            ("meta_batch_size", meta_batch_size),
            ("fast_batch_size", fast_batch_size),
            ("num_inner_steps", num_inner_steps),
            ("cg_max_steps", cg_max_steps),
            ("line_search_max_iter", line_search_max_iter),
        ):
            if not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name, value in (("fast_lr", fast_lr), ("target_kl", target_kl)):
            if not value > 0:
                raise ValueError(f"{name} must be positive, got {value!r}")
        if not 0 < line_search_shrinking_factor < 1:
            raise ValueError(f"line_search_shrinking_factor must lie in (0, 1), got {line_search_shrinking_factor!r}")
        if isinstance(env, str):
            env = make_meta_vec_env(env, n_envs=meta_batch_size * fast_batch_size, seed=seed)
        super().__init__(
            policy,
            env,
            learning_rate=fast_lr,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            support_multi_env=True,
            supported_action_spaces=(spaces.Box,),
        )
        self.fast_lr = fast_lr
        self.meta_batch_size = meta_batch_size
        self.fast_batch_size = fast_batch_size
        self.num_inner_steps = num_inner_steps
        self.first_order = first_order
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.normalize_advantage = normalize_advantage
        self.baseline_reg_coeff = baseline_reg_coeff
        self.target_kl = target_kl
        self.cg_max_steps = cg_max_steps
        self.cg_damping = cg_damping
        self.line_search_shrinking_factor = line_search_shrinking_factor
        self.line_search_max_iter = line_search_max_iter
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self.actor = FunctionalActor(self.policy)
        self._task_rng = np.random.default_rng(self.seed)
        if self.env is not None:
            self._check_training_env(self.env)

    def _check_training_env(self, env: VecEnv) -> None:
        expected = self.meta_batch_size * self.fast_batch_size
        if env.num_envs != expected:
            raise ValueError(
                f"MAML needs meta_batch_size * fast_batch_size = {self.meta_batch_size} * {self.fast_batch_size} = "
                f"{expected} envs, got {env.num_envs}: make it with make_meta_vec_env(env_id, n_envs={expected})"
            )
        try:
            env.get_attr("task_space", indices=[0])
        except AttributeError:
            raise ValueError(f"MAML needs a vectorised meta-env (make_meta_vec_env), got {env!r}") from None

    def _excluded_save_params(self) -> list[str]:
        # The functional actor shares the policy's layers; it is rebuilt with the policy.
        return [*super()._excluded_save_params(), "actor"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        # The policy's own optimizer is never stepped (TRPO sets the parameters), so it is not saved.
        return ["policy"], []

    def _action_mask(self, env: VecEnv) -> th.Tensor | None:
        mask = get_action_mask(env)
        return None if mask is None else th.as_tensor(mask, device=self.device)

    def _collect_episodes(
        self,
        env: VecEnv,
        actor: FunctionalActor,
        params: Params,
        n_tasks: int,
        callback: BaseCallback | None = None,
    ) -> EpisodeBatch | None:
        """
        Run one episode in every env, env ``i`` acting with the parameters of task ``i // (num_envs // n_tasks)``.

        :param env: the envs, pinned to their tasks
        :param actor: the functional view of the policy that acts
        :param params: actor parameters with a leading task dimension ``n_tasks``
        :param n_tasks: number of tasks (groups of consecutive envs)
        :param callback: called after every vectorised step, whose live steps (those of episodes not yet ended) then
            count in ``num_timesteps`` (``None``: neither)
        :return: the episodes, or ``None`` if the callback stopped training
        """
        n_envs = env.num_envs
        n_episodes = n_envs // n_tasks
        low, high = self.action_space.low, self.action_space.high
        observations, actions, rewards, masks = [], [], [], []
        running = np.ones(n_envs, dtype=bool)
        obs = env.reset()
        while running.any():
            with th.no_grad():
                obs_tensor = th.as_tensor(obs, dtype=th.float32, device=self.device)
                # mean (n_tasks, n_episodes, action_dim), log_std (n_tasks, action_dim)
                mean, log_std = batched_actor_forward(actor, params, obs_tensor.view(n_tasks, n_episodes, -1))
                action = (mean + th.exp(log_std).unsqueeze(1) * th.randn_like(mean)).view(n_envs, -1)
            clipped = np.clip(action.cpu().numpy(), low, high)
            obs_next, reward, dones, infos = env.step(clipped)
            observations.append(obs_tensor)
            actions.append(action)
            rewards.append(th.as_tensor(reward, dtype=th.float32))
            masks.append(th.as_tensor(running, dtype=th.float32))
            n_live = int(running.sum())
            running &= ~dones
            obs = obs_next
            if callback is not None:
                # Frames are the episodes' own steps: an env whose episode has ended (an AntDir fall) steps on with
                # the others, its steps discarded, and they do not count against the budget (pytorch-maml-rl's
                # sampler stops stepping it).
                self.num_timesteps += n_live
                callback.update_locals(locals())
                if not callback.on_step():
                    return None

        def by_task(steps: list[th.Tensor]) -> th.Tensor:
            # (n_steps, n_envs, ...) -> (n_tasks, n_steps, n_episodes, ...)
            stacked = th.stack(steps).to(self.device)
            return stacked.view(len(steps), n_tasks, n_episodes, *stacked.shape[2:]).transpose(0, 1)

        return EpisodeBatch(by_task(observations), by_task(actions), by_task(rewards), by_task(masks))

    def _task_samples(self, batch: EpisodeBatch) -> list[TaskSamples]:
        """
        Advantages of every task's episodes (baseline refit per task), flattened to the valid steps, with the weights
        that make each episode count equally (``TaskSamples``).
        """
        returns = discounted_returns(batch.rewards, batch.mask, self.gamma)
        baseline = LinearFeatureBaseline(self.baseline_reg_coeff).fit(batch.observations, returns, batch.mask)
        values = baseline.predict(batch.observations, batch.mask).to(batch.rewards.dtype)
        advantages = gae_advantages(batch.rewards, values, batch.mask, self.gamma, self.gae_lambda)
        # Every episode has at least its first step, so no length is zero.
        lengths = batch.mask.sum(1, keepdim=True)  # (n_tasks, 1, n_episodes)
        weights = batch.mask / (lengths * batch.mask.shape[2])
        samples = []
        for task in range(batch.mask.shape[0]):
            valid = batch.mask[task].bool()
            task_advantages, task_weights = advantages[task][valid], weights[task][valid]
            if self.normalize_advantage:
                # pytorch-maml-rl's weighted_normalize: the weighted mean and the weighted (biased) deviation.
                centred = task_advantages - (task_weights * task_advantages).sum()
                task_advantages = centred / ((task_weights * centred * centred).sum().sqrt() + 1e-8)
            samples.append(
                TaskSamples(batch.observations[task][valid], batch.actions[task][valid], task_advantages, task_weights)
            )
        return samples

    def _theta(self) -> Params:
        return {name: param.detach() for name, param in self.actor.parameter_dict().items()}

    def _sample_tasks(self, env: VecEnv) -> None:
        task_space = env.get_attr("task_space", indices=[0])[0]
        for task in range(self.meta_batch_size):
            indices = list(range(task * self.fast_batch_size, (task + 1) * self.fast_batch_size))
            env.env_method("fix_task", task_space.sample(self._task_rng), indices=indices)

    def _adapt_all(
        self,
        actor: FunctionalActor,
        per_task_params: list[Params],
        samples: list[TaskSamples],
        action_mask: th.Tensor | None,
    ) -> list[Params]:
        """One inner step for every task, without a graph (for acting and test-time adaptation)."""
        adapted = []
        for params, task_samples in zip(per_task_params, samples, strict=True):
            step = inner_update(actor, params, task_samples, self.fast_lr, action_mask)
            adapted.append({name: value.detach() for name, value in step.items()})
        return adapted

    @staticmethod
    def _stack(per_task_params: list[Params]) -> Params:
        return {name: th.stack([params[name] for params in per_task_params]) for name in per_task_params[0]}

    def learn(
        self: SelfMAML,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "MAML",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMAML:
        """
        Meta-train until ``total_timesteps`` env steps (pre- and post-adaptation episodes alike) have been collected.

        :param total_timesteps: env steps to collect: the steps of the episodes, in every env
        :param callback: called after every vectorised env step
        :param log_interval: log every this many meta-iterations
        :param tb_log_name: the name of the run for tensorboard
        :param reset_num_timesteps: whether to reset ``num_timesteps`` (``False``: continue counting)
        :param progress_bar: display a progress bar (tqdm and rich)
        :return: the trained model
        """
        assert self.env is not None, "MAML.learn() needs an env: pass one to MAML() or set_env()"
        self._check_training_env(self.env)
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        action_mask = self._action_mask(self.env)
        iteration = 0
        while self.num_timesteps < total_timesteps:
            self._sample_tasks(self.env)
            callback.on_rollout_start()
            per_task_params = [self._theta()] * self.meta_batch_size
            train_samples, pre_return = [], 0.0
            for step in range(self.num_inner_steps + 1):
                batch = self._collect_episodes(
                    self.env, self.actor, self._stack(per_task_params), self.meta_batch_size, callback
                )
                if batch is None:
                    callback.on_training_end()
                    return self
                samples = self._task_samples(batch)
                if step == 0:
                    pre_return = batch.mean_return()
                if step == self.num_inner_steps:
                    valid_samples, post_return = samples, batch.mean_return()
                else:
                    train_samples.append(samples)
                    per_task_params = self._adapt_all(self.actor, per_task_params, samples, action_mask)
            callback.on_rollout_end()
            iteration += 1
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            self.logger.record("rollout/pre_adaptation_return", pre_return)
            self.logger.record("rollout/post_adaptation_return", post_return)
            self.train(train_samples, valid_samples, action_mask)
            if log_interval is not None and iteration % log_interval == 0:
                self._dump_logs(iteration)
        callback.on_training_end()
        return self

    def train(
        self,
        train_samples: Sequence[Sequence[TaskSamples]],
        valid_samples: Sequence[TaskSamples],
        action_mask: th.Tensor | None = None,
    ) -> None:
        """
        One TRPO step of the initial parameters on the post-adaptation surrogate: conjugate gradient with the KL's
        Hessian-vector products through the adaptation, then a backtracking line search (Schulman et al. 2015).
        """
        objective = self.meta_objective_class(
            self.actor, train_samples, valid_samples, self.fast_lr, self.first_order, action_mask
        )
        step_direction, curvature = self._step_direction(objective)
        # Scale the step so that the quadratic model of the KL reaches the trust region's boundary.
        full_step = step_direction * th.sqrt(self.target_kl / (0.5 * curvature).clamp_min(1e-12))
        parameters = list(self.actor.parameters())
        theta = th.nn.utils.parameters_to_vector(parameters).detach()
        step_size, accepted, kl, loss, trials = 1.0, False, 0.0, objective.loss, 0
        while trials < self.line_search_max_iter and not accepted:
            trials += 1
            candidate = theta - step_size * full_step
            loss, kl = objective.evaluate(candidate)
            accepted = loss < objective.loss and kl < self.target_kl
            step_size *= self.line_search_shrinking_factor
        if accepted:
            th.nn.utils.vector_to_parameters(candidate, parameters)
        self._n_updates += 1
        self.logger.record("train/surrogate_loss", objective.loss)
        self.logger.record("train/surrogate_improvement", objective.loss - loss if accepted else 0.0)
        self.logger.record("train/kl", kl if accepted else 0.0)
        self.logger.record("train/line_search_trials", trials)
        self.logger.record("train/line_search_accepted", float(accepted))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def _step_direction(self, objective: MetaObjective) -> tuple[th.Tensor, th.Tensor]:
        """
        :param objective: the TRPO problem of the iteration
        :return: the natural-gradient direction ``(H + cg_damping I)^-1 g`` by ``cg_max_steps`` conjugate-gradient
            iterations, and its curvature ``d^T (H + cg_damping I) d``
        """
        return conjugate_gradient(
            lambda vector: objective.hessian_vector_product(vector, self.cg_damping),
            objective.gradient,
            max_iter=self.cg_max_steps,
        )

    def _dump_logs(self, iteration: int) -> None:
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        self.logger.record("time/iterations", iteration, exclude="tensorboard")
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    def evaluate_return(self, env: VecEnv, n_eval_trials: int, meta_test: bool = True) -> tuple[float, np.ndarray]:
        """
        The evaluation return of adaptation curves and best-model selection (deterministic actions).

        :param env: envs of the tasks to evaluate on (without trials)
        :param n_eval_trials: episodes of the current policy (``meta_test=False``), or tasks to adapt to
            (``meta_test=True``; only the one task when ``env`` is pinned to one)
        :param meta_test: MAML's meta-test procedure: on each task, the ``num_inner_steps`` inner steps of
            meta-training from the current weights (``fast_batch_size`` episodes each), then the adapted policy's
            return on ``fast_batch_size`` episodes of the task; ``False`` evaluates the current policy as it is
        :return: the mean return, and the same as a 1-element array (MAML's episodes have no index in a trial)
        """
        if not meta_test:
            returns, _ = evaluate_policy(
                self.policy, env, n_eval_trials, deterministic=True, return_episode_rewards=True
            )
            value = float(np.mean(returns))
            return value, np.array([value])
        description = describe_meta_vec_env(env)
        pinned = description.pop("task", None)
        task_env = make_meta_vec_env(
            **description, n_envs=self.fast_batch_size, seed=int(self._task_rng.integers(2**31))
        )
        tasks = (
            [pinned]
            if pinned is not None
            else [description["split"].sample(self._task_rng) for _ in range(n_eval_trials)]
        )
        returns = []
        for task in tasks:
            task_env.env_method("fix_task", task)
            adapted = self.adapt(task_env, n_steps=self.num_inner_steps)
            returns += evaluate_policy(
                adapted, task_env, task_env.num_envs, deterministic=True, return_episode_rewards=True
            )[0]
        task_env.close()
        value = float(np.mean(returns))
        return value, np.array([value])

    def _inner_step_env(self, env: VecEnv) -> VecEnv:
        """
        The envs of one test-time inner step: ``env`` itself if it has ``fast_batch_size`` envs, else as many new envs
        of its tasks, so that every step is ``fast_batch_size`` episodes, as in meta-training and in the paper, whatever
        the size of the env given (the zoo's is meta-training's, ``meta_batch_size`` times larger). New envs rather
        than a part of ``env``: a VecEnv steps all its envs at once, so spare envs would simulate episodes for nothing,
        and too few would need several rounds of episodes per step.

        :param env: envs made by ``make_meta_vec_env``, all pinned to the test task
        """
        if env.num_envs == self.fast_batch_size:
            return env
        return make_meta_vec_env(
            **describe_meta_vec_env(env), n_envs=self.fast_batch_size, seed=int(self._task_rng.integers(2**31))
        )

    def prepare_adaptation(self, env: VecEnv, mode: str) -> None:
        """
        Make ``env`` the adaptation env: for ``"cmt"`` a meta-training env (``meta_batch_size * fast_batch_size``
        envs); for ``"gradient"`` envs pinned to the test task, of any number: ``fast_batch_size`` envs of its task
        (``env`` itself if it has as many) collect each inner step's episodes.
        """
        check_for_correct_spaces(env, self.observation_space, self.action_space)
        if mode == "cmt":
            self._check_training_env(env)
        else:
            env = self._inner_step_env(env)
        # Not SB3's set_env, which insists on the training env's size: gradient adaptation uses its own.
        self.env, self.n_envs, self._last_obs = env, env.num_envs, None

    def adaptation_learn(
        self, total_timesteps: int, callback: list[BaseCallback], progress_bar: bool, mode: str
    ) -> None:
        """
        ``"cmt"``: meta-training on the test split. ``"gradient"``: the inner REINFORCE step of meta-training, repeated
        on the test task from the current weights, each step on ``fast_batch_size`` fresh episodes at ``fast_lr``
        (paper section 3.3: MAML adapts by policy gradient; here for the whole budget).
        """
        if mode != "gradient":
            super().adaptation_learn(total_timesteps, callback, progress_bar, mode)
            return
        assert self.env is not None, "prepare_adaptation() sets the adaptation env"
        total_timesteps, callback_list = self._setup_learn(total_timesteps, callback, True, "MAML_GA", progress_bar)
        callback_list.on_training_start(locals(), globals())
        action_mask = self._action_mask(self.env)
        step = 0
        while self.num_timesteps < total_timesteps:
            callback_list.on_rollout_start()
            params = self._theta()
            batch = self._collect_episodes(self.env, self.actor, self._stack([params]), 1, callback_list)
            if batch is None:
                break
            callback_list.on_rollout_end()
            self.actor.load_parameters(self._adapt_all(self.actor, [params], self._task_samples(batch), action_mask)[0])
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            step += 1
            self.logger.record("rollout/adaptation_return", batch.mean_return())
            if step % 10 == 0:
                self._dump_logs(step)
        callback_list.on_training_end()

    def adapt(self, env: VecEnv, n_steps: int = 1, policy: ActorCriticPolicy | None = None) -> ActorCriticPolicy:
        """
        Test-time adaptation: ``n_steps`` inner REINFORCE steps on one test task, each on ``fast_batch_size`` fresh
        episodes, as meta-training's inner step.

        :param env: envs all pinned to the test task (``make_meta_vec_env(env_id, task=..., n_envs=...)``); with other
            than ``fast_batch_size`` envs, that many envs of its task are made for the adaptation and closed after it
        :param n_steps: inner steps (0 returns a copy of the policy)
        :param policy: continue adapting this policy (one returned by an earlier call) instead of the meta-trained one
        :return: a copy of the policy with the adapted weights, ready for ``predict``
        """
        if not isinstance(n_steps, int | np.integer) or n_steps < 0:
            raise ValueError(f"n_steps must be a non-negative integer, got {n_steps!r}")
        if pinned_task(env) is None:
            raise ValueError(
                "adapt() needs every env pinned to one test task (make_meta_vec_env(..., task=...) or "
                f"env.env_method('fix_task', task)); the envs' pinned tasks are {env.get_attr('fixed_task')}"
            )
        adapted = copy.deepcopy(self.policy if policy is None else policy)
        actor = FunctionalActor(adapted)
        action_mask = self._action_mask(env)
        params = {name: param.detach() for name, param in actor.parameter_dict().items()}
        step_env = self._inner_step_env(env) if n_steps > 0 else env
        for _ in range(n_steps):
            batch = self._collect_episodes(step_env, actor, self._stack([params]), 1)
            assert batch is not None
            params = self._adapt_all(actor, [params], self._task_samples(batch), action_mask)[0]
        if step_env is not env:
            step_env.close()
        actor.load_parameters(params)
        adapted.set_training_mode(False)
        return adapted
