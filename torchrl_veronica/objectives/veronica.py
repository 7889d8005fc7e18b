"""VeronicaLoss: Q_BC + α·R in one module (paper eq. joint_opt / salt_leader)."""

from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from .._utils import check_choice
from ._smoothness_base import ActorLoss, SmoothnessRegularizer, check_action_scale
from .adversarial import AdversarialSmoothness
from .behavior_cloning import bc_term
from .gaussian import GaussianSmoothness
from .jacobian import JacobianSmoothness
from .stackelberg import StackelbergSmoothness

__all__ = ["REGULARIZERS", "VeronicaLoss"]

REGULARIZERS = {
    "none": None,
    "gaussian": GaussianSmoothness,
    "adversarial": AdversarialSmoothness,
    "stackelberg": StackelbergSmoothness,
    "jacobian": JacobianSmoothness,
}

_HYPER = (
    "alpha",
    "epsilon",
    "num_steps",
    "step_size",
    "init_std",
    "follower",
    "generator",
    "observation_scale",
    "action_scale",
)
_ACCEPTS = {
    "gaussian": {"alpha", "init_std", "epsilon", "generator", "observation_scale", "action_scale"},
    "adversarial": set(_HYPER),
    "stackelberg": set(_HYPER),
    "jacobian": {"alpha", "observation_scale", "action_scale"},
    "none": {"action_scale"},
}


class VeronicaLoss(ActorLoss):
    """``loss_bc`` (Q_BC) plus ``loss_smooth`` (α·R) of one regularizer, sharing π(x).

    π(x) is computed once and used both for Q_BC and as the clean term of r, so the total
    ``loss_bc + loss_smooth`` is the objective of eq. (joint_opt) for the policy (AR) or
    Q_SAR of eq. (salt_leader) (``regularizer="stackelberg"``).

    Args:
        actor_network: TensorDictModule reading ``"observation"`` and writing ``"action"``.

    Keyword Args:
        regularizer: ``"none"`` | ``"gaussian"`` | ``"adversarial"`` | ``"stackelberg"`` |
            ``"jacobian"``, or a :class:`SmoothnessRegularizer` instance built on the same actor
            (its hyper-parameters are used; then pass no hyper-parameters here). Default
            ``"stackelberg"`` (VERONICA-SAR, the paper's method).
        alpha, epsilon, num_steps, step_size, init_std, follower, generator, observation_scale:
            forwarded to the
            regularizer named by ``regularizer`` (``None`` keeps its default); passing one it
            does not take raises ``ValueError``.
        action_scale: per-action scales ``c [d_u]`` (``None``: raw units) of both Q_BC
            (``mean Σ_k ((π_k − u_k)/c_k)²``) and the regularizer's output distance; with a
            regularizer instance, set it there (the BC term then uses the instance's).
        check_finite: raise on non-finite inputs (``ValueError``) or losses
            (``FloatingPointError``).

    Output keys: ``loss_bc``, and unless ``regularizer="none"``, ``loss_smooth`` (already
    multiplied by α) plus the regularizer's detached diagnostics.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> loss = VeronicaLoss(make_policy("mlp", 9, 3), regularizer="stackelberg", epsilon=5e-3)
        >>> td = TensorDict(observation=torch.randn(8, 9), action=torch.randn(8, 3), batch_size=[8])
        >>> out = loss(td)
        >>> (out["loss_bc"] + out["loss_smooth"]).backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``set_keys``).

        Attributes:
            observation: input key of the observation x. Defaults to ``"observation"``.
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
    regularizer: SmoothnessRegularizer | None

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        regularizer: str | SmoothnessRegularizer = "stackelberg",
        alpha: float | None = None,
        epsilon: float | None = None,
        num_steps: int | None = None,
        step_size: float | None = None,
        init_std: float | None = None,
        follower: str | None = None,
        generator=None,
        observation_scale=None,
        action_scale=None,
        check_finite: bool = True,
    ) -> None:
        super().__init__(actor_network, check_finite=check_finite)
        given = {
            name: value
            for name, value in dict(
                alpha=alpha,
                epsilon=epsilon,
                num_steps=num_steps,
                step_size=step_size,
                init_std=init_std,
                follower=follower,
                generator=generator,
                observation_scale=observation_scale,
                action_scale=action_scale,
            ).items()
            if value is not None
        }
        if isinstance(regularizer, SmoothnessRegularizer):
            if given:
                raise ValueError(
                    f"regularizer is an instance; set {sorted(given)} on it instead of here"
                )
            if regularizer.actor_network is not actor_network:
                raise ValueError(
                    "regularizer instance must wrap the same actor_network as the VeronicaLoss"
                )
            reg = regularizer
        else:
            if not isinstance(regularizer, str):
                raise ValueError(
                    f"regularizer must be one of {sorted(REGULARIZERS)} or a smoothness "
                    f"regularizer instance, got {regularizer!r}"
                )
            check_choice("regularizer", regularizer, REGULARIZERS)
            extra = set(given) - _ACCEPTS[regularizer]
            if extra:
                raise ValueError(
                    f"regularizer={regularizer!r} does not take {sorted(extra)}; it accepts "
                    f"{sorted(_ACCEPTS[regularizer])}"
                )
            cls = REGULARIZERS[regularizer]
            reg_kwargs = {k: v for k, v in given.items() if k != "action_scale" or cls}
            reg = (
                None if cls is None else cls(actor_network, check_finite=check_finite, **reg_kwargs)
            )
        self.regularizer = reg
        self.action_scale = (
            reg.action_scale if reg is not None else check_action_scale(given.get("action_scale"))
        )
        self.out_keys = ["loss_bc", *(reg.out_keys if reg is not None else [])]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute ``loss_bc`` (+ ``loss_smooth`` and diagnostics) for a demonstration batch."""
        obs = self._observation(tensordict)
        expert = self._get_float(tensordict, self.tensor_keys.action, "action")
        with self.actor_network_params.to_module(self.actor_network):
            policy = self._policy_fn(tensordict)
            clean = self._clean_action(tensordict, policy, obs)
            out = {"loss_bc": bc_term(clean, expert, self.tensor_keys.action, self.action_scale)}
            if self.regularizer is not None:
                out.update(self.regularizer.perturbation_terms(policy, obs, clean))
        return self._finish(out)
