"""Small helpers shared by every layer: seeding, finite checks, argument validation."""

from __future__ import annotations

import os
import random
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, numpy and torch's global RNGs; return a fresh CPU generator seeded the same.

    Examples:
        >>> g = seed_everything(0)
        >>> isinstance(g, torch.Generator)
        True
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - seeds legacy global RNG users too
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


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


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Write a file atomically: ``write(tmp_path)`` then ``os.replace`` onto ``path``.

    A crash mid-write leaves the previous copy of ``path`` intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def atomic_torch_save(obj, path: str | os.PathLike) -> Path:
    """``torch.save`` through :func:`atomic_write`."""
    return atomic_write(path, lambda p: torch.save(obj, p))
