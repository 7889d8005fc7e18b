"""The ``Dynamics`` protocol every teacher, env and task relies on (docs/architecture.md, layer 2).

A discrete-time system ``x_{t+1} = f(x_t, u_t)`` (paper eq. TO, Appendix A), batched over any
leading shape, differentiable in plain torch.
"""

from __future__ import annotations

import torch
from torch.func import jacrev, vmap


class Dynamics(torch.nn.Module):
    """Base class: subclasses set ``state_dim``, ``control_dim``, ``dt``, ``control_low/high`` and
    implement :meth:`step`. :meth:`linearize` defaults to vmapped ``torch.func`` Jacobians.

    Examples:
        >>> class Integrator(Dynamics):
        ...     def __init__(self):
        ...         super().__init__(state_dim=1, control_dim=1, dt=0.1,
        ...                          control_low=torch.tensor([-1.0]),
        ...                          control_high=torch.tensor([1.0]))
        ...     def step(self, x, u):
        ...         return x + self.dt * u
        >>> fx, fu = Integrator().linearize(torch.zeros(4, 1), torch.zeros(4, 1))
        >>> fx.shape, round(float(fu[0, 0, 0]), 6)
        (torch.Size([4, 1, 1]), 0.1)
    """

    def __init__(
        self,
        *,
        state_dim: int,
        control_dim: int,
        dt: float,
        control_low: torch.Tensor,
        control_high: torch.Tensor,
    ) -> None:
        super().__init__()
        self.state_dim = int(state_dim)
        self.control_dim = int(control_dim)
        self.dt = float(dt)
        if self.dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        low = torch.as_tensor(control_low, dtype=torch.get_default_dtype()).reshape(-1)
        high = torch.as_tensor(control_high, dtype=torch.get_default_dtype()).reshape(-1)
        if low.shape != (self.control_dim,) or high.shape != (self.control_dim,):
            raise ValueError(
                f"control_low/high must have shape ({self.control_dim},), "
                f"got {tuple(low.shape)} and {tuple(high.shape)}"
            )
        if bool((low > high).any()):
            raise ValueError(f"control_low must be <= control_high, got {low} > {high}")
        self.register_buffer("control_low", low)
        self.register_buffer("control_high", high)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``x_next = f(x, u)`` for ``x[..., nx]``, ``u[..., nu]``."""
        raise NotImplementedError

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(x, u)

    def check_inputs(self, x: torch.Tensor, u: torch.Tensor) -> None:
        """Raise ``ValueError`` on mismatched state/control shapes."""
        if x.shape[-1] != self.state_dim:
            raise ValueError(
                f"state must have last dim {self.state_dim}, got shape {tuple(x.shape)}"
            )
        if u.shape[-1] != self.control_dim:
            raise ValueError(
                f"control must have last dim {self.control_dim}, got shape {tuple(u.shape)}"
            )
        if x.shape[:-1] != u.shape[:-1]:
            raise ValueError(
                f"state and control batch shapes differ: {tuple(x.shape)} vs {tuple(u.shape)}"
            )

    def linearize(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Jacobians ``f_x [..., nx, nx]`` and ``f_u [..., nx, nu]`` at every ``(x, u)`` at once."""
        self.check_inputs(x, u)
        batch = x.shape[:-1]
        xf = x.reshape(-1, self.state_dim)
        uf = u.reshape(-1, self.control_dim)

        def single(xi, ui):
            return self.step(xi.unsqueeze(0), ui.unsqueeze(0)).squeeze(0)

        fx, fu = vmap(jacrev(single, argnums=(0, 1)))(xf, uf)
        return (
            fx.reshape(*batch, self.state_dim, self.state_dim),
            fu.reshape(*batch, self.state_dim, self.control_dim),
        )

    def clamp_control(self, u: torch.Tensor) -> torch.Tensor:
        """Clip ``u`` into ``[control_low, control_high]``."""
        return torch.maximum(torch.minimum(u, self.control_high.to(u)), self.control_low.to(u))
