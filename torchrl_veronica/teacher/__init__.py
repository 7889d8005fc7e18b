"""Trajectory-optimization teachers: quadratic cost, batched box-DDP, the ADMM teacher, the
solver factory and the Ray-sharded solver."""

from .admm_teacher import ADMMTeacher
from .box_ddp import BoxDDP
from .box_qp import BoxQPResult, box_qp
from .demonstrations import trajectory_demonstrations
from .quadratic_cost import QuadraticCost
from .sharded_solver import ShardedSolver
from .solver_factory import SolverSettings, make_solver

__all__ = [
    "ADMMTeacher",
    "BoxDDP",
    "BoxQPResult",
    "QuadraticCost",
    "ShardedSolver",
    "SolverSettings",
    "box_qp",
    "make_solver",
    "trajectory_demonstrations",
]
