"""Quadratic goal-tracking cost with the ADMM residual terms (paper Appendix A, eq. admm_to).

Running cost ``ℓ(x, u) = x̂ᵀQx̂ + uᵀRu + ρx/2‖x − x_PL + λx‖² + ρu/2‖u − u_PL + λu‖²`` and
terminal cost ``ℓ_f(x) = x̂ᵀQf x̂ + ρx/2‖x − x_PL + λx‖²`` with ``x̂ = x − x_goal`` (angles listed in
``periodic`` wrapped to ``[-π, π)``).

Convention (documented choice): the state residual applies to every state of the trajectory,
``t = 0 … T`` (the constraint ``X^TO = X^PL`` of eq. admm_joint_opt covers the whole state
sequence, terminal state included); the term at ``t = 0`` is a constant for the solver since
``x_0`` is fixed. The control residual applies to ``t = 0 … T−1``. Residual targets are passed
as ``x_ref = x_PL − λx`` and ``u_ref = u_PL − λu`` so the terms read ``ρ/2‖x − x_ref‖²``.
"""

from __future__ import annotations

import torch

from ..systems.angles import check_periodic_indices, goal_residual

__all__ = ["QuadraticCost"]


def _matrix(name: str, value, dim: int | None = None) -> torch.Tensor:
    m = torch.as_tensor(value, dtype=torch.get_default_dtype())
    if m.ndim == 1:
        m = torch.diag(m)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(
            f"{name} must be a square matrix or a diagonal vector, got {tuple(m.shape)}"
        )
    if dim is not None and m.shape[0] != dim:
        raise ValueError(f"{name} must be {dim}x{dim}, got {tuple(m.shape)}")
    if not bool(torch.isfinite(m).all()):
        raise ValueError(f"{name} must be finite")
    return 0.5 * (m + m.T)


class QuadraticCost(torch.nn.Module):
    """Batched quadratic cost with analytic derivatives (paper Appendix A).

    Args:
        Q: running state weight ``[nx, nx]`` (or its diagonal ``[nx]``); symmetrized.
        R: control weight ``[nu, nu]`` (or diagonal).
        Qf: terminal state weight ``[nx, nx]`` (or diagonal).
        x_goal: goal state ``[nx]`` (shared) or ``[B, nx]`` (per problem); ``None`` means zero.
            Every method also accepts an ``x_goal`` overriding this one.
        periodic: state indices of angles whose goal residual ``x̂`` is wrapped to ``[-π, π)``
            (:func:`~torchrl_veronica.systems.angles.goal_residual`): the cost is then periodic
            in them; derivatives keep their form (the wrap's derivative is 1 a.e.). The ADMM
            residuals ``x − x_ref`` are not wrapped (both are continuous trajectories).

    All methods take trajectories batched as ``x [B, T, nx]``, ``u [B, T, nu]`` (stage) or
    ``x [B, nx]`` (terminal) and work in the dtype/device of ``x``.

    Examples:
        >>> c = QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(2))
        >>> float(c.stage(torch.ones(1, 1, 2), torch.ones(1, 1, 1))[0, 0])
        3.0
    """

    def __init__(self, Q, R, Qf, x_goal=None, periodic=()) -> None:
        super().__init__()
        Q = _matrix("Q", Q)
        nx = Q.shape[0]
        self.periodic = check_periodic_indices(periodic, nx)
        R = _matrix("R", R)
        Qf = _matrix("Qf", Qf, nx)
        self.state_dim = nx
        self.control_dim = R.shape[0]
        self.register_buffer("Q", Q)
        self.register_buffer("R", R)
        self.register_buffer("Qf", Qf)
        if x_goal is not None:
            x_goal = torch.as_tensor(x_goal, dtype=torch.get_default_dtype())
            self._check_goal(x_goal)
        self.register_buffer("x_goal", x_goal)

    # ------------------------------------------------------------------ helpers
    def _check_goal(self, x_goal: torch.Tensor) -> None:
        if x_goal.ndim not in (1, 2) or x_goal.shape[-1] != self.state_dim:
            raise ValueError(
                f"x_goal must have shape [{self.state_dim}] or [B, {self.state_dim}], "
                f"got {tuple(x_goal.shape)}"
            )

    def _goal(self, x: torch.Tensor, x_goal, stage: bool) -> torch.Tensor:
        g = self.x_goal if x_goal is None else torch.as_tensor(x_goal)
        if g is None:
            return torch.zeros((), dtype=x.dtype, device=x.device)
        self._check_goal(g)
        g = g.to(x)
        if g.ndim == 2 and stage:
            g = g.unsqueeze(1)  # [B, 1, nx] broadcast over time
        return g

    # ------------------------------------------------------------------ values
    def stage(self, x, u, x_goal=None, x_ref=None, u_ref=None, rho_x=0.0, rho_u=0.0):
        """Running cost ``[B, T]`` for ``x [B, T, nx]``, ``u [B, T, nu]``."""
        xh = goal_residual(x, self._goal(x, x_goal, stage=True), self.periodic)
        Q, R = self.Q.to(x), self.R.to(x)
        c = torch.einsum("...i,ij,...j->...", xh, Q, xh) + torch.einsum(
            "...i,ij,...j->...", u, R, u
        )
        if x_ref is not None and rho_x:
            c = c + 0.5 * rho_x * (x - x_ref).square().sum(-1)
        if u_ref is not None and rho_u:
            c = c + 0.5 * rho_u * (u - u_ref).square().sum(-1)
        return c

    def terminal(self, x, x_goal=None, x_ref=None, rho_x=0.0):
        """Terminal cost ``[B]`` for ``x [B, nx]``."""
        xh = goal_residual(x, self._goal(x, x_goal, stage=False), self.periodic)
        c = torch.einsum("...i,ij,...j->...", xh, self.Qf.to(x), xh)
        if x_ref is not None and rho_x:
            c = c + 0.5 * rho_x * (x - x_ref).square().sum(-1)
        return c

    def total(self, states, actions, x_goal=None, x_ref=None, u_ref=None, rho_x=0.0, rho_u=0.0):
        """Trajectory cost ``[B]`` for ``states [B, T+1, nx]``, ``actions [B, T, nu]``.

        ``x_ref`` is ``[B, T+1, nx]`` and ``u_ref`` is ``[B, T, nu]`` when given.
        """
        xr_s = None if x_ref is None else x_ref[:, :-1]
        xr_f = None if x_ref is None else x_ref[:, -1]
        run = self.stage(states[:, :-1], actions, x_goal, xr_s, u_ref, rho_x, rho_u).sum(-1)
        return run + self.terminal(states[:, -1], x_goal, xr_f, rho_x)

    # ------------------------------------------------------------------ derivatives
    def stage_derivatives(self, x, u, x_goal=None, x_ref=None, u_ref=None, rho_x=0.0, rho_u=0.0):
        """Analytic ``(l_x, l_u, l_xx, l_uu, l_ux)`` of :meth:`stage` at every ``[B, T]`` point.

        Gradients have the shape of ``x``/``u``; Hessians are ``[nx, nx]``, ``[nu, nu]`` and
        ``[nu, nx]`` (constant in ``(x, u)``, broadcast over the batch).
        """
        xh = goal_residual(x, self._goal(x, x_goal, stage=True), self.periodic)
        Q, R = self.Q.to(x), self.R.to(x)
        l_x = 2.0 * xh @ Q
        l_u = 2.0 * u @ R
        l_xx = 2.0 * Q
        l_uu = 2.0 * R
        if x_ref is not None and rho_x:
            l_x = l_x + rho_x * (x - x_ref)
            l_xx = l_xx + rho_x * torch.eye(self.state_dim, dtype=x.dtype, device=x.device)
        if u_ref is not None and rho_u:
            l_u = l_u + rho_u * (u - u_ref)
            l_uu = l_uu + rho_u * torch.eye(self.control_dim, dtype=x.dtype, device=x.device)
        l_ux = torch.zeros(self.control_dim, self.state_dim, dtype=x.dtype, device=x.device)
        return l_x, l_u, l_xx, l_uu, l_ux

    def terminal_derivatives(self, x, x_goal=None, x_ref=None, rho_x=0.0):
        """Analytic ``(l_x [B, nx], l_xx [nx, nx])`` of :meth:`terminal`."""
        xh = goal_residual(x, self._goal(x, x_goal, stage=False), self.periodic)
        Qf = self.Qf.to(x)
        l_x = 2.0 * xh @ Qf
        l_xx = 2.0 * Qf
        if x_ref is not None and rho_x:
            l_x = l_x + rho_x * (x - x_ref)
            l_xx = l_xx + rho_x * torch.eye(self.state_dim, dtype=x.dtype, device=x.device)
        return l_x, l_xx
