"""Fixed affine normalization layers that make a policy self-contained (inputs and outputs).

A policy trained on standardized observations and actions must carry its statistics, or a saved
policy is useless without the data set it was trained on. :class:`Standardize` and
:class:`Destandardize` keep ``loc`` and ``scale`` as buffers (saved in ``state_dict``, moved by
``.to``), so ``make_policy(..., obs_loc=..., obs_scale=..., action_loc=..., action_scale=...)``
gives ``π(o) = a_loc + a_scale ⊙ net((o − o_loc) / o_scale)``.

The smoothness regularizers measure the perturbation ball in the units of the network input when
given ``observation_scale`` (the pipeline passes ``obs_scale``): ε = 5e-3 then means 0.5 % of each
observation entry's spread in the demonstrations, whatever its physical unit (rad, rad/s, m).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["Destandardize", "Standardize", "standardization_stats"]


def _vector(name: str, value, dim: int, *, positive: bool) -> Tensor:
    t = torch.as_tensor(value).detach().clone()
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    if t.dim() == 0:
        t = t.expand(dim).clone()
    if t.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have shape ({dim},), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    if positive and not bool((t > 0).all()):
        raise ValueError(f"{name} must be > 0 elementwise, got {t.tolist()}")
    return t


class Standardize(nn.Module):
    """``z = (x − loc) / scale`` with fixed ``loc``, ``scale`` (buffers, shape ``[dim]``).

    Examples:
        >>> s = Standardize(2, loc=[1.0, 0.0], scale=[2.0, 4.0])
        >>> s(torch.tensor([[3.0, 4.0]]))
        tensor([[1., 1.]])
    """

    def __init__(self, dim: int, *, loc=0.0, scale=1.0) -> None:
        super().__init__()
        self.register_buffer("loc", _vector("loc", loc, dim, positive=False))
        self.register_buffer("scale", _vector("scale", scale, dim, positive=True))

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.loc) / self.scale


class Destandardize(Standardize):
    """``y = loc + scale ⊙ z``: the inverse of :class:`Standardize` (network output → action).

    Examples:
        >>> d = Destandardize(1, loc=[5.0], scale=[10.0])
        >>> d(torch.tensor([[0.5]]))
        tensor([[10.]])
    """

    def forward(self, z: Tensor) -> Tensor:
        return self.loc + self.scale * z


def standardization_stats(values: Tensor, *, min_scale: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Per-column mean and standard deviation of ``values [..., d]`` (scale floored at
    ``min_scale``, so a constant column, e.g. a fixed goal entry, stays finite).

    Examples:
        >>> loc, scale = standardization_stats(torch.tensor([[0.0, 1.0], [2.0, 1.0]]))
        >>> loc.tolist(), scale.tolist()
        ([1.0, 1.0], [1.4142135623730951, 0.001])
    """
    flat = values.detach().reshape(-1, values.shape[-1]).double()
    if flat.shape[0] < 2:
        raise ValueError(f"need at least 2 samples for statistics, got {flat.shape[0]}")
    return flat.mean(0), flat.std(0).clamp_min(min_scale)
