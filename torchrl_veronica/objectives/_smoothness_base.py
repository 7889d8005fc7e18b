"""Shared plumbing of the VERONICA LossModules: actor handling, keys, input checks.

Not public: the public classes are re-exported by :mod:`torchrl_veronica.objectives`.

Two rules every loss here follows:

* The actor is evaluated on a *fresh* TensorDict holding only its own in-keys (the observation,
  possibly perturbed, plus any other in-key copied from the input), never on the input
  TensorDict itself. So an actor that writes ``"action"`` cannot overwrite or be confused with
  the expert ``"action"`` of a demonstration batch, and the input is never mutated.
* Losses are scalars: per-sample terms are summed over the action dimension and averaged over
  every leading (batch) dimension.

Sharing π(x) with another loss: every loss here has a ``clean_action`` key (``None`` by
default). Set it (``loss.set_keys(clean_action="clean_action")``) and put π(x) at that key,
computed by the same actor and still on the autograd graph, and the loss uses that tensor instead
of evaluating the actor on the clean observation. Two losses given the same tensor then share
one actor call, and summing their ``loss_*`` entries gives the gradients of the fused
:class:`VeronicaLoss`. Where the key is set but absent from the input, π(x) is computed.
"""

from __future__ import annotations

import abc
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives.common import LossModule

from .._utils import check_finite as _check_finite_tensor
from .._utils import check_nonnegative

__all__ = ["SmoothnessRegularizer"]


def _check_bool(name: str, value) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value


def check_generator(generator) -> torch.Generator | None:
    if generator is not None and not isinstance(generator, torch.Generator):
        raise ValueError(f"generator must be a torch.Generator or None, got {generator!r}")
    return generator


def check_scale(value, name: str = "observation_scale", dim: str = "d_x") -> Tensor | None:
    """``observation_scale`` / ``action_scale``: ``None`` or a positive finite vector
    ``[dim]`` (detached copy)."""
    if value is None:
        return None
    t = torch.as_tensor(value).detach().clone()
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    if t.dim() != 1 or t.numel() == 0:
        raise ValueError(f"{name} must be a vector [{dim}] or None, got shape {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()) or not bool((t > 0).all()):
        raise ValueError(f"{name} must be finite and > 0, got {t.tolist()}")
    return t


def check_action_scale(value) -> Tensor | None:
    """``action_scale``: :func:`check_scale` for a ``[d_u]`` vector."""
    return check_scale(value, "action_scale", "d_u")


def scaled_actions(scale: Tensor | None, *actions: Tensor) -> tuple[Tensor, ...]:
    """``actions / scale`` (each ``[..., d_u]``), checked against the scale's length."""
    if scale is None:
        return actions
    for a in actions:
        if a is not None and a.shape[-1] != scale.shape[-1]:
            raise ValueError(
                f"action_scale has {scale.shape[-1]} entries but the action has {a.shape[-1]}"
            )
    return tuple(None if a is None else a / scale.to(a) for a in actions)


def check_num_steps(value) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"num_steps must be an integer >= 0, got {value!r}")
    return int(value)


def _plain_module(actor, obs_key: NestedKey, out_key: NestedKey):
    """The wrapped ``nn.Module`` of a plain ``TensorDictModule`` obs -> action, else ``None``.

    Such an actor (e.g. ``make_policy``'s, or ``TensorDictModule(nn.Sequential(...))``) computes
    exactly ``module(obs)``; calling the module directly skips building a TensorDict and the
    module's key dispatch on every evaluation (several per step for AR / SAR). Subclasses,
    hooks, keyword or method dispatch and other keys keep the TensorDict path.
    """
    if (
        type(actor) is TensorDictModule
        and actor._kwargs is None
        and actor.method is None
        and list(actor.in_keys) == [obs_key]
        and list(actor.out_keys) == [out_key]
        and not actor._forward_hooks
        and not actor._forward_pre_hooks
    ):
        return actor.module
    return None


class ActorLoss(LossModule):
    """Base of every loss here: stores the actor functionally and evaluates it safely."""

    actor_network: TensorDictModuleBase
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams

    def __init__(self, actor_network: TensorDictModuleBase, *, check_finite: bool = True) -> None:
        if not isinstance(actor_network, TensorDictModuleBase):
            raise ValueError(
                "actor_network must be a tensordict.nn.TensorDictModule (reading "
                f"'observation', writing 'action'), got {type(actor_network).__name__}"
            )
        super().__init__()
        self.check_finite = _check_bool("check_finite", check_finite)
        self.convert_to_functional(actor_network, "actor_network")

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = list(self.actor_network.in_keys)
        for name in self.tensor_keys.__dataclass_fields__:
            key = getattr(self.tensor_keys, name)
            if name not in ("policy_action", "clean_action") and key not in keys:
                keys.append(key)
        return keys

    @in_keys.setter
    def in_keys(self, values) -> None:  # LossModule/TensorDictModuleBase may assign it
        pass

    # --- inputs --------------------------------------------------------------------------
    def _get_float(self, tensordict: TensorDictBase, key: NestedKey, what: str) -> Tensor:
        if not isinstance(tensordict, TensorDictBase):
            raise ValueError(
                f"{type(self).__name__} expects a TensorDict, got {type(tensordict).__name__}"
            )
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__}: the input TensorDict has no {what} key {key!r} "
                f"(keys: {list(tensordict.keys(True, True))}); use set_keys({what}=...) to remap"
            )
        if not isinstance(value, Tensor) or not value.is_floating_point() or value.dim() < 1:
            raise ValueError(
                f"{what} {key!r} must be a floating-point tensor [..., dim], got "
                f"{getattr(value, 'dtype', type(value).__name__)} with shape "
                f"{tuple(getattr(value, 'shape', ()))}"
            )
        if self.check_finite and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise ValueError(
                f"{what} {key!r} has {bad} non-finite entries (NaN or Inf); clean the data or "
                "pass check_finite=False"
            )
        return value

    def _observation(self, tensordict: TensorDictBase) -> Tensor:
        return self._get_float(tensordict, self.tensor_keys.observation, "observation")

    def _clean_action(self, tensordict: TensorDictBase, policy, obs: Tensor) -> Tensor:
        """π(x): the input's ``clean_action`` entry where that key is set and present, else
        ``policy(obs)`` (inside ``to_module``). A given entry must match the batch and, while
        gradients are recorded, be on the autograd graph (a detached π(x) would silently drop
        the ∂π(x)/∂W terms of Q_BC and r)."""
        key = getattr(self.tensor_keys, "clean_action", None)
        if key is None or tensordict.get(key, None) is None:
            return policy(obs)
        value = self._get_float(tensordict, key, "clean_action")
        if value.shape[:-1] != obs.shape[:-1]:
            raise ValueError(
                f"clean_action {key!r} has shape {tuple(value.shape)}, but the observation has "
                f"batch shape {tuple(obs.shape[:-1])}"
            )
        if (
            torch.is_grad_enabled()
            and not value.requires_grad
            and any(p.requires_grad for p in self.actor_network_params.values(True, True))
        ):
            raise ValueError(
                f"clean_action {key!r} does not require grad: it must be π(x) computed by the "
                "actor with gradients recorded (not detached), or the loss's gradient w.r.t. "
                "the policy would miss the ∂π(x)/∂W terms"
            )
        return value

    def _policy_fn(self, tensordict: TensorDictBase) -> Callable[[Tensor], Tensor]:
        """A batched function obs -> π(obs), evaluating the actor on a fresh TensorDict.

        Must be called inside ``self.actor_network_params.to_module(self.actor_network)``.
        In-keys of the actor other than the observation are copied (unperturbed) from the input.
        """
        actor = self.actor_network
        obs_key = self.tensor_keys.observation
        out_key = self.tensor_keys.policy_action
        extras = {}
        for key in actor.in_keys:
            if key == obs_key:
                continue
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(
                    f"{type(self).__name__}: the actor reads {key!r}, which the input "
                    "TensorDict does not have"
                )
            extras[key] = value
        if obs_key not in actor.in_keys:
            raise KeyError(
                f"{type(self).__name__}: the actor does not read the observation key {obs_key!r} "
                f"(actor in_keys: {list(actor.in_keys)}); use set_keys(observation=...)"
            )

        direct = _plain_module(actor, obs_key, out_key)

        def policy(obs: Tensor) -> Tensor:
            if direct is not None:
                action = direct(obs)
                if isinstance(action, Tensor):
                    return action
            td = TensorDict(batch_size=obs.shape[:-1], device=None)
            for key, value in extras.items():
                td.set(key, value)
            td.set(obs_key, obs)
            out = actor(td)
            action = out.get(out_key, None)
            if action is None:
                raise KeyError(
                    f"{type(self).__name__}: the actor did not write the policy_action key "
                    f"{out_key!r} (actor out_keys: {list(actor.out_keys)}); use "
                    "set_keys(policy_action=...)"
                )
            return action

        return policy

    def _finish(self, out: dict[str, Tensor]) -> TensorDict:
        if self.check_finite:
            for key, value in out.items():
                if key.startswith("loss_"):
                    _check_finite_tensor(f"{type(self).__name__} output {key!r}", value)
        return TensorDict(out, batch_size=[])


class SmoothnessRegularizer(ActorLoss):
    """Base of the smoothness regularizers: ``loss_smooth = α · mean_i r_i`` plus diagnostics.

    Subclasses implement :meth:`terms`, which :class:`VeronicaLoss` also calls with its own
    policy function and clean prediction π(x) (so π(x) is computed once for BC and smoothness).
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (``set_keys``).

        Attributes:
            observation: input key of the observation x that is perturbed.
                Defaults to ``"observation"``.
            policy_action: key at which the actor writes its prediction π(x).
                Defaults to ``"action"``.
            clean_action: optional input key holding π(x) already computed by the caller with
                the same actor, on the autograd graph (e.g. shared with a BC loss): then the
                actor is not evaluated on the clean observation. Defaults to ``None`` (always
                evaluate it).
        """

        observation: NestedKey = "observation"
        policy_action: NestedKey = "action"
        clean_action: NestedKey | None = None

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys: ClassVar[list[str]] = ["loss_smooth"]
    _uses_clean_action: ClassVar[bool] = True  # does terms() need π(x)?

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        alpha: float = 1.0,
        observation_scale=None,
        action_scale=None,
        check_finite: bool = True,
    ) -> None:
        super().__init__(actor_network, check_finite=check_finite)
        self.alpha = check_nonnegative("alpha", alpha)
        self.observation_scale = check_scale(observation_scale)
        self.action_scale = check_action_scale(action_scale)

    def perturbation_terms(self, policy, obs: Tensor, clean_action: Tensor | None):
        """:meth:`terms` with δ (and ε, σ) in the units of ``observation_scale`` and the
        output distance in the units of ``action_scale``.

        With a scale ``s``, the regularizer sees ``y = x / s`` and ``π̃(y) = π(s ⊙ y)``, so a
        perturbation ``δ`` of ``y`` is ``s ⊙ δ`` of the observation: for a policy that
        standardizes its input by ``s``, the ε-ball lives in the network's input space. With
        an action scale ``c`` it sees ``π̃(y) / c``: ``‖π(x) − π(x + δ)‖²`` is measured per
        action dimension in units of ``c`` (e.g. the demonstrations' standard deviations, so
        a light wrist joint weighs as much as a heavy shoulder).
        """
        ascale = self.action_scale
        if ascale is not None:
            inner = policy
            (clean_action,) = scaled_actions(ascale, clean_action)

            def policy(o):
                return scaled_actions(ascale, inner(o))[0]

        scale = self.observation_scale
        if scale is None:
            return self.terms(policy, obs, clean_action)
        if scale.shape[-1] != obs.shape[-1]:
            raise ValueError(
                f"observation_scale has {scale.shape[-1]} entries but the observation has "
                f"{obs.shape[-1]}"
            )
        scale = scale.to(obs)
        return self.terms(lambda y: policy(y * scale), obs / scale, clean_action)

    @abc.abstractmethod
    def terms(self, policy, obs: Tensor, clean_action: Tensor | None) -> dict[str, Tensor]:
        """``loss_smooth`` (already multiplied by α, on the graph) and detached diagnostics."""

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Compute ``loss_smooth`` and diagnostics for a batch with an ``observation`` entry."""
        obs = self._observation(tensordict)
        with self.actor_network_params.to_module(self.actor_network):
            policy = self._policy_fn(tensordict)
            clean = self._clean_action(tensordict, policy, obs) if self._uses_clean_action else None
            out = self.perturbation_terms(policy, obs, clean)
        return self._finish(out)
