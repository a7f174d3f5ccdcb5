"""The embedding layer that VariBAD's encoder and decoders apply to observations, actions and rewards."""

from __future__ import annotations

from torch import nn


def embedding(input_dim: int, embed_dim: int) -> nn.Sequential:
    """:return: a linear layer from ``input_dim`` to ``embed_dim`` features, then a ReLU"""
    return nn.Sequential(nn.Linear(input_dim, embed_dim), nn.ReLU())
