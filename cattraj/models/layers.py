"""Small building blocks shared by the models: ELU dense layers and K parallel linear heads."""

from __future__ import annotations

import math

import torch
from torch import nn


class DenseELU(nn.Sequential):
    """Linear -> ELU -> Dropout: the paper's dense layer (ELU in every dense layer, dropout 0.2)."""

    def __init__(self, in_features: int, out_features: int, dropout: float) -> None:
        super().__init__(nn.Linear(in_features, out_features), nn.ELU(), nn.Dropout(dropout))


class MultiHeadLinear(nn.Module):
    """K independent linear layers applied at once: ``(B, K, in) -> (B, K, out)``.

    Equivalent to K separate ``nn.Linear`` (one per decoder, as the paper draws them), initialised
    the way ``nn.Linear`` is, but one batched matmul instead of K small ones.
    A ``(B, in)`` input is shared by all heads.
    """

    def __init__(self, num_heads: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_heads, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(num_heads, out_features))
        bound = 1.0 / math.sqrt(in_features)
        # nn.Linear's default init: kaiming_uniform(a=sqrt(5)) reduces to U(-1/sqrt(in), 1/sqrt(in)).
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            return torch.einsum("bi,kio->bko", x, self.weight) + self.bias
        return torch.einsum("bki,kio->bko", x, self.weight) + self.bias


class MultiHeadDenseELU(nn.Sequential):
    """:class:`MultiHeadLinear` -> ELU -> Dropout."""

    def __init__(self, num_heads: int, in_features: int, out_features: int, dropout: float) -> None:
        super().__init__(MultiHeadLinear(num_heads, in_features, out_features), nn.ELU(), nn.Dropout(dropout))
