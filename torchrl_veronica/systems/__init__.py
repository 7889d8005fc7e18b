"""Batched, differentiable dynamics in plain torch (no torchrl import)."""

from .angles import goal_residual, wrap_to_pi
from .cartpole import CartPole
from .dynamics import Dynamics
from .grasp_switched import GraspSwitchedDynamics
from .hopper import HOPPER_URDF, PlanarHopper
from .kinematic_tree import KinematicTree
from .kuka import KUKA_ACTIVE_JOINTS, KukaIiwa
from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel
from .simulator_urdf import PAYLOAD_LINK_NAME, offset_link_masses, write_simulator_urdf
from .soft_contact import SoftContact
from .urdf_arm import UrdfArm, resolve_urdf

__all__ = [
    "HOPPER_URDF",
    "KUKA_ACTIVE_JOINTS",
    "PAYLOAD_LINK_NAME",
    "CartPole",
    "Dynamics",
    "GraspSwitchedDynamics",
    "KinematicTree",
    "KukaIiwa",
    "PlanarHopper",
    "RigidBodyDynamics",
    "RigidBodyModel",
    "SoftContact",
    "UrdfArm",
    "goal_residual",
    "offset_link_masses",
    "resolve_urdf",
    "wrap_to_pi",
    "write_simulator_urdf",
]
