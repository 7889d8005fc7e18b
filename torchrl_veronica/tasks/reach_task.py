"""The reaching task of any torque-controlled arm: reach and hold a goal joint configuration.

:class:`ReachTask` is the class of ``urdf_reach`` (any fixed-base arm from a URDF) and of the
KUKA presets (``kuka3_reach`` …, :class:`~torchrl_veronica.tasks.kuka_reach.KukaReachTask`).
"""

from __future__ import annotations

import torch

from .task import BulletInfo, Task, as_box, uniform_box


class ReachTask(Task):
    """Reach a goal joint configuration: ``x = [q, q̇]`` (``2n``), ``u = τ`` (``n``), goal
    ``q_goal`` (``n``), policy input ``[q, q̇, q_goal]`` (``3n``); ``x_goal = [q_goal, 0]``.

    Task error: distance (m) between the end effector (origin of ``ee_link``) at ``q`` and at
    ``q_goal`` (the model's forward kinematics). The cost tracks ``x_goal`` (paper eq. TO);
    with a running position weight of 100 (the recipes') it is "reach, then hold".
    """

    def __init__(self, *, kinematics, ee_link: str, q_box, qd_box, goal_box, nq: int, **kw) -> None:
        super().__init__(**kw)
        self.kinematics = kinematics
        self.ee_link = ee_link
        self.nq = nq
        self.q_box = as_box("initial position", *q_box, nq)
        self.qd_box = as_box("initial velocity", *qd_box, nq)
        self.goal_box = as_box("goal", *goal_box, nq)

    def _sample(self, n, generator):
        q = uniform_box(n, *self.q_box, generator)
        qd = uniform_box(n, *self.qd_box, generator)
        goal = uniform_box(n, *self.goal_box, generator)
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


def bullet_info(arm, **extra) -> BulletInfo:
    """The :class:`BulletInfo` of an arm with ``model``, ``urdf_path``, ``joint_indices`` and
    ``locked_positions`` (``{PyBullet joint index: position}``)."""
    return BulletInfo(
        model=arm.model,
        urdf_path=arm.urdf_path,
        joint_indices=tuple(int(j) for j in arm.joint_indices),
        locked_positions={int(k): float(v) for k, v in arm.locked_positions.items()},
        **extra,
    )


__all__ = ["ReachTask", "bullet_info"]
