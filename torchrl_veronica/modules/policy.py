"""``make_policy``: the paper's policy networks as TorchRL ``TensorDictModule``s."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from ..keys import ACTION, OBSERVATION
from .activations import check_dims
from .mlp import MLP
from .normalization import Destandardize, Standardize
from .residual_mlp import ResidualMLP
from .squash import TanhSquash

__all__ = ["POLICY_KINDS", "make_policy"]

POLICY_KINDS = {"mlp": MLP, "residual_mlp": ResidualMLP}
_DEFAULT_HIDDEN = {"mlp": (64, 64), "residual_mlp": (256, 256, 256)}


def _bound(name: str, value, out_dim: int) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.get_default_dtype()).detach().clone()
    if t.dim() == 0:
        t = t.expand(out_dim).clone()
    if t.shape != (out_dim,):
        raise ValueError(
            f"{name} must be a scalar or have shape ({out_dim},), got {tuple(t.shape)}"
        )
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite, got {t.tolist()}")
    return t


def make_policy(
    kind: str = "mlp",
    in_dim: int | None = None,
    out_dim: int | None = None,
    *,
    hidden: Sequence[int] | None = None,
    activation: str = "tanh",
    action_low=None,
    action_high=None,
    normalize: bool = False,
    obs_loc=0.0,
    obs_scale=1.0,
    action_loc=0.0,
    action_scale=1.0,
) -> TensorDictModule:
    """Build a deterministic policy ``"observation" -> "action"`` as a ``TensorDictModule``.

    Args:
        kind: ``"mlp"`` (:class:`MLP`) or ``"residual_mlp"`` (:class:`ResidualMLP`).
        in_dim: observation size.
        out_dim: action size.

    Keyword Args:
        hidden: hidden widths; ``None`` gives ``(64, 64)`` for ``"mlp"`` (3-DOF Kuka network)
            and ``(256, 256, 256)`` for ``"residual_mlp"`` (7-DOF Kuka network).
        activation: hidden activation name (``"tanh"``, ``"relu"``, ``"elu"``, ``"gelu"``,
            ``"silu"``, ``"softplus"``).
        action_low, action_high: optional action bounds (scalars or ``[out_dim]``), both or
            neither. Given: the output is squashed smoothly, ``c + h·tanh(z)`` (see
            :class:`TanhSquash`). Omitted: plain linear output (the paper's setting; the
            teacher's controls are then learned unbounded and clipped by the env).
        normalize: wrap the network as ``a_loc + a_scale ⊙ net((o − o_loc) / o_scale)``
            (:class:`Standardize` / :class:`Destandardize`; the statistics are buffers, so a
            saved policy is self-contained). With bounds, the squash acts on the
            destandardized output. ``module[0].scale`` is then the observation scale that
            the smoothness losses take as ``observation_scale``.
        obs_loc, obs_scale, action_loc, action_scale: the statistics (scalars or vectors),
            e.g. from :func:`~torchrl_veronica.modules.standardization_stats` of the
            demonstrations; only used with ``normalize=True``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> pi = make_policy("mlp", 9, 3, action_low=-1.0, action_high=1.0)
        >>> td = pi(TensorDict(observation=torch.randn(5, 9), batch_size=[5]))
        >>> td["action"].shape, bool(td["action"].abs().max() < 1)
        (torch.Size([5, 3]), True)
    """
    if kind not in POLICY_KINDS:
        raise ValueError(f"kind must be one of {sorted(POLICY_KINDS)}, got {kind!r}")
    check_dims("in_dim", in_dim)
    check_dims("out_dim", out_dim)
    if (action_low is None) != (action_high is None):
        raise ValueError("action_low and action_high must be given together (or neither)")
    net: nn.Module = POLICY_KINDS[kind](
        in_dim,
        out_dim,
        hidden=_DEFAULT_HIDDEN[kind] if hidden is None else hidden,
        activation=activation,
    )
    if normalize:
        net = nn.Sequential(
            Standardize(in_dim, loc=obs_loc, scale=obs_scale),
            net,
            Destandardize(out_dim, loc=action_loc, scale=action_scale),
        )
    if action_low is not None:
        low = _bound("action_low", action_low, out_dim)
        high = _bound("action_high", action_high, out_dim)
        if not bool((low < high).all()):
            raise ValueError(
                f"action_low must be < action_high elementwise, got {low.tolist()} and "
                f"{high.tolist()}"
            )
        net = nn.Sequential(net, TanhSquash(low, high))
    return TensorDictModule(net, in_keys=[OBSERVATION], out_keys=[ACTION])
