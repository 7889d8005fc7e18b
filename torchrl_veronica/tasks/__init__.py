"""Tasks: dynamics + quadratic cost + horizon + samplers + observation + task error.

Registered names (``TASKS``): ``cartpole_swingup``, ``kuka3_reach``, ``kuka5_reach``,
``kuka7_reach``, ``kuka_pick_place``, ``hopper_hop``, ``urdf_reach`` (any fixed-base arm
from a URDF); build one with
``make_task(name, **overrides)``.
"""

from .cartpole_swingup import CartPoleSwingUpTask, cartpole_swingup
from .hopper_hop import HopperHopTask, hopper_hop
from .kuka_pick_place import KukaPickPlaceTask, kuka_pick_place
from .kuka_reach import KukaReachTask, kuka3_reach, kuka5_reach, kuka7_reach, kuka_reach
from .reach_task import ReachTask
from .registry import TASKS, make_task, register
from .task import BulletInfo, Task
from .urdf_reach import urdf_reach

__all__ = [
    "TASKS",
    "BulletInfo",
    "CartPoleSwingUpTask",
    "HopperHopTask",
    "KukaPickPlaceTask",
    "KukaReachTask",
    "ReachTask",
    "Task",
    "cartpole_swingup",
    "hopper_hop",
    "kuka3_reach",
    "kuka5_reach",
    "kuka7_reach",
    "kuka_pick_place",
    "kuka_reach",
    "make_task",
    "register",
    "urdf_reach",
]
