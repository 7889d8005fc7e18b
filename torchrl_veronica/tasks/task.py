"""The ``Task`` bundle: dynamics, quadratic cost, horizon, samplers, observation and task error.

A task is the trajectory optimisation problem of the paper (eq. TO / eq. 1): minimise
``sum_t l(x_t, u_t) + l_f(x_T)`` subject to ``x_{t+1} = f(x_t, u_t)`` and the control box, with
the quadratic costs ``l(x, u) = x̂ᵀ Q x̂ + uᵀ R u`` and ``l_f(x) = x̂ᵀ Q_f x̂`` where
``x̂ = x - x_goal``. Family subclasses (cart-pole, KUKA reaching, pick-and-place) add the
sampler of initial conditions and goals, the policy observation and the task error.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from ..keys import GOAL, STATE
from ..systems import Dynamics, RigidBodyModel
from ..systems.angles import check_periodic_indices, goal_residual


@dataclass(frozen=True)
class BulletInfo:
    """What :class:`~torchrl_veronica.envs.BulletTaskEnv` needs to build the task in PyBullet.

    Attributes:
        model: the rigid-body model the simulator URDF is written from
            (:func:`~torchrl_veronica.systems.write_simulator_urdf`: locked joints fixed, joint
            damping, payload link); for pick-and-place the payload-carrying model.
        urdf_path: source URDF of the robot.
        joint_indices: PyBullet joint indices of the active joints, in state order.
        locked_positions: ``{pybullet joint index: position}`` of the joints held fixed.
        actuated: positions in ``joint_indices`` of the joints receiving the control ``u``, in
            control order (``None``: all; the others get no torque, e.g. the cart-pole's pole).
        flag_index: index of the grasp flag in the state (``None``: no flag); the payload of
            ``model`` is simulated only while the flag is 1.
        ground_friction: ``None`` (default): no ground, collisions off; a number: a ground
            plane (pybullet_data ``plane.urdf``) that the robot's collision shapes touch, with
            this Coulomb friction on it and on every robot link (the hopper).
        substeps: simulator steps of ``dt / substeps`` per env step, the control held (the
            model's sub-steps, e.g. the hopper's 4).
    """

    model: RigidBodyModel
    urdf_path: str
    joint_indices: tuple[int, ...]
    locked_positions: Mapping[int, float] = field(default_factory=dict)
    actuated: tuple[int, ...] | None = None
    flag_index: int | None = None
    ground_friction: float | None = None
    substeps: int = 1

    def __post_init__(self) -> None:
        if (
            isinstance(self.substeps, bool)
            or int(self.substeps) != self.substeps
            or (self.substeps < 1)
        ):
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        if self.ground_friction is not None and not float(self.ground_friction) >= 0.0:
            raise ValueError(f"ground_friction must be >= 0 or None, got {self.ground_friction!r}")

    @property
    def payload_mass(self) -> float:
        """Mass (kg) of the payload point mass (0: none)."""
        return float(self.model.payload_mass)


def uniform_box(
    n: int, low: torch.Tensor, high: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """``n`` samples uniform in the box ``[low, high]`` (CPU, float64), shape ``[n, d]``."""
    low = torch.as_tensor(low, dtype=torch.float64).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float64).reshape(-1)
    u = torch.rand(n, low.numel(), generator=generator, dtype=torch.float64)
    return low + (high - low) * u


def as_box(name: str, low, high, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Broadcast a sampling box to ``[dim]`` and check ``low <= high``."""
    lo = torch.as_tensor(low, dtype=torch.float64).reshape(-1)
    hi = torch.as_tensor(high, dtype=torch.float64).reshape(-1)
    if lo.numel() not in (1, dim) or hi.numel() not in (1, dim):
        raise ValueError(
            f"{name}: low/high must be scalars or have {dim} entries, "
            f"got {lo.numel()} and {hi.numel()}"
        )
    lo, hi = lo.expand(dim).clone(), hi.expand(dim).clone()
    if bool((lo > hi).any()):
        raise ValueError(f"{name}: low must be <= high, got {lo.tolist()} > {hi.tolist()}")
    return lo, hi


def _as_weight(name: str, value, dim: int) -> torch.Tensor:
    """A cost weight as a symmetric PSD ``[dim, dim]`` matrix (scalar or vector: diagonal)."""
    w = torch.as_tensor(value, dtype=torch.get_default_dtype())
    if w.ndim <= 1 and w.numel() in (1, dim):
        w = torch.diag(w.reshape(-1).expand(dim).clone())
    if w.shape != (dim, dim):
        raise ValueError(
            f"{name} must be a scalar, a [{dim}] vector or a [{dim}, {dim}] matrix, "
            f"got shape {tuple(w.shape)}"
        )
    if not torch.allclose(w, w.T):
        raise ValueError(f"{name} must be symmetric")
    if bool((torch.linalg.eigvalsh(w.double()) < -1e-10).any()):
        raise ValueError(f"{name} must be positive semi-definite")
    return w


@dataclass(eq=False)
class Task:
    """A trajectory optimisation task (paper eq. TO) with its sampler, observation and error.

    Subclasses implement :meth:`_sample`, :meth:`goal_state` and :meth:`task_error`; the
    default observation is ``state ⊕ goal`` with the whole state measured.

    Attributes:
        name: registry name.
        dynamics: the discrete-time model ``x_{t+1} = f(x_t, u_t)``.
        horizon: number of control steps ``T``.
        Q, R, Qf: stage state, control and terminal weights (``[nx,nx]``, ``[nu,nu]``, ``[nx,nx]``).
        goal_dim: size ``ng`` of the goal (0: fixed goal).
        bullet: what the PyBullet env needs (:class:`BulletInfo`).
        description: human-readable summary (sampling ranges, units).
        periodic_state: state indices of angles whose goal residual is wrapped to ``[-π, π)``
            in the cost (:func:`~torchrl_veronica.systems.angles.goal_residual`); the teacher's
            :class:`~torchrl_veronica.teacher.QuadraticCost` gets the same. Default: none.
    """

    name: str
    dynamics: Dynamics
    horizon: int
    Q: torch.Tensor
    R: torch.Tensor
    Qf: torch.Tensor
    goal_dim: int
    bullet: BulletInfo
    description: str = ""
    periodic_state: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon!r}")
        self.horizon = int(self.horizon)
        self.Q = _as_weight("Q", self.Q, self.state_dim)
        self.R = _as_weight("R", self.R, self.control_dim)
        self.Qf = _as_weight("Qf", self.Qf, self.state_dim)
        if int(self.goal_dim) < 0:
            raise ValueError(f"goal_dim must be >= 0, got {self.goal_dim!r}")
        self.periodic_state = check_periodic_indices(self.periodic_state, self.state_dim)

    # ----------------------------------------------------------------- sizes & limits
    @property
    def dt(self) -> float:
        return self.dynamics.dt

    @property
    def state_dim(self) -> int:
        return self.dynamics.state_dim

    @property
    def control_dim(self) -> int:
        return self.dynamics.control_dim

    @property
    def obs_dim(self) -> int:
        return self.state_dim + self.goal_dim

    @property
    def control_low(self) -> torch.Tensor:
        return self.dynamics.control_low

    @property
    def control_high(self) -> torch.Tensor:
        return self.dynamics.control_high

    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of the dynamics (samples and observations use it)."""
        return self.dynamics.control_low.dtype

    @property
    def device(self) -> torch.device:
        return self.dynamics.control_low.device

    # ----------------------------------------------------------------- sampling
    def sample(self, n: int, *, generator: torch.Generator | None = None) -> TensorDict:
        """``n`` initial conditions: TensorDict[n] with ``"state" [n, nx]`` and ``"goal" [n, ng]``.

        ``generator`` is a CPU ``torch.Generator`` (``None``: torch's global RNG).
        """
        if int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        state, goal = self._sample(int(n), generator)
        kw = {"dtype": self.dtype, "device": self.device}
        return TensorDict(
            {STATE: state.to(**kw), GOAL: goal.to(**kw).reshape(int(n), self.goal_dim)},
            batch_size=[int(n)],
            device=self.device,
        )

    def _sample(self, n: int, generator: torch.Generator | None):
        raise NotImplementedError

    # ----------------------------------------------------------------- goal, observation
    def goal_state(self, goal: torch.Tensor) -> torch.Tensor:
        """The state ``x_goal [..., nx]`` the quadratic cost tracks."""
        raise NotImplementedError

    def observation(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Policy input ``[..., obs_dim]`` (default: ``state ⊕ goal``)."""
        self._check(state, goal)
        goal = goal.to(state).expand(*state.shape[:-1], self.goal_dim)
        return torch.cat([state, goal], dim=-1)

    def observation_layout(self) -> list[dict[str, str]]:
        """What each observation entry is, in order: ``{"name", "kind", "unit"}`` (and
        ``"joint"`` for joint entries), ``kind`` one of ``q``, ``qd`` (joint position and
        velocity), ``cos_q``, ``sin_q`` (of a joint position), ``goal``, ``flag``; for a policy's
        users (``veronica export`` writes it).

        Default: :meth:`state_layout` ⊕ :meth:`goal_layout`, as :meth:`observation`.

        Examples:
            >>> from torchrl_veronica.tasks import make_task
            >>> [e["name"] for e in make_task("cartpole_swingup").observation_layout()]
            ['q[slider_to_cart]', 'q[cart_to_pole]', 'qd[slider_to_cart]', 'qd[cart_to_pole]']
        """
        return [*self.state_layout(), *self.goal_layout()]

    def state_layout(self) -> list[dict[str, str]]:
        """The state entries (default: :meth:`joint_state_layout`, the whole state)."""
        if self.state_dim != 2 * self.bullet.model.nq:
            raise NotImplementedError(
                f"task {self.name!r}: state of {self.state_dim} entries is not [q, qd] of the "
                f"model's {self.bullet.model.nq} joints; override state_layout"
            )
        return self.joint_state_layout()

    def joint_state_layout(self) -> list[dict[str, str]]:
        """``[q, q̇]`` of the model's joints (``bullet.model``): rad or m, rad/s or m/s."""
        model = self.bullet.model
        out = []
        for kind, rate in (("q", ""), ("qd", "/s")):
            for joint, jtype in zip(model.joint_names, model.joint_types, strict=True):
                unit = ("m" if jtype == "prismatic" else "rad") + rate
                out.append({"name": f"{kind}[{joint}]", "kind": kind, "unit": unit, "joint": joint})
        return out

    def goal_layout(self) -> list[dict[str, str]]:
        """The goal entries of the observation (default: ``goal[i]``, unit unknown)."""
        return [{"name": f"goal[{i}]", "kind": "goal", "unit": "?"} for i in range(self.goal_dim)]

    def action_layout(self) -> list[dict[str, str]]:
        """What each control entry is: ``{"name", "joint", "unit"}`` (N m or N)."""
        model, act = self.bullet.model, self.bullet.actuated
        joints = range(model.nq) if act is None else act
        return [
            {
                "name": f"tau[{model.joint_names[j]}]",
                "joint": model.joint_names[j],
                "unit": "N" if model.joint_types[j] == "prismatic" else "N m",
            }
            for j in joints
        ]

    @property
    def measured_mask(self) -> torch.Tensor:
        """``bool [obs_dim]``: observation entries that are measured state (sensor noise)."""
        return torch.cat([self.state_measured_mask, torch.zeros(self.goal_dim, dtype=torch.bool)])

    @property
    def state_measured_mask(self) -> torch.Tensor:
        """``bool [nx]``: physical state entries (``q``, ``q̇``), i.e. not task flags.

        Transition noise perturbs only these entries.
        """
        return torch.ones(self.state_dim, dtype=torch.bool)

    # ----------------------------------------------------------------- costs & error
    def stage_cost(self, x: torch.Tensor, u: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``x̂ᵀ Q x̂ + uᵀ R u`` with ``x̂ = x - x_goal`` (paper eq. TO), shape ``[...]``.

        Entries in :attr:`periodic_state` of ``x̂`` are wrapped to ``[-π, π)``.
        """
        self._check(x, goal)
        if u.shape[-1] != self.control_dim:
            raise ValueError(f"u must have last dim {self.control_dim}, got shape {tuple(u.shape)}")
        xh = goal_residual(x, self.goal_state(goal.to(x)), self.periodic_state)
        Q, R = self.Q.to(x), self.R.to(u)
        return ((xh @ Q) * xh).sum(-1) + ((u @ R) * u).sum(-1)

    def terminal_cost(self, x: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``x̂ᵀ Q_f x̂`` with ``x̂ = x - x_goal``, shape ``[...]``."""
        self._check(x, goal)
        xh = goal_residual(x, self.goal_state(goal.to(x)), self.periodic_state)
        return ((xh @ self.Qf.to(x)) * xh).sum(-1)

    def task_error(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Task-specific error ``[...]`` (e.g. end-effector distance in metres)."""
        raise NotImplementedError

    # ----------------------------------------------------------------- helpers
    def _check(self, state: torch.Tensor, goal: torch.Tensor) -> None:
        if state.shape[-1] != self.state_dim:
            raise ValueError(
                f"state must have last dim {self.state_dim} for task {self.name!r}, "
                f"got shape {tuple(state.shape)}"
            )
        if goal.shape[-1] != self.goal_dim:
            raise ValueError(
                f"goal must have last dim {self.goal_dim} for task {self.name!r}, "
                f"got shape {tuple(goal.shape)}"
            )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, nx={self.state_dim}, "
            f"nu={self.control_dim}, ng={self.goal_dim}, obs_dim={self.obs_dim}, "
            f"T={self.horizon}, dt={self.dt})"
        )


__all__ = ["BulletInfo", "Task"]
