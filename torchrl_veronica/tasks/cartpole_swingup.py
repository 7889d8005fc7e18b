"""``cartpole_swingup``: swing the pybullet_data cart-pole up from hanging (paper Sec. 4)."""

from __future__ import annotations

import os
import re
import tempfile

import numpy as np
import pybullet_data
import scipy.linalg
import torch

from .._utils import atomic_write, check_positive
from ..systems import RigidBodyDynamics, RigidBodyModel, wrap_to_pi
from .registry import register
from .task import BulletInfo, Task, as_box, uniform_box

POLE_LENGTH = 1.0
"""Length (m) of the pole of ``cartpole.urdf`` (its tip is 1 m from the pivot)."""

POLE_MASS = 0.1
"""Mass (kg) of the pole of ``cartpole.urdf``."""

CART_MASS = 1.0
"""Mass (kg) of the cart of ``cartpole.urdf``."""


def swingup_urdf() -> str:
    """Path of pybullet_data's ``cartpole.urdf`` with the pole inertia of its 0.05 x 0.05 x 1 m box.

    The stock URDF gives the 0.1 kg pole a rotational inertia of 1 kg m² about its centre of
    mass (30x a solid box of that size), which makes it a flywheel: swinging it up would need
    a cart velocity change of about ``J θ̇ / (m l) ≈ 29`` m/s. The box value
    ``m (0.05² + 1²) / 12 = 0.00835`` kg m² restores a swing-up-able cart-pole (period 1.6 s).
    The file is written once to the temp directory (atomically) and reused.
    """
    src = os.path.join(pybullet_data.getDataPath(), "cartpole.urdf")
    with open(src) as f:
        text = f.read()
    side, m, L = 0.05, POLE_MASS, POLE_LENGTH
    ixx = m * (side**2 + L**2) / 12.0
    izz = m * (2 * side**2) / 12.0
    pole = re.search(r'<link name="pole">.*?</link>', text, flags=re.S)
    if pole is None:  # pragma: no cover - pybullet_data layout changed
        raise ValueError(f"no pole link in {src}")
    new_pole = re.sub(
        r"<inertia [^>]*/>",
        f'<inertia ixx="{ixx!r}" ixy="0.0" ixz="0.0" iyy="{ixx!r}" iyz="0.0" izz="{izz!r}"/>',
        pole.group(0),
    )
    text = text[: pole.start()] + new_pole + text[pole.end() :]
    path = os.path.join(tempfile.gettempdir(), "torchrl_veronica", "cartpole_swingup.urdf")
    current = None
    if os.path.exists(path):
        with open(path) as f:
            current = f.read()
    if current != text:
        atomic_write(path, lambda p: p.write_text(text))
    return path


class CartPoleSwingUpTask(Task):
    """Cart-pole swing-up: ``x = [x_cart, θ, ẋ_cart, θ̇]``, ``u = [cart force]`` (N).

    ``θ = 0`` is upright (the URDF pole points along +z), ``θ = π`` hanging; the state's angle is
    not wrapped. The goal is fixed (``goal_dim = 0``, goal tensors ``[n, 0]``): upright, cart at
    the origin, at rest, i.e. ``x_goal = 0``. The policy input is the state (``obs_dim = 4``),
    or with ``angle_features`` ``[x, cos θ, sin θ, ẋ, θ̇]`` (``obs_dim = 5``), periodic in θ, so a
    pole that comes round past upright is seen as what it is.

    Task error (metres): distance between the pole tip and its upright position above the
    origin, ``‖(x_cart + L sin θ, L cos θ) - (0, L)‖`` with ``L = 1 m``; 0 only at the goal,
    ``2 L`` hanging with the cart at 0. :meth:`reached` says whether a swing-up succeeded: the
    pole balanced at the end, wherever the cart is (the task error tells how far off it is).
    """

    #: A swing-up succeeded (:meth:`reached`) when the pole ends within this angle (rad, any
    #: revolution) of upright ...
    balance_angle: float = 0.2
    #: ... turning slower than this (rad/s): a pole that spins past upright has not succeeded.
    balance_rate: float = 1.0

    def __init__(self, *, init_low, init_high, angle_features: bool = False, **kw) -> None:
        super().__init__(**kw)
        self.init_low, self.init_high = as_box("initial state", init_low, init_high, 4)
        self.angle_features = bool(angle_features)
        self._lqr_gain: torch.Tensor | None = None

    @property
    def obs_dim(self) -> int:
        return 5 if self.angle_features else 4

    def observation(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``state`` (``[..., 4]``), or ``[x, cos θ, sin θ, ẋ, θ̇]`` with ``angle_features``."""
        if not self.angle_features:
            return super().observation(state, goal)
        self._check(state, goal)
        x, th, v, w = state.unbind(-1)
        return torch.stack([x, torch.cos(th), torch.sin(th), v, w], -1)

    def observation_layout(self) -> list[dict[str, str]]:
        layout = super().observation_layout()
        if not self.angle_features:
            return layout
        pole = layout[1]["joint"]
        trig = [
            {"name": f"{f}(q[{pole}])", "kind": f"{f}_q", "unit": "1", "joint": pole}
            for f in ("cos", "sin")
        ]
        return [layout[0], *trig, *layout[2:]]

    @property
    def measured_mask(self) -> torch.Tensor:
        """Every observation entry is measured state (``cos θ``, ``sin θ`` too)."""
        return torch.ones(self.obs_dim, dtype=torch.bool)

    def _upright_lqr_gain(self) -> torch.Tensor:
        """Discrete LQR gain ``[1, 4]`` of the model linearized upright (``Q``, ``R = 1e-2``)."""
        if self._lqr_gain is None:
            z = torch.zeros(1, 4, dtype=self.dtype)
            with torch.enable_grad():
                fx, fu = self.dynamics.linearize(z, torch.zeros(1, 1, dtype=self.dtype))
            A, B = fx[0].detach().double().numpy(), fu[0].detach().double().numpy()
            Q = self.Q.detach().double().numpy()
            R = np.array([[1e-2]])
            P = scipy.linalg.solve_discrete_are(A, B, Q, R)
            K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            self._lqr_gain = torch.as_tensor(K, dtype=self.dtype)
        return self._lqr_gain

    def initial_actions(self, state: torch.Tensor, goal_state=None) -> torch.Tensor:
        """Swing-up heuristic controls ``[B, T, 1]`` from ``state [B, 4]``: a DDP warm start.

        ``goal_state`` (``BoxDDP``'s ``warm_start`` signature) is ignored: the goal is upright.

        Energy pumping (Åström & Furuta 2000) with cart centring, ``ü = k_E E θ̇ cos θ − 3 x −
        ẋ`` (``E`` the pole energy relative to upright, ``k_E = 20``), force ``(M + m) ü``,
        switched to the upright LQR once ``cos θ > 0.7``; rolled out on the task's dynamics and
        clipped to the force limits. Only an initial guess: :class:`BoxDDP` then optimizes the
        task cost from it (from zero controls it needs ~2x the iterations and stops at worse
        local optima, see ``benchmarks/teacher_cartpole_iterations.py``).
        """
        state = torch.as_tensor(state).to(self.dtype)
        if state.ndim != 2 or state.shape[-1] != 4:
            raise ValueError(f"state must have shape [B, 4], got {tuple(state.shape)}")
        m, l_c, g = POLE_MASS, 0.5 * POLE_LENGTH, 9.81
        inertia = m * (0.05**2 + POLE_LENGTH**2) / 12.0 + m * l_c**2  # about the pivot
        K = self._upright_lqr_gain().to(state)
        low, high = self.control_low.to(state), self.control_high.to(state)
        x, us = state, []
        with torch.no_grad():
            for _ in range(self.horizon):
                xc, th, v, w = x.unbind(-1)
                energy = 0.5 * inertia * w * w + m * g * l_c * (torch.cos(th) - 1.0)
                accel = 20.0 * energy * w * torch.cos(th) - 3.0 * xc - v
                u_pump = (CART_MASS + m) * accel
                th_up = wrap_to_pi(th)
                u_lqr = -(torch.stack([xc, th_up, v, w], -1) @ K.T).squeeze(-1)
                u = torch.where(torch.cos(th) > 0.7, u_lqr, u_pump).unsqueeze(-1)
                u = torch.maximum(torch.minimum(u, high), low)
                us.append(u)
                x = self.dynamics.step(x, u)
        return torch.stack(us, 1)

    def _sample(self, n, generator):
        state = uniform_box(n, self.init_low, self.init_high, generator)
        return state, torch.zeros(n, 0, dtype=torch.float64)

    def goal_state(self, goal: torch.Tensor) -> torch.Tensor:
        if goal.shape[-1] != 0:
            raise ValueError(f"cartpole goal must have last dim 0, got shape {tuple(goal.shape)}")
        return goal.new_zeros(*goal.shape[:-1], self.state_dim)

    def reached(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``bool [...]``: the pole balanced, within :attr:`balance_angle` of upright (θ wrapped
        to [−π, π), so 2π is upright too) and turning slower than :attr:`balance_rate`."""
        self._check(state, goal)
        angle = wrap_to_pi(state[..., 1]).abs()
        return (angle <= self.balance_angle) & (state[..., 3].abs() <= self.balance_rate)

    def task_error(self, state: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        self._check(state, goal)
        x, th = state[..., 0], state[..., 1]
        dx = x + POLE_LENGTH * torch.sin(th)
        dz = POLE_LENGTH * (torch.cos(th) - 1.0)
        return torch.sqrt(dx * dx + dz * dz)


@register("cartpole_swingup")
def cartpole_swingup(
    *,
    horizon: int = 60,
    dt: float = 0.05,
    force_limit: float = 20.0,
    Q=(1.0, 10.0, 0.1, 0.1),
    R=1e-3,
    Qf=(100.0, 1000.0, 100.0, 100.0),
    init_low=(-0.5, torch.pi - 0.6, -0.5, -0.5),
    init_high=(0.5, torch.pi + 0.6, 0.5, 0.5),
    wrap_angle: bool = False,
) -> CartPoleSwingUpTask:
    """Cart-pole swing-up, ``T = 60`` steps of ``dt = 0.05`` s (3 s), ``|u| ≤ 20`` N.

    Initial states uniform in the box ``x_cart ∈ [-0.5, 0.5]`` m, ``θ ∈ [π - 0.6, π + 0.6]``
    rad (hanging, up to 34° off), ``ẋ_cart ∈ [-0.5, 0.5]`` m/s, ``θ̇ ∈ [-0.5, 0.5]`` rad/s.
    Weights (diagonal, state order ``[x, θ, ẋ, θ̇]``): ``Q = (1, 10, 0.1, 0.1)``,
    ``R = 1e-3``, ``Qf = (100, 1000, 100, 100)``: the strong terminal weight on angle and
    velocities makes the DDP end upright and at rest. Measured with ``BoxDDP`` (float64, 64
    sampled problems, 200 iterations max): every trajectory ends upright (``cos θ_T > 0.99``),
    median pole-tip error 3 cm, 90 % below 13 cm (mostly cart offset), cart within ±3.5 m.

    ``wrap_angle``: θ is treated as an angle on the circle. The cost's pole-angle residual is
    wrapped to ``[-π, π)`` (``periodic_state = (1,)``), so ``θ = 2π`` is as upright as ``θ = 0``
    and each start may swing up either way round, and the policy observes ``cos θ, sin θ``
    instead of θ (``angle_features``): with the wrapped cost but the raw θ as input, the policy
    sees two uprights 2π apart and spins off whenever it overshoots one (92 % unstable under
    the −0.05 kg mismatch on the validation starts, docs/reproduction.md §20). Default
    ``False``: the raw θ is tracked to 0, so every start swings up towards θ = 0; below
    θ0 ≈ 2.8 the optimum then changes strategy (first force +20 instead of −20 N), a jump a
    smooth policy blurs (docs/reproduction.md §19).

    The URDF is :func:`swingup_urdf` (pybullet_data's cart-pole with a physical pole inertia).
    """
    if not isinstance(wrap_angle, bool):
        raise ValueError(f"wrap_angle must be true or false, got {wrap_angle!r}")
    force_limit = check_positive("force_limit", force_limit)
    urdf = swingup_urdf()
    model = RigidBodyModel.from_urdf(urdf)
    dynamics = RigidBodyDynamics(
        model,
        check_positive("dt", dt),
        control_low=[-force_limit],
        control_high=[force_limit],
        actuated_joints=["slider_to_cart"],
    )
    bullet = BulletInfo(
        model=model,
        urdf_path=urdf,
        joint_indices=tuple(int(j) for j in model.pybullet_joint_indices),
        actuated=tuple(dynamics.actuated_joints),
    )
    return CartPoleSwingUpTask(
        name="cartpole_swingup",
        dynamics=dynamics,
        horizon=horizon,
        Q=Q,
        R=R,
        Qf=Qf,
        goal_dim=0,
        bullet=bullet,
        init_low=init_low,
        init_high=init_high,
        description=cartpole_swingup.__doc__,
        periodic_state=(1,) if wrap_angle else (),
        angle_features=wrap_angle,
    )
