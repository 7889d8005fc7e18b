"""VERONICA-SAR: Stackelberg adversarial smoothness, differentiating the follower (Sec. 3.3)."""

from __future__ import annotations

from .adversarial import AdversarialSmoothness

__all__ = ["StackelbergSmoothness"]


class StackelbergSmoothness(AdversarialSmoothness):
    """α · (1/N) Σ r(x, W, δᴷ(W)) with the follower unrolled on the graph (VERONICA-SAR).

    Same follower, hyper-parameters, normalisation and outputs as :class:`AdversarialSmoothness`
    (see there), but the K ascent steps δᵏ = Uᵏ(δᵏ⁻¹; W) are built with ``torch.func.grad`` and
    kept on the autograd graph, with δ⁰ held fixed. Backpropagating ``loss_smooth`` therefore
    yields the Stackelberg gradient of eq. (stackelberg_grad):
    α ∂r/∂W (leader) + α ∂r/∂δᴷ · dδᴷ/dW (leader–follower interaction), i.e. the total
    derivative of the regularized objective (eq. salt_leader) at fixed δ⁰. Costs one extra
    double-backward per follower step compared with VERONICA-AR.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> actor = make_policy("mlp", 9, 3)
        >>> sar = StackelbergSmoothness(actor, epsilon=1e-2, num_steps=3, step_size=5e-3)
        >>> out = sar(TensorDict(observation=torch.randn(16, 9), batch_size=[16]))
        >>> out["loss_smooth"].backward()
    """

    _differentiable_follower = True
