"""Batched, differentiable dynamics in plain torch (no torchrl import)."""

from .cartpole import CartPole
from .dynamics import Dynamics
from .grasp_switched import GraspSwitchedDynamics
from .kuka import KUKA_ACTIVE_JOINTS, KukaIiwa
from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel

__all__ = [
    "KUKA_ACTIVE_JOINTS",
    "CartPole",
    "Dynamics",
    "GraspSwitchedDynamics",
    "KukaIiwa",
    "RigidBodyDynamics",
    "RigidBodyModel",
]
