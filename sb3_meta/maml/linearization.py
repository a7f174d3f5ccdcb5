"""
The actor's outputs around fixed parameters with the Jacobian and Hessian products of MAML's meta-gradient and of
TRPO's KL, in closed form for MLP actors.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from functools import cached_property
from typing import NamedTuple

import torch as th
from torch import nn

from sb3_meta.maml.policies import FunctionalActor, MlpLayers, Params, actor_forward, scale_outputs

Outputs = tuple[th.Tensor, th.Tensor]  # mean (batch, action_dim), log_std (action_dim,)


class OutputCurvature(NamedTuple):
    """A loss at fixed outputs: its value, its gradient ``c`` in the outputs and products with its Hessian there."""

    value: th.Tensor
    gradient: tuple[th.Tensor, th.Tensor]
    hessian_product: Callable[[Sequence[th.Tensor]], tuple[th.Tensor, ...]] | None  # None: first order only


class OutputLoss(ABC):
    """A scalar loss of the actor's outputs: the Gaussian's mean ``(batch, action_dim)``, log_std ``(action_dim,)``."""

    @abstractmethod
    def __call__(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        """:return: the loss (a differentiable scalar)"""

    def curvature(self, mean: th.Tensor, log_std: th.Tensor, second_order: bool) -> OutputCurvature:
        """
        The loss's derivatives at these outputs, by autograd on the loss alone (tiny next to the network: losses with
        a closed form override this, as it is called for every product).

        :param mean: the mean at which to take them
        :param log_std: the log_std at which to take them
        :param second_order: whether Hessian products will be asked for
        """
        inputs = (mean.detach().requires_grad_(), log_std.detach().requires_grad_())
        with th.enable_grad():
            value = self(*inputs)
            gradient = th.autograd.grad(value, inputs, create_graph=second_order, materialize_grads=True)

        def hessian_product(tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
            with th.enable_grad():
                return th.autograd.grad(gradient, inputs, tangent, retain_graph=True, materialize_grads=True)

        detached = (gradient[0].detach(), gradient[1].detach())
        return OutputCurvature(value.detach(), detached, hessian_product if second_order else None)


def _matmul(a: th.Tensor, b: th.Tensor, accumulate: th.Tensor | None = None) -> th.Tensor:
    """
    ``a @ b``, or ``accumulate += a @ b`` in place. A product of many rows and a few columns (an action-sized layer) is
    computed as ``(b^T a^T)^T``: BLAS (MKL) fills a few rows faster than a few columns (``benchmarks/speed/maml.py``).
    """
    if b.shape[1] < 8 <= a.shape[0]:
        product = (b.T @ a.T).T
        return product if accumulate is None else accumulate.add_(product)
    return a @ b if accumulate is None else accumulate.addmm_(a, b)


class ActorLinearization(ABC):
    """
    The actor's outputs on ``observations`` around ``params``, and a scalar loss of them.

    Tangents and gradients are tuples of tensors in the order of ``params``.

    :param actor: the functional view of the policy
    :param params: the parameters to linearise around, named as ``actor.parameter_dict()``
    :param observations: the batch ``(batch, obs_dim)``
    :param loss: a scalar function of the outputs ``(mean, log_std)``
    :param second_order: whether ``hessian_vector_product`` and ``gauss_newton_product`` will be called
    """

    def __init__(
        self, actor: FunctionalActor, params: Params, observations: th.Tensor, loss: OutputLoss, second_order: bool
    ) -> None:
        self.names = list(params)
        self.second_order = second_order
        #: the outputs (mean, log_std), detached
        self.outputs = self._forward(actor, params, observations)
        self._loss = loss.curvature(*self.outputs, second_order)
        #: the loss at ``params``
        self.loss = self._loss.value

    @cached_property
    def loss_gradient(self) -> tuple[th.Tensor, ...]:
        """The loss gradient in the parameters, ``G^T c``, computed when first asked (a zero ``c`` needs none)."""
        return self._loss_gradient(self._loss.gradient)

    @abstractmethod
    def _forward(self, actor: FunctionalActor, params: Params, observations: th.Tensor) -> Outputs:
        """:return: the outputs, keeping what the products need"""

    @abstractmethod
    def _loss_gradient(self, output_gradient: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        """:return: ``G^T c`` for the loss gradient ``c`` in the outputs, keeping what ``R`` needs"""

    @abstractmethod
    def vjp(self, cotangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        """:return: ``G^T y`` for an output cotangent ``y = (mean-shaped, log_std-shaped)``"""

    @abstractmethod
    def _products(self, tangent: Sequence[th.Tensor], curvature: bool) -> tuple[th.Tensor, ...]:
        """:return: ``G^T H_out G v``, plus ``R v`` if ``curvature``"""

    def gauss_newton_product(self, tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        """:return: ``G^T H_out G v``: the loss's Hessian product wherever its output gradient is zero"""
        self._check_second_order()
        return self._products(tangent, curvature=False)

    def hessian_vector_product(self, tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        """:return: ``(G^T H_out G + R) v``, the product with the Hessian of the loss in the parameters"""
        self._check_second_order()
        return self._products(tangent, curvature=True)

    def _check_second_order(self) -> None:
        if not self.second_order:
            raise RuntimeError("This linearization was made with second_order=False: it has no Hessian products")

    def _output_hessian_product(self, output_tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        assert self._loss.hessian_product is not None
        return self._loss.hessian_product(output_tangent)


class AutogradLinearization(ActorLinearization):
    """Any actor: products by autograd, on the forward graph and on the graph of ``w -> G^T w`` taken at ``w = c``."""

    def _forward(self, actor: FunctionalActor, params: Params, observations: th.Tensor) -> Outputs:
        self._leaves = tuple(param.detach().requires_grad_() for param in params.values())
        with th.enable_grad():
            self._graph_outputs = actor_forward(actor, dict(zip(self.names, self._leaves, strict=True)), observations)
        return self._graph_outputs[0].detach(), self._graph_outputs[1].detach()

    def _loss_gradient(self, output_gradient: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        # G^T w is linear in w: its derivative in w along v is G v; in the parameters it is R v when w = c.
        self._cotangents = tuple(gradient.clone().requires_grad_(self.second_order) for gradient in output_gradient)
        with th.enable_grad():
            self._transposed = th.autograd.grad(
                self._graph_outputs,
                self._leaves,
                self._cotangents,
                retain_graph=True,
                create_graph=self.second_order,
                materialize_grads=True,
            )
        return tuple(gradient.detach() for gradient in self._transposed)

    def vjp(self, cotangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        with th.enable_grad():
            return th.autograd.grad(
                self._graph_outputs, self._leaves, cotangent, retain_graph=True, materialize_grads=True
            )

    def _products(self, tangent: Sequence[th.Tensor], curvature: bool) -> tuple[th.Tensor, ...]:
        self.loss_gradient  # noqa: B018  (builds the graph of G^T w)
        inputs = (*self._leaves, *self._cotangents) if curvature else self._cotangents
        with th.enable_grad():
            derivatives = th.autograd.grad(self._transposed, inputs, tangent, retain_graph=True, materialize_grads=True)
        gauss_newton = self.vjp(self._output_hessian_product(derivatives[-2:]))
        if not curvature:
            return gauss_newton
        return tuple(r + g for r, g in zip(derivatives[:-2], gauss_newton, strict=True))


class MlpLinearization(ActorLinearization):
    """
    The usual MLP actor (its ``mlp_layers`` are not ``None``), by hand: one forward pass keeps every layer's input and
    the activations' derivatives; a product is a tangent forward pass and a (tangent) backward pass of a few matrix
    products each, with no graph.
    """

    def __init__(
        self,
        actor: FunctionalActor,
        params: Params,
        observations: th.Tensor,
        loss: OutputLoss,
        second_order: bool,
        layers: MlpLayers,
    ) -> None:
        self._layers = layers
        super().__init__(actor, params, observations, loss, second_order)

    def _forward(self, actor: FunctionalActor, params: Params, observations: th.Tensor) -> Outputs:
        self._params = params
        # The mean is the last layer's output divided by the action scale: cotangents and tangents of the mean are
        # scaled by its inverse on their way through that division; log_std's shift by log(scale) changes no product.
        self._inverse_scale = 1.0 / actor.action_scale
        self._log_std_index = self.names.index("log_std")
        self._index = {name: index for index, name in enumerate(self.names)}
        # Per layer: its input, and the activation's derivative at its output (None: no activation).
        self._inputs: list[th.Tensor] = []
        self._slopes: list[th.Tensor | None] = []
        self._activated: list[th.Tensor | None] = []  # tanh outputs, for the second derivative
        hidden = observations
        with th.no_grad():
            for weight, bias, activation in self._layers:
                self._inputs.append(hidden)
                hidden = th.addmm(params[bias], hidden, params[weight].T)
                if activation is nn.Tanh:
                    hidden = th.tanh(hidden)
                    self._slopes.append(1.0 - hidden * hidden)
                    self._activated.append(hidden)
                elif activation is nn.ReLU:
                    slope = (hidden > 0).to(hidden.dtype)
                    hidden = hidden * slope
                    self._slopes.append(slope)
                    self._activated.append(None)
                else:
                    self._slopes.append(None)
                    self._activated.append(None)
        return scale_outputs(hidden, params["log_std"].detach(), actor.action_scale)

    def _backward(
        self,
        cotangent: th.Tensor,
        tangents: tuple[Sequence[th.Tensor], list[tuple[th.Tensor, th.Tensor]]] | None = None,
    ) -> tuple[list[th.Tensor], list[th.Tensor]]:
        """
        Backpropagate a mean cotangent; with ``tangents`` (a parameter tangent and the forward tangents it gives), the
        tangent of the backward pass of ``c`` is added: the ``R v`` terms.

        :return: gradients of the layers' weights and biases, and the cotangent at each layer's pre-activation
        """
        grads: list[th.Tensor] = [th.empty(0)] * len(self.names)
        deltas: list[th.Tensor] = [th.empty(0)] * len(self._layers)
        delta = cotangent if self._inverse_scale == 1.0 else cotangent * self._inverse_scale
        for layer in reversed(range(len(self._layers))):
            weight, bias, _ = self._layers[layer]
            deltas[layer] = delta
            weight_grad = _matmul(delta.T, self._inputs[layer])
            if tangents is not None and layer > 0:
                # Tangent of c's backward pass: its weight gradient saw the tangent of the layer's input.
                _matmul(self._primal_deltas[layer].T, tangents[1][layer - 1][1], accumulate=weight_grad)
            grads[self._index[weight]], grads[self._index[bias]] = weight_grad, delta.sum(0)
            if layer == 0:
                break
            hidden_grad = _matmul(delta, self._params[weight])
            if tangents is not None:
                _matmul(self._primal_deltas[layer], tangents[0][self._index[weight]], accumulate=hidden_grad)
            slope = self._slopes[layer - 1]
            delta = hidden_grad if slope is None else hidden_grad * slope
            if tangents is not None:
                curvature = self._tanh_curvature[layer - 1]
                if curvature is not None:
                    delta.addcmul_(curvature, tangents[1][layer - 1][0])
        return grads, deltas

    @cached_property
    def _tanh_curvature(self) -> list[th.Tensor | None]:
        # c's backward gradient at a tanh output times tanh'' = -2 y (1 - y^2): -2 y times the pre-activation cotangent.
        return [
            None if activated is None else th.mul(activated, self._primal_deltas[layer]).mul_(-2.0)
            for layer, activated in enumerate(self._activated)
        ]

    def _loss_gradient(self, output_gradient: tuple[th.Tensor, ...]) -> tuple[th.Tensor, ...]:
        # Keeps the cotangents at the pre-activations in the backward pass of c: the R v terms need them.
        grads, self._primal_deltas = self._backward(output_gradient[0])
        grads[self._log_std_index] = output_gradient[1]
        return tuple(grads)

    def vjp(self, cotangent: Sequence[th.Tensor]) -> tuple[th.Tensor, ...]:
        grads, _ = self._backward(cotangent[0])
        grads[self._log_std_index] = cotangent[1]
        return tuple(grads)

    def _forward_tangent(self, tangent: Sequence[th.Tensor]) -> tuple[th.Tensor, list[tuple[th.Tensor, th.Tensor]]]:
        """:return: the mean's tangent ``G v`` and, per layer, the tangents of its pre-activation and output"""
        per_layer = []
        output = None
        for layer, (weight, bias, _) in enumerate(self._layers):
            pre_activation = _matmul(self._inputs[layer], tangent[self._index[weight]].T).add_(
                tangent[self._index[bias]]
            )
            if output is not None:
                _matmul(output, self._params[weight].T, accumulate=pre_activation)
            slope = self._slopes[layer]
            output = pre_activation if slope is None else pre_activation * slope
            per_layer.append((pre_activation, output))
        assert output is not None
        return (output if self._inverse_scale == 1.0 else output * self._inverse_scale), per_layer

    def _products(self, tangent: Sequence[th.Tensor], curvature: bool) -> tuple[th.Tensor, ...]:
        mean_tangent, per_layer = self._forward_tangent(tangent)
        output_product = self._output_hessian_product((mean_tangent, tangent[self._log_std_index]))
        if curvature:
            self.loss_gradient  # noqa: B018  (the backward pass of c)
            grads, _ = self._backward(output_product[0], (tangent, per_layer))
        else:
            grads, _ = self._backward(output_product[0])
        # log_std is an output itself: no curvature of its own.
        grads[self._log_std_index] = output_product[1]
        return tuple(grads)


def linearize(
    actor: FunctionalActor, params: Params, observations: th.Tensor, loss: OutputLoss, second_order: bool = True
) -> ActorLinearization:
    """
    :param actor: the functional view of the policy
    :param params: the parameters to linearise around, named as ``actor.parameter_dict()``
    :param observations: the batch ``(batch, obs_dim)``
    :param loss: a scalar function of the outputs ``(mean, log_std)``
    :param second_order: whether Hessian products will be asked for
    :return: the MLP implementation for the usual MLP actor, autograd's otherwise
    """
    layers = actor.mlp_layers
    if layers is None:
        return AutogradLinearization(actor, params, observations, loss, second_order)
    return MlpLinearization(actor, params, observations, loss, second_order, layers)
