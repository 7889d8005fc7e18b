"""Trajectory-optimization teachers: quadratic cost, batched box-DDP and the ADMM teacher."""

from .admm_teacher import ADMMTeacher
from .box_ddp import BoxDDP
from .box_qp import BoxQPResult, box_qp
from .quadratic_cost import QuadraticCost
from .relabel import DaggerRelabeler, covariate_shift

__all__ = [
    "ADMMTeacher",
    "BoxDDP",
    "BoxQPResult",
    "DaggerRelabeler",
    "QuadraticCost",
    "box_qp",
    "covariate_shift",
]
