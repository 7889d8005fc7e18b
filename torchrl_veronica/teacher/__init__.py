"""Trajectory-optimization teachers: quadratic cost, batched box-DDP, the ADMM teacher, the
solver factory, the Ray-sharded solver and the nearest-neighbour warm start."""

from .admm_teacher import ADMMTeacher
from .box_ddp import BoxDDP
from .box_qp import BoxQPResult, box_qp
from .demonstrations import trajectory_demonstrations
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
    "make_solver",
    "trajectory_demonstrations",
]
