"""MAML: functional adaptation, meta-gradients, Hessian-vector products, baseline, action masks, SB3 API, learning."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_meta.adaptation import adapt_ood, expert_baseline
from sb3_meta.common.conjugate_gradient import conjugate_gradient
from sb3_meta.envs import make_meta_env, make_meta_vec_env
from sb3_meta.maml import MAML, LinearFeatureBaseline, MetaObjective, MlpPolicy
from sb3_meta.maml.buffers import EpisodeBatch
from sb3_meta.maml.linearization import AutogradLinearization, MlpLinearization, OutputLoss, linearize
from sb3_meta.maml.losses import KLToCurrentLoss, ReinforceLoss, TaskSamples, inner_update
from sb3_meta.maml.objective import _flat
from sb3_meta.maml.policies import (
    FunctionalActor,
    actor_forward,
    batched_actor_forward,
    gaussian_entropy,
    gaussian_kl,
    gaussian_log_prob,
)
from sb3_meta.maml.returns import discounted_returns, gae_advantages

NAV = "sb3_meta/PointNav-v0"


def small_model(**kwargs) -> MAML:
    env = make_meta_vec_env(NAV, n_envs=4, seed=0)
    return MAML("MlpPolicy", env, meta_batch_size=2, fast_batch_size=2, seed=0, **kwargs)


def tiny_actor(seed: int = 0, activation_fn: type[th.nn.Module] = th.nn.Tanh) -> FunctionalActor:
    """A float64 policy with one hidden layer of 3 units: small enough for finite differences and full Hessians."""
    th.manual_seed(seed)
    box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1, 1, (2,), np.float32)
    policy = ActorCriticPolicy(box, action_space, lambda _: 1e-3, net_arch=[3], activation_fn=activation_fn)
    return FunctionalActor(policy.double())


def random_weights(generator: th.Generator, n_samples: int) -> th.Tensor:
    """Positive sample weights summing to 1, unequal as those of episodes of unequal lengths."""
    weights = th.rand(n_samples, generator=generator, dtype=th.float64) + 0.5
    return weights / weights.sum()


def random_samples(generator: th.Generator, n_tasks: int, n_samples: int = 12) -> list[TaskSamples]:
    return [
        TaskSamples(
            th.randn(n_samples, 2, generator=generator, dtype=th.float64),
            th.randn(n_samples, 2, generator=generator, dtype=th.float64),
            th.randn(n_samples, generator=generator, dtype=th.float64),
            random_weights(generator, n_samples),
        )
        for _ in range(n_tasks)
    ]


def flat_theta(actor: FunctionalActor) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(actor.parameters()).detach()


def test_functional_adaptation_matches_policy_updated_by_hand():
    model = small_model()
    batch = model._collect_episodes(model.env, model.actor, model._stack([model._theta()] * 2), 2)
    samples = model._task_samples(batch)[0]
    leaves = {name: param.detach().requires_grad_() for name, param in model._theta().items()}
    adapted = inner_update(model.actor, leaves, samples, model.fast_lr, None)

    by_hand = copy.deepcopy(model.policy)
    _, log_prob, _ = by_hand.evaluate_actions(samples.observations, samples.actions)
    (-(log_prob * samples.advantages * samples.weights).sum()).backward()
    with th.no_grad():
        for param in by_hand.parameters():
            if param.grad is not None:
                param -= model.fast_lr * param.grad

    mean, log_std = actor_forward(model.actor, adapted, samples.observations)
    distribution = by_hand.get_distribution(samples.observations)
    th.testing.assert_close(mean, distribution.distribution.mean)
    th.testing.assert_close(
        gaussian_log_prob(mean, log_std, samples.actions), distribution.log_prob(samples.actions), rtol=1e-5, atol=1e-5
    )
    # The functional result loaded into a copy acts as the policy updated by hand (up to float32 rounding: the step's
    # gradient is backpropagated by hand, not by autograd).
    loaded = copy.deepcopy(model.policy)
    FunctionalActor(loaded).load_parameters(adapted)
    obs = samples.observations[:16].numpy()
    np.testing.assert_allclose(
        loaded.predict(obs, deterministic=True)[0], by_hand.predict(obs, deterministic=True)[0], rtol=1e-5, atol=1e-7
    )
    assert not np.allclose(
        model.policy.predict(obs, deterministic=True)[0], by_hand.predict(obs, deterministic=True)[0]
    )


@pytest.mark.parametrize("num_inner_steps", [1, 2])
def test_second_order_meta_gradient_matches_finite_differences(num_inner_steps):
    generator = th.Generator().manual_seed(1)
    actor = tiny_actor()
    train = [random_samples(generator, 2) for _ in range(num_inner_steps)]
    valid = random_samples(generator, 2)
    second = MetaObjective(actor, train, valid, fast_lr=0.5, first_order=False, action_mask=None)
    first = MetaObjective(actor, train, valid, fast_lr=0.5, first_order=True, action_mask=None)

    theta, eps = flat_theta(actor), 1e-6
    numeric = th.zeros_like(theta)
    for index in range(theta.numel()):
        step = th.zeros_like(theta)
        step[index] = eps
        numeric[index] = (second.evaluate(theta + step)[0] - second.evaluate(theta - step)[0]) / (2 * eps)
    th.testing.assert_close(second.gradient, numeric, rtol=1e-5, atol=1e-7)
    # The first-order gradient leaves out the inner Hessians: a visibly different vector.
    assert (first.gradient - second.gradient).norm() > 0.05 * second.gradient.norm()


@pytest.mark.parametrize(
    "num_inner_steps, masked, activation_fn",
    [(1, False, th.nn.Tanh), (2, False, th.nn.Tanh), (1, True, th.nn.Tanh), (2, True, th.nn.ELU)],
)
def test_hessian_vector_product_matches_full_hessian(num_inner_steps, masked, activation_fn):
    generator = th.Generator().manual_seed(2)
    actor = tiny_actor(seed=3, activation_fn=activation_fn)  # ELU: products by autograd (AutogradLinearization)
    action_mask = th.tensor([True, False]) if masked else None
    train = [random_samples(generator, 3) for _ in range(num_inner_steps)]
    valid = random_samples(generator, 3)
    objective = MetaObjective(actor, train, valid, fast_lr=0.3, first_order=False, action_mask=action_mask)
    theta = flat_theta(actor)
    names = list(actor.parameter_dict())
    shapes = [param.shape for param in actor.parameters()]
    old = []
    for task, samples in enumerate(valid):
        params = {name: param.detach().requires_grad_() for name, param in actor.parameter_dict().items()}
        for step_samples in train:
            params = inner_update(actor, params, step_samples[task], 0.3, action_mask)
        old.append(tuple(out.detach() for out in actor_forward(actor, params, samples.observations)))

    def mean_kl(vector: th.Tensor) -> th.Tensor:
        chunks = th.split(vector, [int(np.prod(shape)) for shape in shapes])
        start = {name: chunk.view(shape) for name, chunk, shape in zip(names, chunks, shapes, strict=True)}
        kls = []
        for task, samples in enumerate(valid):
            params = start
            for step_samples in train:
                params = inner_update(actor, params, step_samples[task], 0.3, action_mask, create_graph=True)
            mean, log_std = actor_forward(actor, params, samples.observations)
            kls.append((gaussian_kl(mean, log_std, *old[task], action_mask) * samples.weights).sum())
        return th.stack(kls).mean()

    hessian = th.autograd.functional.hessian(mean_kl, theta)
    for _ in range(3):
        vector = th.randn(theta.shape, generator=generator, dtype=th.float64)
        th.testing.assert_close(objective.hessian_vector_product(vector), hessian @ vector, rtol=1e-6, atol=1e-9)
        th.testing.assert_close(objective.hessian_vector_product(vector, damping=0.1), hessian @ vector + 0.1 * vector)
    if masked:
        # The padded action's mean and log_std carry no curvature: their rows of the Hessian are zero.
        offset = sum(int(np.prod(shape)) for shape in shapes[: names.index("log_std")])
        assert float(hessian[offset + 1].abs().max()) == 0.0
        assert float(hessian[offset].abs().max()) > 0.0


def test_conjugate_gradient_solves_and_returns_the_curvature():
    generator = th.Generator().manual_seed(4)
    basis = th.randn(6, 6, generator=generator, dtype=th.float64)
    matrix = basis @ basis.T + 0.5 * th.eye(6, dtype=th.float64)
    b = th.randn(6, generator=generator, dtype=th.float64)
    products = []

    def product(vector: th.Tensor) -> th.Tensor:
        products.append(vector)
        return matrix @ vector

    # In exact arithmetic CG solves an n x n system in n iterations.
    x, curvature = conjugate_gradient(product, b, max_iter=6)
    th.testing.assert_close(x, th.linalg.solve(matrix, b))
    th.testing.assert_close(curvature, x @ matrix @ x)
    assert len(products) == 6
    # Fewer iterations: an approximate solution, and still its exact curvature, one product per iteration.
    products.clear()
    x, curvature = conjugate_gradient(product, b, max_iter=3)
    assert len(products) == 3 and not th.allclose(x, th.linalg.solve(matrix, b))
    th.testing.assert_close(curvature, x @ matrix @ x)
    # It starts from zero: a zero right-hand side is the solution without any product.
    products.clear()
    x, curvature = conjugate_gradient(product, th.zeros(6, dtype=th.float64), max_iter=6)
    assert not products and not x.any() and float(curvature) == 0.0


def _gradient_and_hessian(actor: FunctionalActor, observations: th.Tensor, loss) -> tuple[th.Tensor, th.Tensor]:
    """The gradient and Hessian of ``loss`` of the actor's outputs, in the flat parameters, by autograd."""
    names = list(actor.parameter_dict())
    shapes = [param.shape for param in actor.parameters()]

    def of_flat(vector: th.Tensor) -> th.Tensor:
        chunks = th.split(vector, [int(np.prod(shape)) for shape in shapes])
        params = {name: chunk.view(shape) for name, chunk, shape in zip(names, chunks, shapes, strict=True)}
        return loss(*actor_forward(actor, params, observations))

    theta = flat_theta(actor)
    return th.autograd.functional.jacobian(of_flat, theta), th.autograd.functional.hessian(of_flat, theta)


@pytest.mark.parametrize("action_scale", [1.0, 10.0])
@pytest.mark.parametrize(
    "net_arch, activation_fn, implementation",
    [
        ([3, 4], th.nn.Tanh, MlpLinearization),
        ([3], th.nn.ReLU, MlpLinearization),
        ([], th.nn.Tanh, MlpLinearization),
        ([3, 4], th.nn.Tanh, AutogradLinearization),
        ([3], th.nn.ELU, AutogradLinearization),  # not an activation of the MLP path: linearize falls back
    ],
)
def test_linearization_products_match_autograd_hessian(net_arch, activation_fn, implementation, action_scale):
    th.manual_seed(0)
    box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    policy = MlpPolicy(
        box,
        spaces.Box(-1, 1, (2,), np.float32),
        lambda _: 1e-3,
        net_arch=net_arch,
        activation_fn=activation_fn,
        action_scale=action_scale,
    ).double()
    actor = FunctionalActor(policy)
    assert (actor.mlp_layers is None) == (activation_fn is th.nn.ELU)
    generator = th.Generator().manual_seed(5)
    samples = random_samples(generator, 1, n_samples=9)[0]
    action_mask = th.tensor([True, False])
    params = {name: param.detach() for name, param in actor.parameter_dict().items()}
    shapes = [param.shape for param in actor.parameters()]

    def make(loss, second_order: bool = True):
        if implementation is AutogradLinearization:
            return AutogradLinearization(actor, params, samples.observations, loss, second_order)
        return linearize(actor, params, samples.observations, loss, second_order)

    def split(vector: th.Tensor) -> tuple[th.Tensor, ...]:
        chunks = th.split(vector, [int(np.prod(shape)) for shape in shapes])
        return tuple(chunk.view(shape) for chunk, shape in zip(chunks, shapes, strict=True))

    # The inner loss: full Hessian products (with the network's own curvature).
    inner_loss = ReinforceLoss(samples, action_mask)
    inner = make(inner_loss)
    assert isinstance(inner, implementation)
    gradient, hessian = _gradient_and_hessian(actor, samples.observations, inner_loss)
    th.testing.assert_close(_flat(inner.loss_gradient), gradient)
    th.testing.assert_close(inner.loss, inner_loss(*actor_forward(actor, params, samples.observations)))
    # The KL to the current policy: zero gradient, so its Hessian is the Gauss-Newton product.
    kl = make(KLToCurrentLoss(samples.weights, action_mask))
    _, kl_hessian = _gradient_and_hessian(
        actor, samples.observations, lambda m, s: (gaussian_kl(m, s, *kl.outputs, action_mask) * samples.weights).sum()
    )
    for _ in range(2):
        vector = th.randn(gradient.shape, generator=generator, dtype=th.float64)
        th.testing.assert_close(_flat(inner.hessian_vector_product(split(vector))), hessian @ vector)
        th.testing.assert_close(_flat(kl.gauss_newton_product(split(vector))), kl_hessian @ vector)
    # The vector-Jacobian product: the gradient of <outputs, y>.
    cotangent = tuple(th.randn(output.shape, generator=generator, dtype=th.float64) for output in kl.outputs)
    expected, _ = _gradient_and_hessian(
        actor, samples.observations, lambda m, s: (m * cotangent[0]).sum() + (s * cotangent[1]).sum()
    )
    th.testing.assert_close(_flat(kl.vjp(cotangent)), expected)
    # With tanh the network's curvature counts in the inner Hessian: Gauss-Newton alone would be wrong.
    if activation_fn is th.nn.Tanh and net_arch:
        gauss_newton = _flat(inner.gauss_newton_product(split(vector)))
        assert (gauss_newton - hessian @ vector).norm() > 1e-3 * (hessian @ vector).norm()
    # Without second order there is the gradient, and no Hessian products.
    first_order = make(inner_loss, second_order=False)
    th.testing.assert_close(_flat(first_order.loss_gradient), gradient)
    with pytest.raises(RuntimeError, match="second_order=False"):
        first_order.hessian_vector_product(split(vector))


@pytest.mark.parametrize("masked", [False, True])
def test_closed_form_output_curvatures_match_autograd(masked):
    generator = th.Generator().manual_seed(6)
    samples = random_samples(generator, 1, n_samples=11)[0]
    action_mask = th.tensor([False, True]) if masked else None
    mean = th.randn(11, 2, generator=generator, dtype=th.float64)
    log_std = th.randn(2, generator=generator, dtype=th.float64)
    tangent = (
        th.randn(11, 2, generator=generator, dtype=th.float64),
        th.randn(2, generator=generator, dtype=th.float64),
    )
    for loss in (ReinforceLoss(samples, action_mask), KLToCurrentLoss(samples.weights, action_mask)):
        closed_form = loss.curvature(mean, log_std, second_order=True)
        by_autograd = OutputLoss.curvature(loss, mean, log_std, second_order=True)
        th.testing.assert_close(closed_form.value, by_autograd.value)
        th.testing.assert_close(closed_form.gradient, by_autograd.gradient)
        th.testing.assert_close(closed_form.hessian_product(tangent), by_autograd.hessian_product(tangent))
        assert closed_form.hessian_product(tangent)[0].abs().sum() > 0
        if masked:
            assert not closed_form.hessian_product(tangent)[1][0] and not closed_form.gradient[0][:, 0].any()
        assert loss.curvature(mean, log_std, second_order=False).hessian_product is None


@pytest.mark.parametrize("action_scale", [1.0, 10.0])
@pytest.mark.parametrize("activation_fn", [th.nn.Tanh, th.nn.ReLU, th.nn.ELU])
def test_batched_forward_equals_per_task_forward(activation_fn, action_scale):
    box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    policy = MlpPolicy(
        box, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3, activation_fn=activation_fn, action_scale=action_scale
    )
    actor = FunctionalActor(policy)
    assert (actor.mlp_layers is None) == (activation_fn is th.nn.ELU)  # ELU: the vmap path
    generator = th.Generator().manual_seed(7)
    per_task = [
        {
            name: param.detach() + 0.1 * th.randn(param.shape, generator=generator)
            for name, param in actor.named_parameters()
        }
        for _ in range(3)
    ]
    obs = th.randn(3, 5, 2, generator=generator)
    mean, log_std = batched_actor_forward(actor, MAML._stack(per_task), obs)
    for task, params in enumerate(per_task):
        expected_mean, expected_log_std = actor_forward(actor, params, obs[task])
        th.testing.assert_close(mean[task], expected_mean)
        th.testing.assert_close(log_std[task], expected_log_std)


def test_action_scale_is_the_reference_normalisation():
    # pytorch-maml-rl's normalization_scale 10: the network's Gaussian over [-10, 10], the env's action a / 10. The
    # policy's distribution and the functional actor's outputs are that Gaussian in the env's units.
    box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    policy = MlpPolicy(box, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3, action_scale=10.0)
    plain = MlpPolicy(box, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3)
    plain.load_state_dict(policy.state_dict())
    obs = th.randn(4, 2)
    scaled, unscaled = (model.get_distribution(obs).distribution for model in (policy, plain))
    th.testing.assert_close(scaled.mean, unscaled.mean / 10)
    th.testing.assert_close(scaled.stddev, unscaled.stddev / 10)
    mean, log_std = FunctionalActor(policy)(obs)
    th.testing.assert_close(mean, scaled.mean)
    th.testing.assert_close(log_std.exp().expand_as(mean), scaled.stddev)
    # Log-probabilities differ by the constant log 10 per dimension: the same policy gradient as the reference's.
    actions = th.randn(4, 3)
    th.testing.assert_close(scaled.log_prob(actions).sum(-1), unscaled.log_prob(10 * actions).sum(-1) + 3 * np.log(10))
    assert policy._get_constructor_parameters()["action_scale"] == 10.0
    with pytest.raises(ValueError, match="action_scale must be positive, got 0"):
        MlpPolicy(box, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3, action_scale=0)


def test_linear_baseline_equals_numpy_least_squares():
    generator = th.Generator().manual_seed(0)
    n_tasks, n_steps, n_episodes = 2, 7, 3
    observations = th.randn(n_tasks, n_steps, n_episodes, 2, generator=generator)
    returns = th.randn(n_tasks, n_steps, n_episodes, generator=generator)
    mask = th.ones(n_tasks, n_steps, n_episodes)
    mask[0, 5:, 1] = 0.0  # an episode that ended early
    baseline = LinearFeatureBaseline(reg_coeff=1e-5).fit(observations, returns, mask)
    values = baseline.predict(observations, mask)
    for task in range(n_tasks):
        rows = []
        for step in range(n_steps):
            for episode in range(n_episodes):
                if mask[task, step, episode]:
                    obs = observations[task, step, episode].double().numpy()
                    t = step / 100.0
                    rows.append(
                        (np.concatenate([obs, obs**2, [t, t**2, t**3, 1.0]]), float(returns[task, step, episode]))
                    )
        features = np.array([row[0] for row in rows])
        targets = np.array([row[1] for row in rows])
        # Ridge regression as an ordinary least-squares problem on the system stacked with sqrt(reg) * I.
        ridge = np.sqrt(1e-5) * np.eye(features.shape[1])
        expected, *_ = np.linalg.lstsq(np.vstack([features, ridge]), np.concatenate([targets, np.zeros(len(ridge))]))
        np.testing.assert_allclose(baseline.weights[task].numpy(), expected, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(values[task][mask[task].bool()].numpy(), features @ expected, rtol=1e-6, atol=1e-8)
    assert float(values[0, 5:, 1].abs().sum()) == 0.0


def test_returns_and_gae():
    rewards = th.tensor([[[1.0], [2.0], [3.0], [5.0]]])  # (1 task, 4 steps, 1 episode)
    mask = th.tensor([[[1.0], [1.0], [1.0], [0.0]]])
    returns = discounted_returns(rewards, mask, 0.5)
    th.testing.assert_close(returns.flatten(), th.tensor([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3.0, 0.0]))
    values = th.tensor([[[0.5], [1.0], [-1.0], [7.0]]])
    th.testing.assert_close(gae_advantages(rewards, values, mask, 0.5, 1.0), (returns - values) * mask)
    one_step = gae_advantages(rewards, values, mask, 0.5, 0.0)
    th.testing.assert_close(one_step.flatten(), th.tensor([1 + 0.5 * 1.0 - 0.5, 2 + 0.5 * -1.0 - 1.0, 3 + 1.0, 0.0]))


def test_every_episode_counts_equally_whatever_its_length():
    # One task, two episodes: of 4 steps and of 2 (ended early). pytorch-maml-rl averages over each episode's steps,
    # then over the episodes, and normalises the advantages with the same weights.
    model = small_model()
    generator = th.Generator().manual_seed(8)
    mask = th.tensor([[[1.0, 1.0], [1.0, 1.0], [1.0, 0.0], [1.0, 0.0]]])  # (1 task, 4 steps, 2 episodes)
    batch = EpisodeBatch(
        th.randn(1, 4, 2, 2, generator=generator),
        th.randn(1, 4, 2, 2, generator=generator),
        th.randn(1, 4, 2, generator=generator),
        mask,
    )
    samples = model._task_samples(batch)[0]
    # The valid steps in (step, episode) order: episode 0 at steps 0-3, episode 1 at steps 0-1.
    long_episode, short_episode = [0, 2, 4, 5], [1, 3]
    th.testing.assert_close(samples.weights, th.tensor([1 / 8, 1 / 4, 1 / 8, 1 / 4, 1 / 8, 1 / 8]))
    th.testing.assert_close((samples.weights * samples.advantages).sum(), th.tensor(0.0))
    th.testing.assert_close((samples.weights * samples.advantages**2).sum(), th.tensor(1.0))
    mean, log_std = actor_forward(model.actor, model._theta(), samples.observations)
    per_step = -gaussian_log_prob(mean, log_std, samples.actions) * samples.advantages
    expected = (per_step[long_episode].mean() + per_step[short_episode].mean()) / 2
    th.testing.assert_close(ReinforceLoss(samples, None)(mean, log_std), expected)


def test_mlp_policy_is_initialised_as_pytorch_maml_rl():
    model = small_model()
    assert type(model.policy) is MlpPolicy
    layers = [module for module in model.actor.modules() if isinstance(module, th.nn.Linear)]
    assert len(layers) == 3
    for layer in layers:
        fan_out, fan_in = layer.weight.shape
        # Xavier-uniform: uniform on +-sqrt(6 / (fan_in + fan_out)), of variance 2 / (fan_in + fan_out).
        assert float(layer.weight.detach().abs().max()) <= np.sqrt(6 / (fan_in + fan_out))
        assert 0.7 < float(layer.weight.detach().var()) * (fan_in + fan_out) / 2 < 1.3
        assert not layer.bias.any()
    assert not model.policy.log_std.any()


def test_masked_action_dimensions_get_no_gradient():
    generator = th.Generator().manual_seed(0)
    mask = th.tensor([True, False, True])
    mean = th.randn(5, 3, generator=generator, requires_grad=True)
    log_std = th.randn(3, generator=generator, requires_grad=True)
    actions = th.randn(5, 3, generator=generator)
    other_mean, other_log_std = th.randn(5, 3, generator=generator), th.randn(3, generator=generator)
    total = (
        gaussian_log_prob(mean, log_std, actions, mask).sum()
        + gaussian_entropy(log_std, mask)
        + gaussian_kl(mean, log_std, other_mean, other_log_std, mask).sum()
    )
    total.backward()
    assert th.all(mean.grad[:, 1] == 0) and log_std.grad[1] == 0
    assert th.all(mean.grad[:, [0, 2]] != 0) and th.all(log_std.grad[[0, 2]] != 0)
    # Counting only the meaningful dimensions equals the log-density of those dimensions alone.
    th.testing.assert_close(
        gaussian_log_prob(mean, log_std, actions, mask),
        th.distributions.Normal(mean[:, [0, 2]], log_std[[0, 2]].exp()).log_prob(actions[:, [0, 2]]).sum(-1),
    )

    # Through an inner step the padded action's weights stay as they were.
    box = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    actor = FunctionalActor(ActorCriticPolicy(box, spaces.Box(-1, 1, (3,), np.float32), lambda _: 1e-3))
    samples = TaskSamples(
        th.randn(8, 2, generator=generator), th.randn(8, 3, generator=generator), th.randn(8), th.full((8,), 1 / 8)
    )
    theta = {name: param.detach().requires_grad_() for name, param in actor.parameter_dict().items()}
    adapted = inner_update(actor, theta, samples, 0.1, mask)
    for name in ("action_net.weight", "action_net.bias", "log_std"):
        assert th.equal(adapted[name][1], theta[name][1]), name
        assert not th.equal(adapted[name][0], theta[name][0]), name


class CountSteps(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def _on_step(self) -> bool:
        self.calls += 1
        return True


def test_learn_counts_frames_and_continues():
    model = small_model(first_order=True)
    callback = CountSteps()
    model.learn(1600, callback=callback)
    # Two iterations of (pre- and post-adaptation) episodes of 100 steps in 4 envs.
    assert model.num_timesteps == 1600 and callback.calls == 400
    assert model._n_updates == 2
    model.learn(800, reset_num_timesteps=False)
    assert model.num_timesteps == 2400


def test_logger_records_adaptation_returns(tmp_path):
    from stable_baselines3.common.logger import configure

    model = small_model()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(800)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"rollout/pre_adaptation_return", "rollout/post_adaptation_return", "train/kl", "time/fps"} <= set(header)


def test_adapt_returns_adapted_policy_copy():
    model = small_model()
    test_env = make_meta_vec_env(NAV, n_envs=3, seed=5, task=[0.0, 1.0])
    obs = np.zeros((1, 2), dtype=np.float32)
    before = model.predict(obs, deterministic=True)[0]
    adapted = model.adapt(test_env, n_steps=2)
    assert isinstance(adapted, ActorCriticPolicy) and adapted is not model.policy
    assert not np.allclose(adapted.predict(obs, deterministic=True)[0], before)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], before)
    further = model.adapt(test_env, n_steps=1, policy=adapted)
    assert not np.allclose(further.predict(obs, deterministic=True)[0], adapted.predict(obs, deterministic=True)[0])
    np.testing.assert_array_equal(model.adapt(test_env, n_steps=0).predict(obs, deterministic=True)[0], before)


class EndsAfter(gym.Wrapper):
    """Terminates every episode after ``length`` steps: episodes of unequal lengths, as AntDir's falls give."""

    def __init__(self, env: gym.Env, length: int) -> None:
        super().__init__(env)
        self.length, self.steps = length, 0

    def reset(self, **kwargs):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, reward, terminated or self.steps >= self.length, truncated, info


def early_ending_env(lengths: list[int], task: list[float] | None = None) -> DummyVecEnv:
    """PointNav envs (100 steps) whose episodes end after ``lengths[i]`` steps in env ``i``."""
    env_kwargs = {} if task is None else {"task": task}
    factories = [lambda length=length: EndsAfter(make_meta_env(NAV, **env_kwargs), length) for length in lengths]
    env = DummyVecEnv(factories)
    env.seed(0)
    return env


def test_only_live_steps_count_as_frames():
    # Two tasks of two envs; per collection, 100 + 30 + 100 + 60 live steps, not 4 envs x 100 vectorised steps.
    model = MAML("MlpPolicy", early_ending_env([100, 30, 100, 60]), meta_batch_size=2, fast_batch_size=2, seed=0)
    callback = CountSteps()
    model.learn(1, callback=callback)
    assert model.num_timesteps == 2 * 290 and callback.calls == 2 * 100
    # Gradient adaptation counts the same way: an inner step of two episodes of 100 and 40 steps is 140 frames.
    result = adapt_ood(
        small_model(), early_ending_env([100, 40], task=[0.0, 1.0]), "gradient", 420, eval_freq=1, n_eval_trials=2
    )
    assert result.curve.frames == (0, 140, 280, 420)


@pytest.mark.parametrize("n_envs", [1, 8])
@pytest.mark.parametrize("run", [adapt_ood, expert_baseline])
def test_gradient_adaptation_steps_on_fast_batch_size_episodes(run, n_envs):
    # Each inner step of test-time adaptation (and of the expert trained from scratch) is fast_batch_size = 2
    # episodes of 100 steps, as in meta-training, whatever the size of the env given.
    env = make_meta_vec_env(NAV, n_envs=n_envs, seed=3, task=[0.0, 1.0])
    kwargs = {"mode": "gradient"} if run is adapt_ood else {}
    result = run(small_model(), env, total_timesteps=1000, eval_freq=1, n_eval_trials=2, seed=0, **kwargs)
    assert result.curve.frames == (0, 200, 400, 600, 800, 1000)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match=r"2 \* 2 = 4 envs, got 3"):
        MAML("MlpPolicy", make_meta_vec_env(NAV, n_envs=3), meta_batch_size=2, fast_batch_size=2)
    with pytest.raises(ValueError, match=r"fast_lr must be positive, got -0\.1"):
        MAML("MlpPolicy", make_meta_vec_env(NAV, n_envs=4), meta_batch_size=2, fast_batch_size=2, fast_lr=-0.1)
    with pytest.raises(ValueError, match="num_inner_steps must be a positive integer, got 0"):
        MAML("MlpPolicy", make_meta_vec_env(NAV, n_envs=4), meta_batch_size=2, fast_batch_size=2, num_inner_steps=0)
    model = small_model()
    with pytest.raises(ValueError, match="pinned to one test task"):
        model.adapt(make_meta_vec_env(NAV, n_envs=2, seed=0), n_steps=1)


def test_env_id_builds_the_vectorised_env():
    model = MAML("MlpPolicy", NAV, meta_batch_size=2, fast_batch_size=3, seed=0)
    assert model.env.num_envs == 6
    # Unequal task and episode counts: each task's standard deviation broadcasts over its own episodes.
    model.learn(1)
    assert model.num_timesteps == 2 * 6 * 100


def test_mujoco_padded_env_runs():
    env = make_meta_vec_env("sb3_meta/HalfCheetahVel-v0", n_envs=2, seed=0, pad_to="sb3_meta/AntDir-v1")
    model = MAML("MlpPolicy", env, meta_batch_size=1, fast_batch_size=2, seed=0, first_order=True)
    assert model._action_mask(env).sum() == 6
    model.learn(1)
    assert model.num_timesteps == 2 * 2 * 200


def evaluate_on_goals(model: MAML, goals: list[list[float]], adapt: bool) -> float:
    returns = []
    for index, goal in enumerate(goals):
        env = make_meta_vec_env(NAV, n_envs=model.fast_batch_size, seed=100 + index, task=goal)
        policy = model.adapt(env, n_steps=1) if adapt else model.policy
        mean_return, _ = evaluate_policy(policy, env, n_eval_episodes=model.fast_batch_size, deterministic=False)
        returns.append(mean_return)
    return float(np.mean(returns))


# 6e5 frames of meta-training, minutes on 2 cores: slow.
@pytest.mark.slow
def test_maml_learns_pointnav():
    th.manual_seed(0)
    goals = [[np.cos(angle), np.sin(angle)] for angle in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    model = MAML("MlpPolicy", make_meta_vec_env(NAV, n_envs=100, seed=0), seed=0)
    untrained = evaluate_on_goals(model, goals, adapt=False)
    model.learn(30 * 20_000)
    pre = evaluate_on_goals(model, goals, adapt=False)
    post = evaluate_on_goals(model, goals, adapt=True)
    assert post > pre > untrained, (untrained, pre, post)


def test_learn_gives_the_env_back_drawing_from_its_split():
    model = small_model()
    model.learn(1)
    assert all(task is None for task in model.env.get_attr("fixed_task"))
    # So that it evaluates and adapts as it came: in context on the split it was made for.
    assert model.adapt_ood(model.env, "in_context", 100, n_eval_trials=2).split == "all"
