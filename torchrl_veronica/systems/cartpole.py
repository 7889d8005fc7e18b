"""Cart-pole from pybullet_data ``cartpole.urdf`` (paper Sec. 4, swing-up)."""

from __future__ import annotations

import os

import pybullet_data

from .._utils import check_positive
from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel


class CartPole(RigidBodyDynamics):
    """Cart on a prismatic slider (force-controlled) carrying an unactuated revolute pole.

    ``x = [cart position, pole angle, cart velocity, pole angular velocity]`` (pole angle 0 =
    upright, the URDF's pole points up along +z), ``u = [cart force]`` in ``[−force_limit,
    force_limit]`` N. The URDF's slider effort limit (1000 N) is unrealistically large and its pole
    joint is continuous and undamped, so the control limit is set here instead. Joint damping is 0
    in the URDF.

    Args:
        dt: time step (s).
        force_limit: bound on the cart force (N).

    Attributes:
        urdf_path, joint_indices (PyBullet joint indices ``[0, 1]``), locked_positions (``{}``),
        ee_link (``"pole"``).
    """

    def __init__(self, dt: float = 0.02, force_limit: float = 20.0) -> None:
        force_limit = check_positive("force_limit", force_limit)
        path = os.path.join(pybullet_data.getDataPath(), "cartpole.urdf")
        model = RigidBodyModel.from_urdf(path)
        super().__init__(
            model,
            dt,
            control_low=[-force_limit],
            control_high=[force_limit],
            actuated_joints=["slider_to_cart"],
        )
        self.urdf_path = path
        self.force_limit = force_limit
        self.joint_indices = list(model.pybullet_joint_indices)
        self.locked_positions: dict[int, float] = {}
        self.ee_link = "pole"
