"""Behaviour-cloning loss Q_BC (paper Sec. 3.1): squared error to the expert action."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor

from ._smoothness_base import ActorLoss, check_action_scale, scaled_actions

__all__ = ["BehaviorCloningLoss"]


def bc_term(prediction: Tensor, expert: Tensor, expert_key, action_scale=None) -> Tensor:
    """``mean Σ_k ((π_k − u_k) / c_k)²`` (``c = action_scale``, ``None``: 1)."""
    if prediction.shape != expert.shape:
        raise ValueError(
            f"expert action {expert_key!r} has shape {tuple(expert.shape)} but the actor predicts "
            f"{tuple(prediction.shape)}"
        )
    prediction, expert = scaled_actions(action_scale, prediction, expert)
    return (prediction - expert).pow(2).sum(-1).mean()


class BehaviorCloningLoss(ActorLoss):
    """Q_BC = (1/N) Σᵢ ||π(xᵢ|W) − uᵢ||² ("no perturbation"), summed over action dims.

    The mean runs over every sample of the batch (the paper's (1/N) Σ_{i,t} up to the number of
    time steps). The actor is evaluated on a fresh TensorDict, so its ``"action"`` output never
    overwrites or is compared with itself instead of the expert ``"action"``.

    Args:
        actor_network: TensorDictModule reading ``"observation"`` and writing ``"action"``.

    Keyword Args:
        action_scale: ``None`` (raw action units) or per-dimension scales ``c [d_u]``: the
            loss is then ``mean Σ_k ((π_k − u_k) / c_k)²``, i.e. the raw loss with weights
            ``1/c_k²`` (standardized action units when ``c`` is the demonstrations' standard
            deviation, as a normalized policy's output scale).
        check_finite: raise on non-finite observations / expert actions (``ValueError``) or
            loss (``FloatingPointError``).

    Keys (``set_keys``): ``observation``, ``action`` (expert action in the input),
    ``policy_action`` (where the actor writes its prediction).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> loss = BehaviorCloningLoss(make_policy("mlp", 4, 2))
        >>> td = TensorDict(observation=torch.randn(8, 4), action=torch.randn(8, 2), batch_size=[8])
        >>> loss(td)["loss_bc"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``set_keys``).

        Attributes:
            observation: input key of the observation. Defaults to ``"observation"``.
            action: input key of the expert action u. Defaults to ``"action"``.
            policy_action: key at which the actor writes π(x). Defaults to ``"action"``.
            clean_action: optional input key holding π(x) already computed by the caller with
                the same actor, on the autograd graph: then the actor is not evaluated on the
                clean observation. Defaults to ``None`` (always evaluate it).
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        policy_action: NestedKey = "action"
        clean_action: NestedKey | None = None

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys: ClassVar[list[str]] = ["loss_bc"]

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        action_scale=None,
        check_finite: bool = True,
    ) -> None:
        super().__init__(actor_network, check_finite=check_finite)
        self.action_scale = check_action_scale(action_scale)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute ``loss_bc`` for a batch with ``observation`` and expert ``action``."""
        obs = self._observation(tensordict)
        expert = self._get_float(tensordict, self.tensor_keys.action, "action")
        with self.actor_network_params.to_module(self.actor_network):
            prediction = self._clean_action(tensordict, self._policy_fn(tensordict), obs)
        bc = bc_term(prediction, expert, self.tensor_keys.action, self.action_scale)
        return self._finish({"loss_bc": bc})
