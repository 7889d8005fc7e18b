"""Schema of demonstration samples (teacher → learner; docs/architecture.md, layer 6).

A demonstration TensorDict has batch dims ``[N, T]`` (trajectories) or ``[M]`` (per-step samples)
and the keys below; floating entries must be finite. Extra keys are allowed and kept.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .. import keys

__all__ = ["DEMONSTRATION_KEYS", "validate_demonstrations"]

#: required key -> (kind, has a trailing feature dim)
DEMONSTRATION_KEYS: dict[str, tuple[str, bool]] = {
    keys.OBSERVATION: ("float", True),
    keys.ACTION: ("float", True),
    keys.GOAL: ("float", True),
    keys.TRAJECTORY_ID: ("int", False),
    keys.TIME_INDEX: ("int", False),
    keys.COST: ("float", False),
}


def validate_demonstrations(
    td: TensorDictBase,
    *,
    obs_dim: int | None = None,
    action_dim: int | None = None,
    goal_dim: int | None = None,
    dtypes: dict[str, torch.dtype] | None = None,
) -> TensorDictBase:
    """Check ``td`` against the schema and return it flattened to per-step samples ``[M]``.

    Args:
        td: TensorDict ``[N, T]`` or ``[M]``.
        obs_dim, action_dim, goal_dim: expected trailing sizes (unchecked when ``None``).
        dtypes: expected dtype per key (e.g. those already in a buffer).

    Raises:
        KeyError: a required key is missing (the message names it).
        ValueError: wrong batch dims, shape, dtype or non-finite values (naming the key).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"observation": torch.zeros(2, 3, 4), "action": torch.zeros(2, 3, 1),
        ...     "goal": torch.zeros(2, 3, 2), "trajectory_id": torch.zeros(2, 3, dtype=torch.long),
        ...     "time_index": torch.zeros(2, 3, dtype=torch.long),
        ...     "cost": torch.zeros(2, 3)}, [2, 3])
        >>> validate_demonstrations(td).batch_size
        torch.Size([6])
    """
    if not isinstance(td, TensorDictBase):
        raise ValueError(f"demonstrations must be a TensorDict, got {type(td).__name__}")
    if td.batch_dims not in (1, 2):
        raise ValueError(
            f"demonstrations must have batch dims [N, T] or [M], got {tuple(td.batch_size)}"
        )
    present = set(td.keys())
    for key in DEMONSTRATION_KEYS:
        if key not in present:
            raise KeyError(f"demonstrations are missing required key {key!r}")
    expected_dims = {keys.OBSERVATION: obs_dim, keys.ACTION: action_dim, keys.GOAL: goal_dim}
    batch = tuple(td.batch_size)
    for key, (kind, feature) in DEMONSTRATION_KEYS.items():
        value = td.get(key)
        if not isinstance(value, torch.Tensor):
            raise ValueError(
                f"demonstrations[{key!r}] must be a tensor, got {type(value).__name__}"
            )
        shape = tuple(value.shape)
        if feature:
            if len(shape) != len(batch) + 1:
                raise ValueError(
                    f"demonstrations[{key!r}] must have shape {batch} + (dim,), got {shape}"
                )
            want = expected_dims.get(key)
            if want is not None and shape[-1] != want:
                raise ValueError(
                    f"demonstrations[{key!r}] must have last dim {want}, got shape {shape}"
                )
        elif shape != batch:
            raise ValueError(f"demonstrations[{key!r}] must have shape {batch}, got {shape}")
        if kind == "float" and not value.dtype.is_floating_point:
            raise ValueError(f"demonstrations[{key!r}] must be floating point, got {value.dtype}")
        if kind == "int" and (value.dtype.is_floating_point or value.dtype == torch.bool):
            raise ValueError(
                f"demonstrations[{key!r}] must be an integer tensor, got {value.dtype}"
            )
        if dtypes is not None and key in dtypes and value.dtype != dtypes[key]:
            raise ValueError(
                f"demonstrations[{key!r}] has dtype {value.dtype}, the buffer holds {dtypes[key]}"
            )
        if kind == "int" and bool((value < 0).any()):
            raise ValueError(f"demonstrations[{key!r}] must be >= 0")
    for key, value in td.items(include_nested=True, leaves_only=True):
        if isinstance(value, torch.Tensor) and value.dtype.is_floating_point:
            if not bool(torch.isfinite(value).all()):
                bad = int((~torch.isfinite(value)).sum())
                raise ValueError(f"demonstrations[{key!r}] has {bad} non-finite entries (NaN/Inf)")
    return td.reshape(-1) if td.batch_dims == 2 else td
