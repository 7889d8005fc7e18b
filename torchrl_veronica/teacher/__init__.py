"""Trajectory-optimization teachers: quadratic cost, batched box-DDP, the ADMM teacher, the
solver factory, the Ray-sharded solver, the nearest-neighbour warm start and the expert's local
feedback gains along a demonstration."""

from .admm_teacher import ADMMTeacher
from .box_ddp import BoxDDP
from .box_qp import BoxQPResult, box_qp
from .demonstrations import trajectory_demonstrations
from .local_feedback import local_feedback_gains
from .neighbour_warm_start import NeighbourWarmStart
from .quadratic_cost import QuadraticCost
from .sharded_solver import ShardedSolver
from .solver_factory import SolverSettings, make_solver

__all__ = [
    "ADMMTeacher",
    "BoxDDP",
    "BoxQPResult",
    "NeighbourWarmStart",
    "QuadraticCost",
    "ShardedSolver",
    "SolverSettings",
    "box_qp",
    "local_feedback_gains",
    "make_solver",
    "trajectory_demonstrations",
]
