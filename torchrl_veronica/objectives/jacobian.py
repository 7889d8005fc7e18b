"""Jacobian smoothness regularizer ||∂π/∂x||_F² (the baseline of the paper's remark, Sec. 3.1)."""

from __future__ import annotations

from typing import ClassVar

from torch import Tensor

from ._smoothness_base import SmoothnessRegularizer
from .functional import jacobian_frobenius_sq

__all__ = ["JacobianSmoothness"]


class JacobianSmoothness(SmoothnessRegularizer):
    """α · (1/N) Σᵢ ||∂π/∂x (xᵢ)||_F² (Jacobian / tangent-propagation regularizer).

    Per-sample Jacobians come from one batched ``torch.func.vjp`` vmapped over the action basis,
    and stay on the graph so the loss is differentiated w.r.t. W (a double backward).

    Args:
        actor_network: TensorDictModule reading ``"observation"`` and writing ``"action"``.

    Keyword Args:
        alpha: weight α >= 0; ``loss_smooth`` is already multiplied by it.
        observation_scale, action_scale: optional ``[d_x]`` / ``[d_u]`` scales: the Jacobian
            is that of ``π(s ⊙ y) / c`` w.r.t. ``y`` (standardized units); ``None``: raw.
        check_finite: raise on non-finite observations (``ValueError``) or loss
            (``FloatingPointError``).

    Output keys: ``loss_smooth``; detached ``jacobian_sq`` (mean ||J||_F²) and ``lipschitz``
    (mean ||J||_F, an upper bound of the local Lipschitz constant ||J||₂).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> loss = JacobianSmoothness(make_policy("mlp", 4, 2), alpha=0.1)
        >>> loss(TensorDict(observation=torch.randn(8, 4), batch_size=[8]))["loss_smooth"].shape
        torch.Size([])
    """

    out_keys: ClassVar[list[str]] = ["loss_smooth", "jacobian_sq", "lipschitz"]
    _uses_clean_action: ClassVar[bool] = False

    def terms(self, policy, obs: Tensor, clean_action: Tensor | None) -> dict[str, Tensor]:
        """Return ``loss_smooth`` = α · mean ||J||_F² and diagnostics (``clean_action`` unused)."""
        j2 = jacobian_frobenius_sq(policy, obs)
        jd = j2.detach()
        return {
            "loss_smooth": self.alpha * j2.mean(),
            "jacobian_sq": jd.mean(),
            "lipschitz": jd.sqrt().mean(),
        }
