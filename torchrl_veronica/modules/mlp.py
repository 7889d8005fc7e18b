"""Fully connected policy network (paper App. C: 2×8 cart-pole, 2×64 3-DOF Kuka, 3×64 5-DOF)."""

from __future__ import annotations

from collections.abc import Sequence

from torchrl.modules import MLP as _TorchRLMLP

from .activations import check_dims, check_hidden, get_activation

__all__ = ["MLP"]


class MLP(_TorchRLMLP):
    """Multi-layer perceptron ``in_dim -> hidden... -> out_dim`` (TorchRL's MLP, linear output).

    Args:
        in_dim: input (observation) size.
        out_dim: output (action) size.

    Keyword Args:
        hidden: hidden layer widths (may be empty: a single linear map). Default ``(64, 64)``.
        activation: name of the hidden activation (see ``activations.ACTIVATIONS``).

    Examples:
        >>> import torch
        >>> net = MLP(9, 3, hidden=(64, 64))
        >>> net(torch.zeros(5, 9)).shape
        torch.Size([5, 3])
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        *,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
    ) -> None:
        in_dim = check_dims("in_dim", in_dim)
        out_dim = check_dims("out_dim", out_dim)
        sizes = check_hidden(hidden)
        super().__init__(
            in_features=in_dim,
            out_features=out_dim,
            num_cells=list(sizes),
            activation_class=get_activation(activation),
        )
        self.in_dim, self.out_dim, self.hidden = in_dim, out_dim, sizes
