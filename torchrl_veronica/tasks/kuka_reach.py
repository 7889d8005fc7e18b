"""``kuka3_reach``, ``kuka5_reach``, ``kuka7_reach``: reach a goal configuration (paper Sec. 4).

The KUKA iiwa (pybullet_data ``kuka_iiwa/model.urdf``) with 3 (joints 2, 4, 6: a planar arm),
5 (joints 1, 2, 4, 5, 6) or 7 active joints, torque-controlled within the URDF effort limits
(±300 N m); inactive joints are locked at 0.
"""

from __future__ import annotations

from functools import partial

import torch

from .._utils import check_positive
from ..systems import KukaIiwa
from .reach_task import ReachTask, bullet_info
from .registry import register

#: Default sampling boxes (rad, rad/s), per active joint.
POSITION_RANGE = 1.0
VELOCITY_RANGE = 0.2


def joint_weights(pos, vel, n: int, extra: int = 0) -> torch.Tensor:
    """``diag(pos·1_n, vel·1_n, 0_extra)`` (``pos``/``vel`` scalars or ``[n]`` vectors)."""
    pos = torch.as_tensor(pos, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    vel = torch.as_tensor(vel, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    return torch.diag(torch.cat([pos, vel, torch.zeros(extra)]))


class KukaReachTask(ReachTask):
    """KUKA reaching (:class:`ReachTask` on the iiwa, the end effector ``lbr_iiwa_link_7``,
    the flange): ``x = [q, q̇]`` (``2n``), ``u = τ`` (``n``), goal ``q_goal`` (``n``)."""


def kuka_reach(
    dof: int,
    *,
    horizon: int,
    dt: float = 0.01,
    position_weight=1.0,
    velocity_weight=0.1,
    control_weight=1e-4,
    terminal_position_weight=1e4,
    terminal_velocity_weight=100.0,
    joint_damping=None,
    position_range: float = POSITION_RANGE,
    velocity_range: float = VELOCITY_RANGE,
    goal_range: float = POSITION_RANGE,
    torque_limits="urdf",
) -> KukaReachTask:
    """KUKA reaching with ``dof`` active joints, ``dt = 0.01`` s.

    Registered as ``kuka3_reach`` (``T = 300``, 3 s, policy input 9), ``kuka5_reach``
    (``T = 300``, input 15) and ``kuka7_reach`` (``T = 200``, 2 s, input 21).

    Sampling (per active joint, independent): initial positions uniform in
    ``[-position_range, position_range] = [-1, 1]`` rad, initial velocities in
    ``[-velocity_range, velocity_range] = [-0.2, 0.2]`` rad/s, goal configurations in
    ``[-goal_range, goal_range] = [-1, 1]`` rad independent of the start (up to 2 rad of
    travel per joint), all well inside the joint limits (±2.09 / ±2.97 rad).

    Weights: ``Q = diag(1·I, 0.1·I)``, ``R = 1e-4·I`` (torques in N m),
    ``Qf = diag(1e4·I, 100·I)``: the strong terminal weight on position and velocity makes
    the DDP end at rest on the goal; the stage velocity weight keeps joint speeds moderate.
    Measured with ``BoxDDP`` (float64, 16 sampled kuka3 problems): all converged in ~12
    iterations, final end-effector error 0.4-0.7 mm, joint speeds below 5 rad/s, positions
    within ±0.96 rad (far from the joint limits); kuka7 (4 problems): all converged, error
    below 0.5 mm. kuka5 is harder for a zero-initialised DDP: its initial free fall spins the
    light wrist joints (5, 6) and 2 of 4 problems stayed in that basin after 100 iterations
    (the others reached < 1 cm); warm-start or iterate longer there.

    ``torque_limits``: ``"urdf"`` (default, ±300 N m on every joint), ``"iiwa14"`` (the real
    iiwa 14's 320 / 320 / 176 / 176 / 110 / 40 / 40 N m on joints 1 … 7,
    :data:`~torchrl_veronica.systems.kuka.IIWA14_TORQUE_LIMITS`) or ``dof`` numbers.

    Joint 7 drives a 0.001 kg m² flange: with the URDF damping (0.5) the explicit Euler step
    (model and PyBullet alike) is unstable above ``dt ≈ 0.0036`` s, so ``kuka7_reach`` lowers
    joint 7's damping to 0.05 (stable below ~0.036 s), in the model and in the simulator.
    """
    arm = KukaIiwa(
        dof,
        dt=check_positive("dt", dt),
        joint_damping=joint_damping,
        torque_limits=torque_limits,
    )
    n = dof
    return KukaReachTask(
        name=f"kuka{dof}_reach",
        dynamics=arm,
        horizon=horizon,
        Q=joint_weights(position_weight, velocity_weight, n),
        R=control_weight,
        Qf=joint_weights(terminal_position_weight, terminal_velocity_weight, n),
        goal_dim=n,
        bullet=bullet_info(arm),
        kinematics=arm.model,
        ee_link=arm.ee_link,
        nq=n,
        q_box=(-position_range, position_range),
        qd_box=(-velocity_range, velocity_range),
        goal_box=(-goal_range, goal_range),
        description=f"kuka{dof}_reach: " + (kuka_reach.__doc__ or ""),
    )


KUKA7_JOINT_DAMPING = (0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.05)
"""kuka7_reach joint damping: the URDF's 0.5, but 0.05 on joint 7 (see :func:`kuka_reach`)."""

kuka3_reach = register("kuka3_reach")(partial(kuka_reach, 3, horizon=300))
kuka5_reach = register("kuka5_reach")(partial(kuka_reach, 5, horizon=300))
kuka7_reach = register("kuka7_reach")(
    partial(kuka_reach, 7, horizon=200, joint_damping=KUKA7_JOINT_DAMPING)
)
