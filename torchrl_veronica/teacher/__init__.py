"""Trajectory-optimization teachers: quadratic cost, batched box-DDP and the ADMM teacher."""

from .admm_teacher import ADMMTeacher
from .box_ddp import BoxDDP
from .box_qp import BoxQPResult, box_qp
from .demonstrations import trajectory_demonstrations
from .quadratic_cost import QuadraticCost

__all__ = [
    "ADMMTeacher",
    "BoxDDP",
    "BoxQPResult",
    "QuadraticCost",
    "box_qp",
    "trajectory_demonstrations",
]
