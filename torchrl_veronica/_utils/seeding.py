"""Seeds: every global RNG at once, and stable seeds derived from a base seed."""

from __future__ import annotations

import random
import zlib
from typing import Any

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


def derive_seed(seed: int, *parts: Any) -> int:
    """A stable 63-bit seed from ``seed`` and any printable ``parts`` (crc32 based)."""
    text = "/".join(str(p) for p in (seed, *parts))
    return (int(seed) * 1_000_003 + zlib.crc32(text.encode())) % (2**63 - 1)
