"""The attributes a solver wrapper forwards to the box-DDP it wraps.

:class:`~torchrl_veronica.teacher.ShardedSolver` and
:class:`~torchrl_veronica.teacher.NeighbourWarmStart` change how ``solve`` runs, not what the
ADMM teacher and the DAgger relabeller read of the solver: its horizon, dtype, device, dynamics,
cost, FDDP flag and the ADMM penalties ``ρx``, ``ρu`` (which the teacher sets).
"""

from __future__ import annotations

__all__ = ["SolverWrapper"]


class SolverWrapper:
    """Mixin: forwards the solver attributes to ``self.solver`` (``rho_x``/``rho_u`` also on
    assignment)."""

    solver: object

    horizon = property(lambda self: self.solver.horizon)
    dtype = property(lambda self: self.solver.dtype)
    device = property(lambda self: self.solver.device)
    dynamics = property(lambda self: self.solver.dynamics)
    cost = property(lambda self: self.solver.cost)
    multiple_shooting = property(lambda self: getattr(self.solver, "multiple_shooting", False))
    rho_x = property(
        lambda self: self.solver.rho_x, lambda self, v: setattr(self.solver, "rho_x", v)
    )
    rho_u = property(
        lambda self: self.solver.rho_u, lambda self, v: setattr(self.solver, "rho_u", v)
    )
