"""Argument checks that name the offending argument: finite, non-negative, positive, a choice."""

from __future__ import annotations

import numpy as np
import torch


def check_finite(name: str, value: torch.Tensor) -> torch.Tensor:
    """Raise ``FloatingPointError`` naming ``name`` if ``value`` has NaN or Inf entries."""
    if not bool(torch.isfinite(value).all()):
        bad = (~torch.isfinite(value)).sum().item()
        raise FloatingPointError(
            f"{name} has {bad} non-finite entries (NaN or Inf) out of {value.numel()}"
        )
    return value


def check_nonnegative(name: str, value: float) -> float:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number ``>= 0``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def check_positive(name: str, value: float) -> float:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number ``> 0``."""
    v = check_nonnegative(name, value)
    if v == 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def check_choice(name: str, value, choices) -> object:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)!r}, got {value!r}")
    return value
