"""VERONICA-AR: adversarial smoothness with the leader gradient only (paper Sec. 3.1-3.2)."""

from __future__ import annotations

from typing import ClassVar

from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from .._utils import check_choice, check_nonnegative
from ._smoothness_base import SmoothnessRegularizer, check_generator, check_num_steps
from .functional import FOLLOWERS, discrepancy, follower_ascent, sample_initial_delta
from .gaussian import perturbation_terms

__all__ = ["AdversarialSmoothness"]


class AdversarialSmoothness(SmoothnessRegularizer):
    """α · R_adv: r(x, W, δᴷ) at the follower's K-step projected ascent point (VERONICA-AR).

    δ⁰ ~ N(0, σ² I) (projected onto the ε-ball), then K follower steps maximize
    r = ||π(x) − π(x + δ)||² (SGD: δ ← Π_ε[δ + η ∇_δ r], or Adam), and the loss is
    ``α · mean_i r(xᵢ, W, δᵢᴷ)``, r summed over action dims and averaged over samples (the
    paper's (1/N) Σ_{i,t} up to the number of time steps, a factor shared with Q_BC). The policy
    receives only the leader gradient ∂r(x, W, δᴷ)/∂W (eq. gd_w): δᴷ is detached. π(x) is *not*
    detached: both terms of r depend on W, as in the paper. The per-sample ascent uses ∇_δᵢ rᵢ
    (not the 1/N-scaled gradient of the mean), so ``step_size`` does not depend on batch size.

    Args:
        actor_network: TensorDictModule reading ``"observation"`` and writing ``"action"``.

    Keyword Args:
        alpha: weight α >= 0 (paper: 1); ``loss_smooth`` is already multiplied by it.
        epsilon: radius ε >= 0 of the perturbation ball (paper: 5e-3 or 1e-2); 0 gives exactly 0.
        num_steps: K >= 0 follower steps (paper: 1 or 3); 0 is the (projected) Gaussian draw.
        step_size: follower step η >= 0 (paper lr_adv: 5e-3, 1e-4).
        init_std: σ >= 0 of δ⁰ (not given in the paper; default 1e-3).
        follower: ``"sgd"`` (paper) or ``"adam"``.
        generator: torch.Generator for δ⁰; ``None`` uses torch's global RNG.
        observation_scale: optional ``[d_x]`` scale ``s``: δ, ε and σ are then in units of
            ``x / s`` (the input of a policy that standardizes by ``s``); ``None``: raw units.
        action_scale: optional ``[d_u]`` scale ``c``: the output distance
            ``‖π(x) − π(x + δ)‖²`` is measured in units of ``π / c``; ``None``: raw units.
        check_finite: raise on non-finite observations (``ValueError``) or loss
            (``FloatingPointError``).

    Output keys: ``loss_smooth``; detached ``r_adv`` (mean r at δᴷ), ``delta_norm`` (mean ||δᴷ||),
    ``lipschitz`` (mean ||π(x) − π(x+δᴷ)|| / ||δᴷ||, a local-Lipschitz estimate C_x).

    Keys (``set_keys``): ``observation``, ``policy_action`` and ``clean_action``: set the latter
    and put π(x) there (computed by the caller with the same actor, not detached) to share one
    clean actor call with another loss, e.g. a BC loss reading the same entry; the gradients are
    those of the fused :class:`VeronicaLoss`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import BCLoss
        >>> from torchrl_veronica.modules import make_policy
        >>> actor = make_policy("mlp", 9, 3)
        >>> bc, smooth = BCLoss(actor), AdversarialSmoothness(actor, epsilon=5e-3)
        >>> batch = TensorDict(observation=torch.randn(32, 9), action=torch.randn(32, 3),
        ...                    batch_size=[32])
        >>> losses = bc(batch).update(smooth(batch))
        >>> total = sum(v for k, v in losses.items() if k.startswith("loss_"))
        >>> total.backward()
    """

    out_keys: ClassVar[list[str]] = ["loss_smooth", "r_adv", "delta_norm", "lipschitz"]
    _differentiable_follower = False

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        *,
        alpha: float = 1.0,
        epsilon: float = 5e-3,
        num_steps: int = 1,
        step_size: float = 5e-3,
        init_std: float = 1e-3,
        follower: str = "sgd",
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
        self.epsilon = check_nonnegative("epsilon", epsilon)
        self.num_steps = check_num_steps(num_steps)
        self.step_size = check_nonnegative("step_size", step_size)
        self.init_std = check_nonnegative("init_std", init_std)
        self.follower = check_choice("follower", follower, FOLLOWERS)
        self.generator = check_generator(generator)

    def perturbation(self, policy, obs: Tensor, clean_action: Tensor) -> Tensor:
        """δᴷ: sample δ⁰ and run the follower (on the graph only for the Stackelberg variant)."""
        delta0 = sample_initial_delta(obs, self.init_std, self.generator)
        return follower_ascent(
            policy,
            obs,
            delta0,
            clean_action,
            epsilon=self.epsilon,
            num_steps=self.num_steps,
            step_size=self.step_size,
            follower=self.follower,
            differentiable=self._differentiable_follower,
            grad_engine="autograd",
        )

    def terms(self, policy, obs: Tensor, clean_action: Tensor) -> dict[str, Tensor]:
        """Run the follower, return ``loss_smooth`` = α · mean r(x, W, δᴷ) and diagnostics."""
        delta = self.perturbation(policy, obs, clean_action)
        r = discrepancy(policy, obs, delta, clean_action)
        return perturbation_terms(self.alpha, r, delta)
