"""Residual policy network of the 7-DOF Kuka experiment (paper App. C, Figure res_net)."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

from torch import Tensor, nn

from .activations import check_dims, check_hidden, get_activation

__all__ = ["ResidualMLP"]


class ResidualMLP(nn.Module):
    """MLP whose first hidden output is added to its last hidden output (paper Figure res_net).

    With ``hidden=(256, 256, 256)`` (default, the paper's network)::

        h1 = σ(L1 x);  h2 = σ(L2 h1);  h3 = σ(L3 h2) + h1;  π(x) = L4 h3

    i.e. a skip connection from the output of hidden layer 1 to the output of hidden layer 3
    (added after the activation). More generally the skip goes from the first to the last hidden
    layer, which must have equal widths.

    Args:
        in_dim: input (observation) size.
        out_dim: output (action) size.

    Keyword Args:
        hidden: hidden widths, at least two, ``hidden[0] == hidden[-1]``.
        activation: name of the hidden activation.

    Examples:
        >>> import torch
        >>> net = ResidualMLP(21, 7)
        >>> net(torch.zeros(4, 21)).shape
        torch.Size([4, 7])
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        *,
        hidden: Sequence[int] = (256, 256, 256),
        activation: str = "tanh",
    ) -> None:
        super().__init__()
        in_dim = check_dims("in_dim", in_dim)
        out_dim = check_dims("out_dim", out_dim)
        sizes = check_hidden(hidden, min_len=2)
        if sizes[0] != sizes[-1]:
            raise ValueError(
                f"ResidualMLP needs hidden[0] == hidden[-1] for the skip connection, got {hidden!r}"
            )
        act = get_activation(activation)
        widths = (in_dim, *sizes)
        self.hidden_layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(widths))
        self.activation = act()
        self.output_layer = nn.Linear(sizes[-1], out_dim)
        self.in_dim, self.out_dim, self.hidden = in_dim, out_dim, sizes

    def forward(self, x: Tensor) -> Tensor:
        """π(x) for a batch ``x[..., in_dim]``."""
        h = self.activation(self.hidden_layers[0](x))
        skip = h
        for layer in self.hidden_layers[1:]:
            h = self.activation(layer(h))
        return self.output_layer(h + skip)
