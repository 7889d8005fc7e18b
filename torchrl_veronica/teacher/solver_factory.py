"""The solver factory: one :class:`BoxDDP` per task from a recipe's teacher settings.

The ADMM teacher's primal TO update (paper eq. admm_to), the open-loop TO baseline and the DAgger
relabeller all build their solver here, so they solve with the same options.
"""

from __future__ import annotations

from typing import Protocol

from .box_ddp import BoxDDP
from .neighbour_warm_start import NeighbourWarmStart
from .quadratic_cost import QuadraticCost
from .sharded_solver import ShardedSolver

__all__ = ["SolverSettings", "make_solver"]


class SolverSettings(Protocol):
    """The settings :func:`make_solver` reads (``config.TeacherConfig`` has them all)."""

    max_iterations: int
    tolerance: float
    mu_init: float
    regularization: str
    box_gains: str
    warm_start: bool
    # optional (default "local"): "ray" shards every solve over num_workers Ray workers
    # backend: str; num_workers: int; ray_address: str | None
    multiple_shooting: bool  # optional: False when absent
    max_batch: int | None  # optional: None when absent
    # optional (default 0: off): neighbour_seeds: int; neighbour_candidates: int (default 4)


def make_solver(task, settings: SolverSettings) -> BoxDDP | ShardedSolver | NeighbourWarmStart:
    """The box-DDP for ``task`` (its dynamics, ``Q, R, Qf``, horizon and control limits).

    Args:
        task: a ``Task`` (``tasks.make_task``).
        settings: ``max_iterations``, ``tolerance``, ``mu_init``, ``regularization``,
            ``box_gains``, ``multiple_shooting``, ``max_batch`` (passed to :class:`BoxDDP`; the
            last two False / None when absent) and ``warm_start``: seed solves without
            ``u_init`` with the task's ``initial_actions`` heuristic when it has one;
            optionally ``backend`` (``"ray"``: the box-DDP wrapped in a
            :class:`ShardedSolver` with ``num_workers`` and ``ray_address``; default
            ``"local"``) and ``neighbour_seeds`` (``> 0``: that
            solver wrapped in a :class:`NeighbourWarmStart` with ``neighbour_candidates``;
            default 0).

    Examples:
        >>> from types import SimpleNamespace
        >>> from torchrl_veronica.tasks import make_task
        >>> settings = SimpleNamespace(max_iterations=20, tolerance=1e-6, mu_init=1e-9,
        ...                            regularization="both", box_gains="after_full_step",
        ...                            warm_start=True)
        >>> ddp = make_solver(make_task("kuka3_reach", horizon=10), settings)
        >>> ddp.max_iterations, ddp.warm_start is not None
        (20, True)
    """
    warm = getattr(task, "initial_actions", None) if settings.warm_start else None
    ddp = BoxDDP(
        task.dynamics,
        QuadraticCost(task.Q, task.R, task.Qf, periodic=getattr(task, "periodic_state", ())),
        task.horizon,
        control_low=task.control_low,
        control_high=task.control_high,
        max_iterations=settings.max_iterations,
        tolerance=settings.tolerance,
        mu_init=settings.mu_init,
        regularization=settings.regularization,
        box_gains=settings.box_gains,
        multiple_shooting=getattr(settings, "multiple_shooting", False),
        max_batch=getattr(settings, "max_batch", None),
        warm_start=warm,
    )
    solver = ddp
    if getattr(settings, "backend", "local") == "ray":
        solver = ShardedSolver(ddp, settings.num_workers, settings.ray_address)
    seeds = getattr(settings, "neighbour_seeds", 0)
    if seeds:
        candidates = getattr(settings, "neighbour_candidates", 4)
        solver = NeighbourWarmStart(solver, seeds, candidates=candidates)
    return solver
