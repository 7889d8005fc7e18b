"""Train S seeds of one variant as one vmapped ensemble (one batched policy update for S runs).

:class:`EnsembleLearner` is :class:`~torchrl_veronica.training.PolicyLearner` for S policies of
the same architecture that differ only by seed (initial weights, minibatch order, perturbation
draws), e.g. a recipe's ``seeds: [0, 1, 2]``. The members' parameters and buffers are stacked
(``torch.func.stack_module_state``), the loss of ONE member is a pure function of
``(params, buffers, obs, action, δ⁰)`` (``torch.func.functional_call`` on the member's network
and the maths of :mod:`torchrl_veronica.objectives.functional`), and that function is
``torch.func.vmap``-ed over the members, each with its own minibatch and its own δ⁰. One
backward pass through the sum of the member losses gives every member its own gradient (the
members share no parameter), then one AdamW over the stacked tensors takes every member's step
(AdamW is elementwise, so it equals S optimizers), with per-member gradient-norm clipping and
per-member model averaging.

Equality with S separate runs: member ``k`` with seed ``s_k`` reproduces
``PolicyLearner(policy_k, VeronicaLoss(policy_k, regularizer=variant, ...), seed=s_k)`` to
float tolerance. Per epoch, ``PolicyLearner`` seeds a ``torch.Generator`` and torch's global RNG
with ``derive_seed(s_k, "learner", tag, epoch)``; the generator drives the buffer's
``torch.randperm`` (minibatch ``j`` is ``perm[j·B:(j+1)·B]``) and the global RNG gives one
``sample_initial_delta`` draw ``[b_j, d_x]`` per minibatch. Here both streams are private
``torch.Generator``\\ s seeded with that same number and drawn in the same order, so the index
sequence and δ⁰ are identical, and torch's global RNG is left untouched.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import Tensor
from torch.func import functional_call, stack_module_state, vmap

from .._utils import check_choice, derive_seed
from ..keys import ACTION, OBSERVATION
from ..objectives import check_scale
from ..objectives.functional import (
    discrepancy,
    follower_ascent,
    jacobian_frobenius_sq,
    lipschitz_ratio,
    project_l2_ball,
    sample_initial_delta,
)
from ..objectives.veronica import REGULARIZERS, VeronicaLoss
from .learner import DIAGNOSTICS, check_training_settings

__all__ = ["EnsembleLearner"]

#: Variants whose loss draws δ⁰ (one ``[b, d_x]`` normal draw per minibatch).
_DRAWS = ("gaussian", "adversarial", "stackelberg")


def _check_members(policies: Sequence[TensorDictModule]) -> list[torch.nn.Module]:
    """The members' networks; raise unless they are same-architecture obs → action modules."""
    if len(policies) == 0:
        raise ValueError("policies must hold at least one member")
    nets = []
    for k, policy in enumerate(policies):
        if not isinstance(policy, TensorDictModule):
            raise ValueError(
                f"policies[{k}] must be a TensorDictModule, got {type(policy).__name__}"
            )
        if list(policy.in_keys) != [OBSERVATION] or list(policy.out_keys) != [ACTION]:
            raise ValueError(
                f"policies[{k}] must read [{OBSERVATION!r}] and write [{ACTION!r}], got "
                f"{list(policy.in_keys)} -> {list(policy.out_keys)}"
            )
        nets.append(policy.module)

    def layout(net):
        return [(n, t.shape, t.dtype, t.device, t.requires_grad) for n, t in net.named_parameters()]

    ref, ref_b = layout(nets[0]), [(n, b.shape, b.dtype) for n, b in nets[0].named_buffers()]
    for k, net in enumerate(nets[1:], 1):
        if type(net) is not type(nets[0]) or layout(net) != ref:
            raise ValueError(
                f"policies[{k}] differs from policies[0] in architecture (parameter names, "
                "shapes, dtypes, devices or requires_grad); members must differ only by values"
            )
        if [(n, b.shape, b.dtype) for n, b in net.named_buffers()] != ref_b:
            raise ValueError(f"policies[{k}] has different buffers from policies[0]")
    return nets


class EnsembleLearner:
    """Train S same-architecture policies of one variant, differing by seed, as one ensemble.

    Member ``k`` equals ``PolicyLearner(policies[k], VeronicaLoss(policies[k],
    regularizer=variant, **loss kwargs), seed=seeds[k], epochs=..., lr=..., ...)`` fitted on the
    same demonstrations with the same ``tag`` (module docstring: how the RNG streams match).

    Args:
        policies: S ``TensorDictModule``\\ s (``"observation"`` → ``"action"``) of the same
            architecture and dtype; trained in place (the trained, averaged weights are written
            back at the end of :meth:`fit`).
        variant: ``"none"`` | ``"gaussian"`` | ``"adversarial"`` | ``"stackelberg"`` |
            ``"jacobian"`` (the regularizer of ``VeronicaLoss``).

    Keyword Args:
        alpha, epsilon, num_steps, step_size, init_std, follower: the loss hyper-parameters as
            ``pipeline.make_loss`` passes them to ``VeronicaLoss`` (``None``: the regularizer's
            default; one the variant does not take raises ``ValueError``).
        observation_scale: ``None``, a ``[d_x]`` scale shared by every member, or ``[S, d_x]``
            (one per member), as ``pipeline.observation_scale(policy)`` gives it.
        epochs, lr, weight_decay, grad_clip, averaging_fraction: as in ``PolicyLearner``
            (grad-norm clipping and model averaging act per member).
        seeds: one base seed per member (``PolicyLearner``'s ``seed``).
        logger: a ``torchrl.record.loggers.Logger`` or ``None``; member ``k``'s epoch metrics
            go to ``f"{tag}/seed{seeds[k]}/{name}"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_veronica.modules import make_policy
        >>> members = [make_policy("mlp", 4, 2, hidden=(8,)) for _ in range(3)]
        >>> learner = EnsembleLearner(members, "stackelberg", epsilon=1e-2, epochs=2,
        ...                           seeds=[0, 1, 2])
        >>> demos = TensorDict(observation=torch.randn(64, 4), action=torch.randn(64, 2),
        ...                    batch_size=[64])
        >>> histories = learner.fit(demos, batch_size=16)
        >>> len(histories), len(histories[0]), "loss_smooth" in histories[0][-1]
        (3, 2, True)
    """

    def __init__(
        self,
        policies: Sequence[TensorDictModule],
        variant: str = "stackelberg",
        *,
        alpha: float | None = None,
        epsilon: float | None = None,
        num_steps: int | None = None,
        step_size: float | None = None,
        init_std: float | None = None,
        follower: str | None = None,
        observation_scale=None,
        epochs: int = 300,
        lr: float = 1e-3,
        weight_decay: float = 1e-2,
        grad_clip: float | None = None,
        averaging_fraction: float = 0.25,
        seeds: Sequence[int],
        logger=None,
    ) -> None:
        self.policies = list(policies)
        nets = _check_members(self.policies)
        self.variant = str(check_choice("variant", variant, REGULARIZERS))
        seeds = [int(s) for s in seeds]
        if len(seeds) != len(self.policies):
            raise ValueError(f"need one seed per member: {len(self.policies)} policies, {seeds}")
        self.seeds = seeds
        self.logger = logger
        self.epochs, self.num_averaged_epochs = check_training_settings(
            epochs, lr, weight_decay, grad_clip, averaging_fraction
        )
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.grad_clip = None if grad_clip is None else float(grad_clip)

        # Validate and complete the hyper-parameters exactly as VeronicaLoss does (same
        # defaults, same "variant does not take X" errors); each scale row as it checks one.
        scale = None if observation_scale is None else torch.as_tensor(observation_scale)
        given = dict(
            alpha=alpha,
            epsilon=epsilon,
            num_steps=num_steps,
            step_size=step_size,
            init_std=init_std,
            follower=follower,
            observation_scale=scale[0] if scale is not None and scale.dim() == 2 else scale,
        )
        reg = VeronicaLoss(self.policies[0], regularizer=self.variant, **given).regularizer
        self.hyper: dict[str, Any] = {}
        if reg is not None:
            for name in ("alpha", "epsilon", "num_steps", "step_size", "init_std", "follower"):
                if hasattr(reg, name):
                    self.hyper[name] = getattr(reg, name)
        self._scale = None  # [S, d_x] or None
        if scale is not None and reg is not None:
            rows = scale.expand(len(self.policies), -1) if scale.dim() == 1 else scale
            if rows.shape[0] != len(self.policies):
                raise ValueError(
                    f"observation_scale [S, d_x] must have S={len(self.policies)} rows, got "
                    f"shape {tuple(scale.shape)}"
                )
            self._scale = torch.stack([check_scale(row) for row in rows])

        self._nets = nets
        self._base = copy.deepcopy(nets[0]).to("meta")  # a stateless skeleton for functional_call
        # Every member gets its own parameters, buffers, minibatch, δ⁰ and scale (dim 0).
        draws, scaled = self.variant in _DRAWS, self._scale is not None
        in_dims = (0, 0, 0, 0, 0 if draws else None, 0 if scaled else None)
        self._batched_loss = vmap(self._member_loss, in_dims=in_dims)

    # ------------------------------------------------------------------ the member's loss
    def _member_loss(
        self,
        params: dict[str, Tensor],
        consts: dict[str, Tensor],
        obs: Tensor,
        action: Tensor,
        delta0: Tensor | None,
        scale: Tensor | None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """``loss_bc + loss_smooth`` of one member on its minibatch ``[b, ·]`` (pure function)."""
        state = {**params, **consts}

        def policy(o: Tensor) -> Tensor:
            return functional_call(self._base, state, (o,))

        clean = policy(obs)
        out = {"loss_bc": (clean - action).pow(2).sum(-1).mean()}
        if self.variant != "none":
            h = self.hyper
            pol: Callable[[Tensor], Tensor] = policy
            x = obs
            if scale is not None:  # δ, ε, σ in units of x / scale (SmoothnessRegularizer)
                scale = scale.to(obs)
                x = obs / scale

                def pol(y: Tensor) -> Tensor:
                    return policy(y * scale)

            if self.variant == "jacobian":
                j2 = jacobian_frobenius_sq(pol, x)
                out["loss_smooth"] = h["alpha"] * j2.mean()
                out["lipschitz"] = j2.detach().sqrt().mean()
            else:
                if self.variant == "gaussian":
                    delta = delta0
                    if h["epsilon"] is not None:
                        delta = project_l2_ball(delta, h["epsilon"])
                else:
                    delta = follower_ascent(
                        pol,
                        x,
                        delta0,
                        clean,
                        epsilon=h["epsilon"],
                        num_steps=h["num_steps"],
                        step_size=h["step_size"],
                        follower=h["follower"],
                        differentiable=self.variant == "stackelberg",
                    )
                r = discrepancy(pol, x, delta, clean)
                rd, dd = r.detach(), delta.detach()
                out["loss_smooth"] = h["alpha"] * r.mean()
                out["r_adv"] = rd.mean()
                out["delta_norm"] = dd.norm(dim=-1).mean()
                out["lipschitz"] = lipschitz_ratio(rd, dd).mean()
        loss = out["loss_bc"] + out["loss_smooth"] if "loss_smooth" in out else out["loss_bc"]
        return loss, out

    # ------------------------------------------------------------------ training
    @staticmethod
    def _demonstrations(demonstrations, batch_size):
        if isinstance(demonstrations, TensorDictBase):
            td = demonstrations
        elif hasattr(demonstrations, "as_tensordict"):  # a DemonstrationBuffer
            td = demonstrations.as_tensordict()
            batch_size = demonstrations.batch_size if batch_size is None else batch_size
        else:
            raise ValueError(
                "demonstrations must be a TensorDict [M] or [N, T] or a DemonstrationBuffer, got "
                f"{type(demonstrations).__name__}"
            )
        if batch_size is None or int(batch_size) < 1:
            raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
        if td.batch_dims not in (1, 2):
            raise ValueError(f"demonstrations must be [M] or [N, T], got {tuple(td.batch_size)}")
        td = td.reshape(-1) if td.batch_dims == 2 else td  # the buffer's storage order
        obs, action = td.get(OBSERVATION, None), td.get(ACTION, None)
        for key, value in ((OBSERVATION, obs), (ACTION, action)):
            if value is None:
                raise KeyError(f"demonstrations have no {key!r} entry")
            if not value.is_floating_point() or value.dim() != 2:
                raise ValueError(f"demonstrations[{key!r}] must be a float tensor [M, dim]")
            if not bool(torch.isfinite(value).all()):
                raise ValueError(f"demonstrations[{key!r}] has non-finite entries (NaN or Inf)")
        if obs.shape[0] == 0:
            raise ValueError("demonstrations are empty")
        return obs, action, int(batch_size)

    def fit(
        self, demonstrations, batch_size: int | None = None, *, tag: str = "update"
    ) -> list[list[dict[str, float]]]:
        """Train every member for ``epochs`` epochs; return one per-epoch history per member.

        Args:
            demonstrations: TensorDict ``[M]`` or ``[N, T]`` with ``"observation"`` and
                ``"action"`` (shared by every member), or a ``DemonstrationBuffer``.
            batch_size: minibatch size (default: the buffer's); the last may be smaller.
            tag: the update's name, part of the per-epoch seeds (``PolicyLearner.fit``'s tag).

        Returns:
            ``histories[k][epoch]``: the epoch's mean ``loss_bc`` (+ ``loss_smooth`` and
            ``r_adv``, ``delta_norm``, ``lipschitz`` where the variant has them), ``loss`` and
            pre-clipping ``grad_norm`` of member ``k``, as ``PolicyLearner.fit`` records them.
        """
        obs_all, action_all, batch = self._demonstrations(demonstrations, batch_size)
        params0, buffers = stack_module_state(self._nets)
        dtype, device = next(iter(params0.values())).dtype, next(iter(params0.values())).device
        obs_all, action_all = obs_all.to(device, dtype), action_all.to(device, dtype)
        trainable = {n: p for n, p in params0.items() if p.requires_grad}
        consts = {**{n: p for n, p in params0.items() if not p.requires_grad}, **buffers}
        leaves = list(trainable.values())
        optimizer = torch.optim.AdamW(leaves, lr=self.lr, weight_decay=self.weight_decay)
        averaged: dict[str, Tensor] = {}
        n_averaged = torch.tensor(0, dtype=torch.long, device=device)
        num_members, m = len(self.policies), obs_all.shape[0]
        histories: list[list[dict[str, float]]] = [[] for _ in range(num_members)]
        draws = self.variant in _DRAWS
        for epoch in range(self.epochs):
            seeds = [derive_seed(s, "learner", tag, epoch) for s in self.seeds]
            # PolicyLearner: the buffer's randperm from a generator seeded with the epoch seed,
            # δ⁰ from torch's global RNG seeded with the same number (one stream each).
            perm = torch.stack(
                [torch.randperm(m, generator=torch.Generator().manual_seed(s)) for s in seeds]
            ).to(device)
            noise = [torch.Generator(device=device).manual_seed(s) for s in seeds] if draws else []
            sums: list[dict[str, float]] = [{} for _ in range(num_members)]
            n = 0
            for start in range(0, m, batch):
                idx = perm[:, start : start + batch]  # [S, b]: member k's own minibatch
                obs, action = obs_all[idx], action_all[idx]
                delta0 = None
                if draws:
                    delta0 = torch.stack(
                        [
                            sample_initial_delta(obs[k], self.hyper["init_std"], g)
                            for k, g in enumerate(noise)
                        ]
                    )
                loss, out = self._batched_loss(trainable, consts, obs, action, delta0, self._scale)
                if not bool(torch.isfinite(loss).all()):
                    bad = [self.seeds[k] for k in range(num_members) if not torch.isfinite(loss[k])]
                    raise FloatingPointError(
                        f"loss at epoch {epoch} is non-finite for the members of seeds {bad}"
                    )
                optimizer.zero_grad(set_to_none=True)
                loss.sum().backward()  # members share no parameter: per-member gradients
                grad_norm = self._clip([p.grad for p in leaves], num_members)
                optimizer.step()
                keys = [k for k in out if k.startswith("loss_")]
                keys += [k for k in DIAGNOSTICS if k in out]
                values = torch.stack([*(out[k].detach() for k in keys), loss.detach(), grad_norm])
                for k, row in enumerate(values.T.tolist()):
                    for name, v in zip([*keys, "loss", "grad_norm"], row, strict=True):
                        sums[k][name] = sums[k].get(name, 0.0) + v
                n += 1
            for k in range(num_members):
                histories[k].append({name: v / n for name, v in sums[k].items()})
                if self.logger is not None:
                    for name, v in histories[k][-1].items():
                        self.logger.log_scalar(f"{tag}/seed{self.seeds[k]}/{name}", v, step=epoch)
            if self.num_averaged_epochs and epoch >= self.epochs - self.num_averaged_epochs:
                with torch.no_grad():  # AveragedModel's SWA running mean, per element
                    for name, p in trainable.items():
                        if name not in averaged:
                            averaged[name] = p.detach().clone()
                        else:
                            a = averaged[name]
                            a.copy_(a + (p.detach() - a) / (n_averaged + 1))
                n_averaged += 1
        final = averaged if averaged else trainable
        with torch.no_grad():
            for k, net in enumerate(self._nets):
                for name, p in net.named_parameters():
                    if name in final:
                        p.copy_(final[name][k])
        return histories

    def _clip(self, grads: list[Tensor], num_members: int) -> Tensor:
        """Per-member total gradient norm ``[S]`` (pre-clipping); clip each member in place."""
        per_tensor = torch.stack(
            [torch.linalg.vector_norm(g.reshape(num_members, -1), dim=1) for g in grads]
        )
        total = torch.linalg.vector_norm(per_tensor, dim=0)
        if self.grad_clip is not None:  # torch.nn.utils.clip_grad_norm_, member by member
            coef = torch.clamp(self.grad_clip / (total + 1e-6), max=1.0)
            for g in grads:
                g.mul_(coef.view(-1, *([1] * (g.dim() - 1))))
        return total
