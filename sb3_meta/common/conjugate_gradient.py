"""Conjugate gradient for TRPO's natural-gradient step (Schulman et al. 2015, appendix C)."""

from __future__ import annotations

from collections.abc import Callable

import torch as th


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
