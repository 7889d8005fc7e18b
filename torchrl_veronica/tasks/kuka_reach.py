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
from .registry import register
from .task import BulletInfo, Task, _as_box, _uniform

#: Default sampling boxes (rad, rad/s), per active joint.
POSITION_RANGE = 1.0
VELOCITY_RANGE = 0.2


def _diag(pos, vel, n: int, extra: int = 0) -> torch.Tensor:
    """``diag(pos·1_n, vel·1_n, 0_extra)`` (``pos``/``vel`` scalars or ``[n]`` vectors)."""
    pos = torch.as_tensor(pos, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    vel = torch.as_tensor(vel, dtype=torch.get_default_dtype()).reshape(-1).expand(n)
    return torch.diag(torch.cat([pos, vel, torch.zeros(extra)]))


class KukaReachTask(Task):
    """Reach a goal joint configuration: ``x = [q, q̇]`` (``2n``), ``u = τ`` (``n``), goal
    ``q_goal`` (``n``), policy input ``[q, q̇, q_goal]`` (``3n``); ``x_goal = [q_goal, 0]``.

    Task error: distance (m) between the end-effector (origin of ``lbr_iiwa_link_7``, the
    flange) at ``q`` and at ``q_goal`` (the model's forward kinematics).
    """

    def __init__(self, *, kinematics, ee_link: str, q_box, qd_box, goal_box, nq: int, **kw) -> None:
        super().__init__(**kw)
        self.kinematics = kinematics
        self.ee_link = ee_link
        self.nq = nq
        self.q_box = _as_box("initial position", *q_box, nq)
        self.qd_box = _as_box("initial velocity", *qd_box, nq)
        self.goal_box = _as_box("goal", *goal_box, nq)

    def _sample(self, n, generator):
        q = _uniform(n, *self.q_box, generator)
        qd = _uniform(n, *self.qd_box, generator)
        goal = _uniform(n, *self.goal_box, generator)
        return torch.cat([q, qd], -1), goal

    def goal_layout(self) -> list[dict[str, str]]:
        """The goal joint positions ``q_goal`` (rad), one per active joint."""
        names = self.bullet.model.joint_names[: self.nq]
        return [{"name": f"q_goal[{j}]", "kind": "goal", "unit": "rad", "joint": j} for j in names]

    def goal_state(self, goal: torch.Tensor) -> torch.Tensor:
        if goal.shape[-1] != self.goal_dim:
            raise ValueError(f"goal must have last dim {self.goal_dim}, got {tuple(goal.shape)}")
        zeros = goal.new_zeros(*goal.shape[:-1], self.state_dim - self.nq)
        return torch.cat([goal, zeros], -1)

    def initial_actions(
        self, state: torch.Tensor, goal_state: torch.Tensor, *, kp: float = 30.0, kd: float = 8.0
    ) -> torch.Tensor:
        """Computed-torque PD controls ``[B, T, n]`` towards ``goal_state``: a DDP warm start.

        ``τ = g(q) + H(q) (k_p (q_goal − q) − k_d q̇)`` on the nominal (free-arm) model, clipped
        to the torque limits and rolled out on the task's dynamics. Only an initial guess
        (``BoxDDP(warm_start=task.initial_actions)``): from zero torques the light wrist joints
        of ``kuka5_reach`` can stay spinning; from this guess DDP converged in 5-6 iterations on
        the problems measured (``benchmarks/teacher_kuka5_warm_start.py``).
        """
        state = torch.as_tensor(state).to(self.dtype)
        if state.ndim != 2 or state.shape[-1] != self.state_dim:
            raise ValueError(
                f"state must have shape [B, {self.state_dim}], got {tuple(state.shape)}"
            )
        if goal_state is None or tuple(goal_state.shape) != tuple(state.shape):
            raise ValueError(
                f"goal_state must have shape {tuple(state.shape)}, got "
                f"{None if goal_state is None else tuple(goal_state.shape)}"
            )
        n = self.nq
        q_goal = goal_state[:, :n].to(state)
        low, high = self.control_low.to(state), self.control_high.to(state)
        x, us = state, []
        with torch.no_grad():
            for _ in range(self.horizon):
                q, qd = x[:, :n], x[:, n : 2 * n]
                acc = kp * (q_goal - q) - kd * qd
                g, H = self._gravity_and_mass(x, q)
                tau = g + (H @ acc.unsqueeze(-1))[..., 0]
                u = torch.maximum(torch.minimum(tau, high), low)
                us.append(u)
                x = self.dynamics.step(x, u)
        return torch.stack(us, 1)

    def _gravity_and_mass(self, x: torch.Tensor, q: torch.Tensor):
        """Gravity torques ``g(q)`` and mass matrix ``H(q)`` of the arm the state ``x`` moves."""
        return self.kinematics.gravity_torques(q), self.kinematics.mass_matrix(q)

    def end_effector(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector position ``[..., 3]`` (m) at joint positions ``q [..., n]``."""
        return self.kinematics.link_position(q, self.ee_link)

    def task_error(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        self._check(state, goal)
        goal = goal.to(state)
        diff = self.end_effector(state[..., : self.nq]) - self.end_effector(goal)
        return torch.linalg.vector_norm(diff, dim=-1)


def _bullet_info(arm: KukaIiwa, **extra) -> BulletInfo:
    return BulletInfo(
        model=arm.model,
        urdf_path=arm.urdf_path,
        joint_indices=tuple(int(j) for j in arm.joint_indices),
        locked_positions={int(k): float(v) for k, v in arm.locked_positions.items()},
        **extra,
    )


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
        Q=_diag(position_weight, velocity_weight, n),
        R=control_weight,
        Qf=_diag(terminal_position_weight, terminal_velocity_weight, n),
        goal_dim=n,
        bullet=_bullet_info(arm),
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
