"""Gaussian smoothness regularizer: r = ||π(x) − π(x + δ)||², δ ~ N(0, σ² I) (paper baseline)."""

from __future__ import annotations

from typing import ClassVar

from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from .._utils import check_nonnegative
from ._smoothness_base import SmoothnessRegularizer, check_generator
from .functional import discrepancy, lipschitz_ratio, project_l2_ball, sample_initial_delta

__all__ = ["GaussianSmoothness"]


class GaussianSmoothness(SmoothnessRegularizer):
    """α · (1/N) Σᵢ ||π(xᵢ) − π(xᵢ + δᵢ)||² with random δᵢ ~ N(0, σ² I) ("Gaussian perturbation").

    The perturbation is a random draw, not an adversary; it is the paper's Gaussian baseline and
    equals :class:`AdversarialSmoothness` with ``num_steps=0`` when both get the same ``epsilon``
    and random stream. π(x) is not detached: both terms carry gradients to W.

    Args:
        actor_network: TensorDictModule reading ``"observation"`` and writing ``"action"``.

    Keyword Args:
        alpha: weight α >= 0; ``loss_smooth`` is already multiplied by it.
        init_std: σ >= 0 of the perturbation.
        epsilon: if given, each δᵢ is projected onto the ℓ2 ball of this radius; ``None``
            (default) leaves the Gaussian draw unbounded.
        generator: torch.Generator for δ; ``None`` uses torch's global RNG.
        observation_scale: optional ``[d_x]`` scale ``s``: δ, ε and σ are then in units of
            ``x / s`` (the input of a policy that standardizes by ``s``); ``None``: raw units.
        action_scale: optional ``[d_u]`` scale ``c``: the output distance
            ``‖π(x) − π(x + δ)‖²`` is measured in units of ``π / c``; ``None``: raw units.
        check_finite: raise on non-finite observations (``ValueError``) or loss
            (``FloatingPointError``).

    Output keys: ``loss_smooth``; detached ``r_adv`` (mean r), ``delta_norm`` (mean ||δ||),
    ``lipschitz`` (mean ||π(x) − π(x+δ)|| / ||δ||).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> actor = make_policy("mlp", 4, 2)
        >>> loss = GaussianSmoothness(actor, alpha=1.0, init_std=0.01)
        >>> out = loss(TensorDict(observation=torch.randn(8, 4), batch_size=[8]))
        >>> sorted(out.keys())
        ['delta_norm', 'lipschitz', 'loss_smooth', 'r_adv']
    """

    out_keys: ClassVar[list[str]] = ["loss_smooth", "r_adv", "delta_norm", "lipschitz"]

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        alpha: float = 1.0,
        init_std: float = 1e-3,
        epsilon: float | None = None,
        generator=None,
        observation_scale=None,
        action_scale=None,
        check_finite: bool = True,
    ) -> None:
        super().__init__(
            actor_network,
            alpha=alpha,
            observation_scale=observation_scale,
            action_scale=action_scale,
            check_finite=check_finite,
        )
        self.init_std = check_nonnegative("init_std", init_std)
        self.epsilon = None if epsilon is None else check_nonnegative("epsilon", epsilon)
        self.generator = check_generator(generator)

    def terms(self, policy, obs: Tensor, clean_action: Tensor) -> dict[str, Tensor]:
        """Sample δ, return ``loss_smooth`` and diagnostics."""
        delta = sample_initial_delta(obs, self.init_std, self.generator)
        if self.epsilon is not None:
            delta = project_l2_ball(delta, self.epsilon)
        r = discrepancy(policy, obs, delta, clean_action)
        return perturbation_terms(self.alpha, r, delta)


def perturbation_terms(alpha: float, r: Tensor, delta: Tensor) -> dict[str, Tensor]:
    """``loss_smooth = α · mean(r)`` plus detached diagnostics (shared by Gaussian/AR/SAR)."""
    rd = r.detach()
    dd = delta.detach()
    return {
        "loss_smooth": alpha * r.mean(),
        "r_adv": rd.mean(),
        "delta_norm": dd.norm(dim=-1).mean(),
        "lipschitz": lipschitz_ratio(rd, dd).mean(),
    }
