"""``kuka_pick_place``: 3-DOF reaching with or without a grasped 5 kg object (paper Sec. 4)."""

from __future__ import annotations

import torch

from .._utils import check_nonnegative, check_positive
from ..systems import GraspSwitchedDynamics, KukaIiwa
from .kuka_reach import POSITION_RANGE, VELOCITY_RANGE, KukaReachTask, joint_weights
from .reach_task import bullet_info
from .registry import register


class KukaPickPlaceTask(KukaReachTask):
    """Planar KUKA reaching whose dynamics switch on a grasp flag (multi-modal dynamics).

    ``x = [q (3), q̇ (3), flag]``: with ``flag = 1`` a point mass (``payload_mass``, 5 kg) is
    rigidly held at the flange, with ``flag = 0`` the arm moves free
    (:class:`~torchrl_veronica.systems.GraspSwitchedDynamics`); the flag never changes within
    a trajectory. Policy input ``[q, q̇, q_goal, flag]`` (10 = the kuka3 input + the flag);
    only ``q``, ``q̇`` are measured (sensor noise never touches the goal or the flag).
    """

    def __init__(self, *, grasp_probability: float, **kw) -> None:
        super().__init__(**kw)
        self.grasp_probability = float(grasp_probability)

    def _gravity_and_mass(self, x: torch.Tensor, q: torch.Tensor):
        """Per-sample ``g(q)``, ``H(q)``: the loaded arm where the flag is set, else the free."""
        free, loaded = self.dynamics.free.model, self.dynamics.loaded.model
        held = (x[:, -1] >= 0.5).unsqueeze(-1)
        g = torch.where(held, loaded.gravity_torques(q), free.gravity_torques(q))
        H = torch.where(held.unsqueeze(-1), loaded.mass_matrix(q), free.mass_matrix(q))
        return g, H

    def _sample(self, n, generator):
        state, goal = super()._sample(n, generator)
        u = torch.rand(n, 1, generator=generator, dtype=torch.float64)
        flag = (u < self.grasp_probability).to(torch.float64)
        return torch.cat([state, flag], -1), goal

    @property
    def obs_dim(self) -> int:
        return self.state_dim + self.goal_dim

    def observation(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        self._check(state, goal)
        goal = goal.to(state).expand(*state.shape[:-1], self.goal_dim)
        n2 = 2 * self.nq
        return torch.cat([state[..., :n2], goal, state[..., n2:]], dim=-1)

    def state_layout(self) -> list[dict[str, str]]:
        """``[q, q̇, flag]``: the grasp flag (1: the payload is held) last."""
        return [*self.joint_state_layout(), {"name": "grasp_flag", "kind": "flag", "unit": "1"}]

    def observation_layout(self) -> list[dict[str, str]]:
        """``[q, q̇, q_goal, flag]``, as :meth:`observation`."""
        *joints, flag = self.state_layout()
        return [*joints, *self.goal_layout(), flag]

    @property
    def measured_mask(self) -> torch.Tensor:
        mask = torch.zeros(self.obs_dim, dtype=torch.bool)
        mask[: 2 * self.nq] = True
        return mask

    @property
    def state_measured_mask(self) -> torch.Tensor:
        mask = torch.zeros(self.state_dim, dtype=torch.bool)
        mask[: 2 * self.nq] = True
        return mask


@register("kuka_pick_place")
def kuka_pick_place(
    *,
    horizon: int = 300,
    dt: float = 0.01,
    payload_mass: float = 5.0,
    grasp_probability: float = 0.5,
    position_weight=1.0,
    velocity_weight=0.1,
    control_weight=1e-4,
    terminal_position_weight=1e4,
    terminal_velocity_weight=100.0,
    position_range: float = POSITION_RANGE,
    velocity_range: float = VELOCITY_RANGE,
    goal_range: float = POSITION_RANGE,
    torque_limits="urdf",
) -> KukaPickPlaceTask:
    """Pick-and-place: ``kuka3_reach`` (same ``T = 300``, ``dt = 0.01`` s, sampling boxes and
    weights; the flag has zero weight) plus a grasp flag drawn per trajectory, 1 with
    probability ``grasp_probability = 0.5``, switching on a ``payload_mass = 5`` kg point mass
    at the flange. ``torque_limits``: ``"urdf"`` (±300 N m), ``"iiwa14"`` (the real robot's
    320 / 176 / 40 N m on joints 2 / 4 / 6) or three numbers.
    """
    payload_mass = check_nonnegative("payload_mass", payload_mass)
    if not 0.0 <= float(grasp_probability) <= 1.0:
        raise ValueError(f"grasp_probability must be in [0, 1], got {grasp_probability!r}")
    dt = check_positive("dt", dt)
    free = KukaIiwa(3, dt=dt, torque_limits=torque_limits)
    loaded = KukaIiwa(3, payload_mass=payload_mass, dt=dt, torque_limits=torque_limits)
    n = 3
    bullet = bullet_info(loaded, flag_index=2 * n)
    return KukaPickPlaceTask(
        name="kuka_pick_place",
        dynamics=GraspSwitchedDynamics(free, loaded),
        horizon=horizon,
        Q=joint_weights(position_weight, velocity_weight, n, extra=1),
        R=control_weight,
        Qf=joint_weights(terminal_position_weight, terminal_velocity_weight, n, extra=1),
        goal_dim=n,
        bullet=bullet,
        kinematics=free.model,
        ee_link=free.ee_link,
        nq=n,
        q_box=(-position_range, position_range),
        qd_box=(-velocity_range, velocity_range),
        goal_box=(-goal_range, goal_range),
        grasp_probability=grasp_probability,
        description=kuka_pick_place.__doc__,
    )
