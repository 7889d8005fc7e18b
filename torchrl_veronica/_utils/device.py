"""A recipe's ``device`` as a ``torch.device``."""

from __future__ import annotations

import torch


def resolve_device(spec: str) -> torch.device:
    """A recipe's ``device``: ``cpu``, ``cuda``, ``cuda:<k>``, or ``auto`` (``cuda`` when torch
    sees a GPU, else ``cpu``).

    Raises:
        ValueError: a CUDA device torch does not see (named, with what torch sees).

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(spec)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"device must be 'auto', 'cpu', 'cuda' or 'cuda:<k>', got {spec!r}"
        ) from None
    if dev.type == "cuda":
        seen = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if seen == 0 or (dev.index or 0) >= seen:
            raise ValueError(
                f"device={spec!r} but torch {torch.__version__} sees "
                + (
                    f"{seen} CUDA GPU(s)"
                    if seen
                    else "no CUDA GPU (torch.cuda.is_available() "
                    "is False: a CPU build, no driver, or CUDA_VISIBLE_DEVICES empty)"
                )
                + "; use device=cpu or device=auto"
            )
    elif dev.type != "cpu":
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:<k>', got {spec!r}")
    return dev
