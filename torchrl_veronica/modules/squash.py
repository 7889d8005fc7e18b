"""Smooth squashing of a raw network output into action bounds."""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["TanhSquash"]


class TanhSquash(nn.Module):
    """u = c + h · tanh(z) with c = (high + low)/2, h = (high − low)/2: maps ℝ onto (low, high).

    Smooth (so it keeps the smoothness regularizers meaningful, unlike clipping), Lipschitz
    with constant h. Expert actions exactly at a bound are reachable only in the limit.

    Examples:
        >>> sq = TanhSquash(torch.tensor([-2.0]), torch.tensor([2.0]))
        >>> sq(torch.zeros(1, 1))
        tensor([[0.]])
    """

    def __init__(self, low: Tensor, high: Tensor) -> None:
        super().__init__()
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)

    def forward(self, z: Tensor) -> Tensor:
        """Squash ``z[..., d_u]`` into the bounds."""
        return self.center + self.half_range * torch.tanh(z)
