"""
A GRU whose training is fast on CPU, with ``nn.GRU``'s parameters and arithmetic.

On CPU, PyTorch trains ``nn.GRU`` through autograd on the cell's operations at every step: the backward pass
accumulates the recurrent weight gradient by one small matrix product per step and runs about twenty autograd nodes per
step. ``GRU`` computes the same function as ``nn.GRU`` (PyTorch's gate equations, the reset gate applied to
``W_hn h + b_hn``) with the recurrence in one ``torch.autograd.Function``:

- the input projections of all steps are one matrix product (through ordinary autograd, so their gradients are one
  matrix product each too);
- forward loops over time with one ``h @ W_hh^T`` product and four element-wise operations per step, keeping the gates;
- backward first computes, for all steps at once, the local derivatives that do not depend on the incoming gradient,
  then loops back over time with one element-wise product and one matrix product per step, and finally computes the
  recurrent weight and bias gradients as one matrix product and one sum over all steps.

The backward pass is not itself differentiable (no second-order gradients through the recurrence).

``GRU`` subclasses ``nn.GRU``: it has the same parameters (and state dict), and runs ``nn.GRU``'s own forward where the
fast path does not apply: without autograd (in inference, ``nn.GRU``'s loop in C++ is faster), and for bidirectional
layers, layers without bias, packed or unbatched input, or a device other than the CPU (where ``nn.GRU`` has fused
kernels).
"""

from __future__ import annotations

import torch as th
from torch import nn
from torch.autograd.function import once_differentiable
from torch.nn import functional as F
from torch.nn.utils.rnn import PackedSequence


class _GRURecurrence(th.autograd.Function):
    """
    The recurrence of one GRU layer, given the input projections of every step.

    ``outputs[t] = (1 - z) * n + z * h`` with ``h = outputs[t - 1]`` (``h0`` at ``t = 0``), ``gh = h @ W_hh^T + b_hh``,
    ``(r, z) = sigmoid(gi[t, :, :2H] + gh[:, :2H])`` and ``n = tanh(gi[t, :, 2H:] + r * gh[:, 2H:])``.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx,
        input_gates: th.Tensor,  # (T, N, 3H): x @ W_ih^T + b_ih
        h0: th.Tensor,  # (N, H)
        weight_hh: th.Tensor,  # (3H, H)
        bias_hh: th.Tensor,  # (3H,)
    ) -> th.Tensor:
        n_steps, batch, three_hidden = input_gates.shape
        hidden_size = three_hidden // 3
        # Each step adds h @ W_hh^T in place to [gi_r + b_hr, gi_z + b_hz, b_hn], prepared for all steps at once, which
        # leaves the pre-activations of r and z and the whole of gh_n (kept for backward): one operation fewer per step.
        preactivations = th.empty_like(input_gates)
        gates_rz = slice(0, 2 * hidden_size)
        th.add(input_gates[..., gates_rz], bias_hh[gates_rz], out=preactivations[..., gates_rz])
        preactivations[..., 2 * hidden_size :] = bias_hh[2 * hidden_size :]
        reset_update = input_gates.new_empty(n_steps, batch, 2 * hidden_size)  # (r, z) of every step
        candidates = input_gates.new_empty(n_steps, batch, hidden_size)  # n of every step
        outputs = input_gates.new_empty(n_steps, batch, hidden_size)
        # Views of every step made once: indexing or slicing inside the loop would cost about as much as an operation.
        steps = zip(
            input_gates[..., 2 * hidden_size :].unbind(0),
            preactivations.unbind(0),
            preactivations[..., gates_rz].unbind(0),
            preactivations[..., 2 * hidden_size :].unbind(0),
            reset_update.unbind(0),
            reset_update[..., :hidden_size].unbind(0),
            reset_update[..., hidden_size:].unbind(0),
            candidates.unbind(0),
            outputs.unbind(0),
            strict=True,
        )
        weight_t = weight_hh.t().contiguous()  # a contiguous right operand makes the small products about 30% faster
        hidden = h0
        for gi_n, preactivation, preactivation_rz, hidden_n, rz, reset, update, candidate, output in steps:
            preactivation.addmm_(hidden, weight_t)
            th.sigmoid(preactivation_rz, out=rz)
            th.addcmul(gi_n, reset, hidden_n, out=candidate).tanh_()
            hidden = th.lerp(candidate, hidden, update, out=output)
        ctx.save_for_backward(h0, weight_hh, preactivations, reset_update, candidates, outputs)
        return outputs

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_outputs: th.Tensor):  # type: ignore[override]
        h0, weight_hh, preactivations, reset_update, candidates, outputs = ctx.saved_tensors
        n_steps, batch, hidden_size = outputs.shape
        reset, update = reset_update[..., :hidden_size], reset_update[..., hidden_size:]
        # The derivatives of a step's output by its gh, gate by gate, and by the state it starts from (z, the direct
        # path), as factors of the output's gradient: none depends on that gradient, so they are computed for all
        # steps at once (in place, a memory pass each) and the loop below only multiplies.
        factors = outputs.new_empty(n_steps, batch, 4, hidden_size)
        by_reset, by_update, by_candidate, by_state = factors.unbind(2)  # each (T, N, H)
        by_state.copy_(update)
        d_candidate = th.addcmul(outputs.new_ones(()), candidates, candidates, value=-1.0)  # 1 - n^2
        d_candidate.addcmul_(d_candidate, update, value=-1.0)  # (1 - z)(1 - n^2): d output / d n's pre-activation
        th.mul(d_candidate, reset, out=by_candidate)
        th.mul(by_candidate, preactivations[..., 2 * hidden_size :], out=by_reset)
        by_reset.addcmul_(by_reset, reset, value=-1.0)  # (1 - z)(1 - n^2) r (1 - r) gh_n
        th.sub(outputs[:-1], candidates[1:], out=by_update[1:])
        th.sub(h0, candidates[0], out=by_update[0])
        by_update.mul_(update)
        by_update.addcmul_(by_update, update, value=-1.0)  # (h - n) z (1 - z)
        # [dgh_t, dh_t * z_t] @ [W_hh; I] is the gradient of the state a step starts from: one product per step.
        weight_and_identity = th.cat([weight_hh, th.eye(hidden_size, dtype=weight_hh.dtype, device=weight_hh.device)])
        grad_outputs = grad_outputs.contiguous()
        grad_hidden = th.empty_like(outputs)  # the total gradient of each step's output
        grad_hidden[-1] = grad_outputs[-1]
        products = th.empty_like(factors)  # (dgh_t by gate, dh_t * z_t) of every step
        flat_products = products.view(n_steps, batch, 4 * hidden_size).unbind(0)
        # Step t writes products[t] from grad_hidden[t], then grad_hidden[t - 1] from grad_outputs[t - 1]; as in
        # forward, the views of every step are made once.
        steps = zip(
            grad_hidden.unsqueeze(2).unbind(0)[:0:-1],
            factors.unbind(0)[:0:-1],
            products.unbind(0)[:0:-1],
            flat_products[:0:-1],
            grad_outputs.unbind(0)[-2::-1],
            grad_hidden.unbind(0)[-2::-1],
            strict=True,
        )
        for grad, factor, product, flat_product, grad_output_before, grad_before in steps:
            th.mul(grad, factor, out=product)
            th.addmm(grad_output_before, flat_product, weight_and_identity, out=grad_before)
        th.mul(grad_hidden[0].unsqueeze(1), factors[0], out=products[0])
        grad_hidden_gates = products.view(n_steps * batch, 4 * hidden_size)[:, : 3 * hidden_size]  # a (T N, 3H) view
        grad_input_gates = grad_h0 = grad_weight = grad_bias = None
        if ctx.needs_input_grad[0]:
            # gi enters r and z as gh does, and n without the reset gate.
            grad_input_gates = outputs.new_empty(n_steps, batch, 3 * hidden_size)
            grad_input_gates[..., : 2 * hidden_size] = products[:, :, :2].reshape(n_steps, batch, 2 * hidden_size)
            th.mul(grad_hidden, d_candidate, out=grad_input_gates[..., 2 * hidden_size :])
        if ctx.needs_input_grad[1]:
            grad_h0 = flat_products[0] @ weight_and_identity
        if ctx.needs_input_grad[2]:
            # dW_hh = sum_t dgh_t^T h_{t-1}, with h_{-1} = h0: the first step's part apart, so that no copy is needed.
            grad_weight = th.addmm(
                grad_hidden_gates[:batch].t() @ h0,
                grad_hidden_gates[batch:].t(),
                outputs[:-1].reshape(-1, hidden_size),
            )
        if ctx.needs_input_grad[3]:
            grad_bias = grad_hidden_gates.sum(dim=0)
        return grad_input_gates, grad_h0, grad_weight, grad_bias


class GRU(nn.GRU):
    """
    ``nn.GRU`` (same constructor, parameters, state dict, inputs and outputs) whose training on CPU runs each layer's
    recurrence as one autograd function (see the module docstring): faster to train on CPU at the sizes of RL² and
    VariBAD (``python benchmarks/recurrent.py --cells``). Other cases run ``nn.GRU.forward``.
    """

    def _fast_path_applies(self, input: th.Tensor | PackedSequence) -> bool:
        if isinstance(input, PackedSequence) or input.dim() != 3 or input.device.type != "cpu":
            return False
        # Without a graph to record, nn.GRU's loop in C++ is faster than one in Python.
        records_graph = th.is_grad_enabled() and (input.requires_grad or self.weight_hh_l0.requires_grad)
        return records_graph and not self.bidirectional and self.bias

    def forward(  # type: ignore[override]
        self, input: th.Tensor | PackedSequence, hx: th.Tensor | None = None
    ) -> tuple[th.Tensor | PackedSequence, th.Tensor]:
        """
        :param input: ``(N, T, input_size)`` if ``batch_first`` else ``(T, N, input_size)``
        :param hx: ``(num_layers, N, hidden_size)`` the state before the first step (``None``: zeros)
        :return: the last layer's outputs, shaped as ``input`` with ``hidden_size`` features, and the state after the
            last step ``(num_layers, N, hidden_size)``
        """
        if not self._fast_path_applies(input):
            return super().forward(input, hx)
        assert isinstance(input, th.Tensor)
        features = input.transpose(0, 1) if self.batch_first else input  # (T, N, input_size)
        batch = features.shape[1]
        if hx is None:
            hx = features.new_zeros(self.num_layers, batch, self.hidden_size)
        self.check_forward_args(input, hx, None)  # nn.GRU's checks of shapes and sizes
        finals = []
        for layer in range(self.num_layers):
            if layer > 0 and self.dropout > 0:
                features = F.dropout(features, self.dropout, self.training)
            weight_ih, weight_hh, bias_ih, bias_hh = (
                getattr(self, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
            )
            n_steps = features.shape[0]
            input_gates = th.addmm(bias_ih, features.reshape(n_steps * batch, -1), weight_ih.t())
            features = _GRURecurrence.apply(input_gates.view(n_steps, batch, -1), hx[layer], weight_hh, bias_hh)
            finals.append(features[-1])
        output = features.transpose(0, 1) if self.batch_first else features
        return output, th.stack(finals)
