"""Pick-and-place dynamics: the grasp flag switches between free and payload-carrying arms."""

from __future__ import annotations

import torch

from .dynamics import Dynamics


class GraspSwitchedDynamics(Dynamics):
    """``x = [q, q̇, flag]``: ``flag ≥ 0.5`` steps ``loaded``, else ``free``; flag carried unchanged.

    Both systems must share state and control dimensions and ``dt`` (e.g.
    ``KukaIiwa(3)`` and ``KukaIiwa(3, payload_mass=5.0)``). Both branches are evaluated and the
    result selected per sample with ``torch.where``, so it is batched and differentiable in
    ``(q, q̇, u)``; the flag itself has zero derivative. Control limits are those of ``free``.

    Examples:
        >>> from torchrl_veronica.systems import KukaIiwa
        >>> dyn = GraspSwitchedDynamics(KukaIiwa(3), KukaIiwa(3, payload_mass=5.0))
        >>> dyn.state_dim, dyn.control_dim
        (7, 3)
    """

    def __init__(self, free: Dynamics, loaded: Dynamics) -> None:
        for name, d in (("free", free), ("loaded", loaded)):
            if not isinstance(d, Dynamics):
                raise ValueError(f"{name} must be a Dynamics, got {type(d).__name__}")
        if (free.state_dim, free.control_dim) != (loaded.state_dim, loaded.control_dim):
            raise ValueError(
                "free and loaded must have equal state/control dims, got "
                f"{(free.state_dim, free.control_dim)} and {(loaded.state_dim, loaded.control_dim)}"
            )
        if free.dt != loaded.dt:
            raise ValueError(f"free and loaded must share dt, got {free.dt} and {loaded.dt}")
        super().__init__(
            state_dim=free.state_dim + 1,
            control_dim=free.control_dim,
            dt=free.dt,
            control_low=free.control_low.detach().cpu(),
            control_high=free.control_high.detach().cpu(),
        )
        self.free = free
        self.loaded = loaded

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``[f_loaded(x̄, u) if flag else f_free(x̄, u), flag]`` per sample."""
        self.check_inputs(x, u)
        xs, flag = x[..., :-1], x[..., -1:]
        nxt = torch.where(flag >= 0.5, self.loaded.step(xs, u), self.free.step(xs, u))
        return torch.cat([nxt, flag], -1)

    def linearize(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample choice of the branches' Jacobians; the flag's row/column is ``[0..0, 1]``."""
        self.check_inputs(x, u)
        xs, flag = x[..., :-1], x[..., -1:]
        fx_f, fu_f = self.free.linearize(xs, u)
        fx_l, fu_l = self.loaded.linearize(xs, u)
        sel = (flag >= 0.5).unsqueeze(-1)
        fx_s = torch.where(sel, fx_l, fx_f)
        fu_s = torch.where(sel, fu_l, fu_f)
        n = self.state_dim
        batch = x.shape[:-1]
        fx = torch.cat(
            [
                torch.cat([fx_s, fx_s.new_zeros(*batch, n - 1, 1)], -1),
                torch.cat([fx_s.new_zeros(*batch, 1, n - 1), fx_s.new_ones(*batch, 1, 1)], -1),
            ],
            -2,
        )
        fu = torch.cat([fu_s, fu_s.new_zeros(*batch, 1, self.control_dim)], -2)
        return fx, fu
