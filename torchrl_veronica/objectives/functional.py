"""Pure ``torch.func`` maths of the smoothness regularizers (paper Sec. 3.1 and 3.3).

Every function takes a *policy function* ``policy(obs[..., d_x]) -> action[..., d_u]`` (any
leading batch shape) and works per sample: the perturbation ``delta`` has the shape of the
observation and every norm, projection and ascent step acts on the last dimension only. Samples
must be independent through the policy (no batch-coupling layers such as batch norm): the
per-sample gradients ``∇_δᵢ rᵢ`` are then obtained in one batched call as the gradient of
``Σᵢ rᵢ`` and the per-sample Jacobians as batched vector-Jacobian products.

Nothing here depends on TorchRL; the LossModules in this package wrap these functions.
``follower_ascent`` can take ``∇_δ r`` either with ``torch.func.grad`` (composes with
``vmap``, used by the ensemble learner) or with ``torch.autograd.grad`` (the same gradient with
less per-call overhead, used by the LossModules; not usable inside ``torch.func`` transforms).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor
from torch.func import grad, vjp, vmap

PolicyFn = Callable[[Tensor], Tensor]

FOLLOWERS = ("sgd", "adam")
GRAD_ENGINES = ("func", "autograd")

__all__ = [
    "FOLLOWERS",
    "GRAD_ENGINES",
    "PolicyFn",
    "discrepancy",
    "follower_ascent",
    "jacobian_frobenius_sq",
    "lipschitz_ratio",
    "project_l2_ball",
    "sample_initial_delta",
]


def project_l2_ball(delta: Tensor, epsilon: float) -> Tensor:
    """Per-sample projection Π_ε onto the ℓ2 ball ``{δ : ||δ|| ≤ ε}`` (last dimension).

    ``Π_ε(δ) = δ · min(1, ε / ||δ||)``. Differentiable everywhere it is smooth, with finite
    gradients at ``δ = 0`` and for ``ε = 0`` (which maps every ``δ`` to exactly zero).

    Examples:
        >>> d = torch.tensor([[3.0, 4.0], [0.1, 0.0]])
        >>> project_l2_ball(d, 1.0)
        tensor([[0.6000, 0.8000],
                [0.1000, 0.0000]])
    """
    norm = torch.linalg.vector_norm(delta, dim=-1, keepdim=True)
    tiny = torch.finfo(delta.dtype).tiny
    # ε / max(||δ||, ε): 1 inside the ball, ε/||δ|| outside; the floor at tiny keeps ε = 0 finite
    # (0/tiny). One clamp: max(max(||δ||, ε), tiny) = max(||δ||, max(ε, tiny)).
    return delta * (float(epsilon) / norm.clamp_min(max(float(epsilon), tiny)))


def sample_initial_delta(
    like: Tensor, init_std: float, generator: torch.Generator | None = None
) -> Tensor:
    """δ⁰ ~ N(0, σ² I) with the shape, dtype and device of ``like`` (Algorithm 1, first line).

    With an explicit ``generator`` the draw is made on the generator's device and moved to
    ``like.device``, so a CPU generator drives CUDA inputs reproducibly.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> sample_initial_delta(torch.zeros(2, 3), 0.1, g).shape
        torch.Size([2, 3])
    """
    if generator is None:
        noise = torch.randn(like.shape, dtype=like.dtype, device=like.device)
    else:
        noise = torch.randn(
            like.shape, dtype=like.dtype, device=generator.device, generator=generator
        )
        noise = noise.to(like.device)
    return noise * init_std


def discrepancy(policy: PolicyFn, obs: Tensor, delta: Tensor, clean_action: Tensor) -> Tensor:
    """Per-sample r(x, W, δ) = ||π(x|W) − π(x + δ|W)||² (paper eq. for r_adv), summed over actions.

    ``clean_action`` is π(x|W), computed once by the caller; it is *not* detached here, so both
    terms depend on W as in the paper.

    Examples:
        >>> pol = lambda o: 2.0 * o
        >>> x = torch.zeros(1, 2)
        >>> discrepancy(pol, x, torch.tensor([[1.0, 0.0]]), pol(x))
        tensor([4.])
    """
    return (clean_action - policy(obs + delta)).pow(2).sum(-1)


def lipschitz_ratio(policy_gap: Tensor, delta: Tensor) -> Tensor:
    """Per-sample local Lipschitz estimate ||π(x) − π(x+δ)|| / ||δ|| (paper, C_x); 0 where δ = 0.

    Examples:
        >>> lipschitz_ratio(torch.tensor([4.0, 0.0]), torch.tensor([[2.0, 0.0], [0.0, 0.0]]))
        tensor([1., 0.])
    """
    dnorm = torch.linalg.vector_norm(delta, dim=-1)
    gap = policy_gap.clamp_min(0).sqrt()
    return torch.where(dnorm > 0, gap / dnorm.clamp_min(torch.finfo(delta.dtype).tiny), 0.0)


def follower_ascent(
    policy: PolicyFn,
    obs: Tensor,
    delta0: Tensor,
    clean_action: Tensor,
    *,
    epsilon: float,
    num_steps: int,
    step_size: float,
    follower: str = "sgd",
    differentiable: bool = False,
    betas: tuple[float, float] = (0.9, 0.999),
    adam_eps: float = 1e-8,
    grad_engine: str = "func",
) -> Tensor:
    """K projected ascent steps of the follower, δᴷ = Uᴷ ∘ … ∘ U¹(δ⁰) (paper eq. salt_leader).

    * ``follower="sgd"``: δᵏ = Π_ε[δᵏ⁻¹ + η ∇_δ r(x, W, δᵏ⁻¹)] (Sec. 3.2, policy update).
    * ``follower="adam"``: the same with the Adam direction m̂ / (√v̂ + ε_adam), moments
      started at zero (Kingma & Ba), then projected.

    ``∇_δ r`` is the per-sample gradient (of rᵢ w.r.t. δᵢ, i.e. of Σᵢ rᵢ), computed with
    ``torch.func.grad`` or ``torch.autograd.grad`` (``grad_engine``). ``δ⁰`` is projected
    first, so every returned δ satisfies ||δ|| ≤ ε.

    Args:
        policy: batched policy function obs -> action.
        obs: observations x ``[..., d_x]``.
        delta0: initial perturbation δ⁰, same shape as ``obs`` (held fixed: never differentiated).
        clean_action: π(x) ``[..., d_u]``.
        epsilon: radius ε of the ℓ2 ball.
        num_steps: K >= 0.
        step_size: η.
        follower: ``"sgd"`` or ``"adam"``.
        differentiable: ``False`` (VERONICA-AR): the ascent runs under ``torch.no_grad`` and
            δᴷ is returned detached, so the policy only gets the leader gradient ∂r/∂W.
            ``True`` (VERONICA-SAR): the unrolled ascent stays on the autograd graph, so a
            backward pass through r(x, W, δᴷ(W)) adds the leader–follower term
            ∂r/∂δᴷ · dδᴷ/dW of eq. (stackelberg_grad).
        betas: Adam moment coefficients.
        adam_eps: Adam denominator constant.
        grad_engine: ``"func"`` (``torch.func.grad``; composes with ``vmap``) or
            ``"autograd"`` (``torch.autograd.grad``, with ``create_graph`` for SAR: the same
            δᴷ and gradients with less per-call overhead; not inside ``torch.func`` transforms).

    Returns:
        δᴷ with the shape of ``obs``.

    Examples:
        >>> pol = lambda o: o.sum(-1, keepdim=True)
        >>> x = torch.zeros(4, 2)
        >>> d = follower_ascent(pol, x, torch.full((4, 2), 0.01), pol(x),
        ...                     epsilon=0.1, num_steps=3, step_size=10.0)
        >>> bool((d.norm(dim=-1) <= 0.1 + 1e-7).all())
        True
    """
    if follower not in FOLLOWERS:
        raise ValueError(f"follower must be one of {list(FOLLOWERS)}, got {follower!r}")
    if grad_engine not in GRAD_ENGINES:
        raise ValueError(f"grad_engine must be one of {list(GRAD_ENGINES)}, got {grad_engine!r}")

    def total_r(d: Tensor, target: Tensor) -> Tensor:
        return discrepancy(policy, obs, d, target).sum()

    if grad_engine == "func":
        grad_r = grad(total_r)
    else:

        def grad_r(d: Tensor, target: Tensor) -> Tensor:
            # ∇_δ Σᵢ rᵢ = J_π(x+δ)ᵀ · 2(π(x+δ) − π(x)): one vector-Jacobian product of the policy
            # w.r.t. δ only (the cotangent written out, so no pow/sum nodes get differentiated
            # twice). δ is a fresh leaf where it is off the graph (δ⁰, every AR step) and stays
            # on it (create_graph) for SAR's later steps.
            with torch.enable_grad():
                if not d.requires_grad:
                    d = d.detach().requires_grad_()
                perturbed = policy(obs + d)
                if not perturbed.requires_grad:  # π does not depend on its input here
                    return torch.zeros_like(d)
                gap = perturbed if differentiable else perturbed.detach()
                cotangent = 2 * (gap - target)
                (g,) = torch.autograd.grad(
                    perturbed,
                    d,
                    grad_outputs=cotangent,
                    create_graph=differentiable,
                    allow_unused=True,
                    materialize_grads=True,
                )
            return g

    def run(delta: Tensor, target: Tensor) -> Tensor:
        delta = project_l2_ball(delta, epsilon)
        m = v = None
        beta1, beta2 = betas
        tiny = torch.finfo(delta.dtype).tiny
        for k in range(1, num_steps + 1):
            g = grad_r(delta, target)
            if follower == "sgd":
                direction = g
            else:
                m = (1 - beta1) * g if m is None else beta1 * m + (1 - beta1) * g
                v = (1 - beta2) * g * g if v is None else beta2 * v + (1 - beta2) * g * g
                m_hat = m / (1 - beta1**k)
                v_hat = v / (1 - beta2**k)
                # clamp_min keeps sqrt's derivative finite where v = 0 (g = 0 on every step so far)
                direction = m_hat / (v_hat.clamp_min(tiny).sqrt() + adam_eps)
            delta = project_l2_ball(delta + step_size * direction, epsilon)
        return delta

    delta0 = delta0.detach()
    if differentiable:
        return run(delta0, clean_action)
    with torch.no_grad():
        return run(delta0, clean_action.detach()).detach()


def jacobian_frobenius_sq(policy: PolicyFn, obs: Tensor) -> Tensor:
    """Per-sample ||∂π/∂x (x)||_F² (the Jacobian regularizer of the paper's remark, Sec. 3.1).

    All per-sample Jacobians come from one ``torch.func.vjp`` of the batched policy, ``vmap``-ed
    over the d_u output basis vectors (rows of J for every sample at once). The result stays on
    the autograd graph, so it can be differentiated w.r.t. the policy parameters.

    Examples:
        >>> A = torch.tensor([[1.0, 2.0], [0.0, 3.0]])
        >>> jacobian_frobenius_sq(lambda o: o @ A.T, torch.zeros(5, 2))
        tensor([14., 14., 14., 14., 14.])
    """
    action, vjp_fn = vjp(policy, obs)
    d_u = action.shape[-1]
    basis = torch.eye(d_u, dtype=action.dtype, device=action.device)
    basis = basis.reshape(d_u, *([1] * (action.dim() - 1)), d_u).expand(d_u, *action.shape)
    (rows,) = vmap(vjp_fn)(basis)  # [d_u, ..., d_x]
    return rows.pow(2).sum(dim=(0, -1))
