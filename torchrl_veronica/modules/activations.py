"""Activation functions by name, for the policy networks."""

from __future__ import annotations

import numbers

from torch import nn

__all__ = ["ACTIVATIONS", "get_activation"]

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "softplus": nn.Softplus,
}


def get_activation(name: str) -> type[nn.Module]:
    """Return the activation class called ``name`` (one of :data:`ACTIVATIONS`).

    Examples:
        >>> get_activation("tanh")
        <class 'torch.nn.modules.activation.Tanh'>
    """
    if not isinstance(name, str) or name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


def check_dims(name: str, value) -> int:
    """Raise ``ValueError`` unless ``value`` is a positive integer (any ``Integral``); return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_hidden(hidden, *, min_len: int = 0) -> tuple[int, ...]:
    """Raise ``ValueError`` unless ``hidden`` is a sequence of >= ``min_len`` positive ints."""
    try:
        sizes = tuple(hidden)
    except TypeError:
        raise ValueError(
            f"hidden must be a sequence of positive integers, got {hidden!r}"
        ) from None
    if len(sizes) < min_len:
        raise ValueError(f"hidden must have at least {min_len} layer sizes, got {hidden!r}")
    for h in sizes:
        check_dims("hidden sizes", h)
    return sizes
