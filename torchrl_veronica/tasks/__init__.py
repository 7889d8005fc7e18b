"""Tasks: dynamics + quadratic cost + horizon + samplers + observation + task error.

Registered names (``TASKS``): ``cartpole_swingup``, ``kuka3_reach``, ``kuka5_reach``,
``kuka7_reach``, ``kuka_pick_place``, ``hopper_hop``; build one with
``make_task(name, **overrides)``.
"""

from .cartpole_swingup import CartPoleSwingUpTask, cartpole_swingup
from .hopper_hop import HopperHopTask, hopper_hop
from .kuka_pick_place import KukaPickPlaceTask, kuka_pick_place
from .kuka_reach import KukaReachTask, kuka3_reach, kuka5_reach, kuka7_reach, kuka_reach
from .registry import TASKS, make_task, register
from .task import BulletInfo, Task

__all__ = [
    "TASKS",
    "BulletInfo",
    "CartPoleSwingUpTask",
    "HopperHopTask",
    "KukaPickPlaceTask",
    "KukaReachTask",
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
]
