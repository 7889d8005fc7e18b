"""Discrete-time rigid-body dynamics ``x' = f(x, u)`` integrated exactly as PyBullet integrates.

``x = [q, q̇]``, ``u`` = torques/forces of the actuated joints (paper eq. TO, Appendix A):
semi-implicit (symplectic) Euler, ``q̇' = q̇ + dt q̈(q, q̇, B u)``, ``q' = q + dt q̇'``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from .cholesky import spd_solve
from .crba import forward_dynamics
from .dynamics import Dynamics
from .rigid_body_model import RigidBodyModel
from .rnea_derivatives import forward_dynamics_derivatives


class RigidBodyDynamics(Dynamics):
    """The ``Dynamics`` protocol over a :class:`RigidBodyModel`.

    Args:
        model: the rigid-body tree (its ``nq`` active joints are the configuration).
        dt: time step (s), the simulator's ``fixedTimeStep``.
        control_low, control_high: ``[nu]`` control bounds; default ``∓`` the URDF effort limits
            of the actuated joints (``±inf`` where the URDF has none).
        actuated_joints: joints that receive ``u`` (names or indices into ``model.joint_names``);
            default all. Unactuated joints get zero torque (e.g. the cart-pole's pole).
        linearize_method: ``"analytic"`` (default: analytic RNEA derivatives, then the exact
            chain rule through the Cholesky solve and the Euler step) or ``"autodiff"``
            (``vmap(jacrev(step))`` of the base class).

    Examples:
        >>> import os, pybullet_data
        >>> path = os.path.join(pybullet_data.getDataPath(), "cartpole.urdf")
        >>> dyn = RigidBodyDynamics(RigidBodyModel.from_urdf(path), 0.02, actuated_joints=[0],
        ...                         control_low=[-20.0], control_high=[20.0])
        >>> dyn.state_dim, dyn.control_dim
        (4, 1)
        >>> dyn.step(torch.zeros(8, 4), torch.ones(8, 1)).shape
        torch.Size([8, 4])
    """

    def __init__(
        self,
        model: RigidBodyModel,
        dt: float,
        *,
        control_low: Sequence[float] | torch.Tensor | None = None,
        control_high: Sequence[float] | torch.Tensor | None = None,
        actuated_joints: Sequence[str | int] | None = None,
        linearize_method: str = "analytic",
    ) -> None:
        if not isinstance(model, RigidBodyModel):
            raise ValueError(f"model must be a RigidBodyModel, got {type(model).__name__}")
        if linearize_method not in ("analytic", "autodiff"):
            raise ValueError(
                f"linearize_method must be 'analytic' or 'autodiff', got {linearize_method!r}"
            )
        nq = model.nq
        if actuated_joints is None:
            act = list(range(nq))
        else:
            act = []
            for j in actuated_joints:
                if isinstance(j, str):
                    if j not in model.joint_names:
                        raise ValueError(
                            f"actuated joint {j!r} is not an active joint; choose from "
                            f"{model.joint_names}"
                        )
                    act.append(model.joint_names.index(j))
                else:
                    if not 0 <= int(j) < nq:
                        raise ValueError(f"actuated joint index {j} out of range [0, {nq})")
                    act.append(int(j))
            if len(set(act)) != len(act) or not act:
                raise ValueError(
                    f"actuated_joints must be distinct and non-empty, got {actuated_joints!r}"
                )
        effort = model.effort_limits[act].detach().cpu().double()
        low = -effort if control_low is None else control_low
        high = effort if control_high is None else control_high
        super().__init__(
            state_dim=2 * nq, control_dim=len(act), dt=dt, control_low=low, control_high=high
        )
        if not math.isfinite(self.dt):
            raise ValueError(f"dt must be finite, got {dt!r}")
        self.model = model
        self.nq = nq
        self.actuated_joints = act
        sel = torch.zeros(nq, len(act), dtype=torch.float64)
        sel[act, torch.arange(len(act))] = 1.0
        self.register_buffer("actuation", sel.to(torch.get_default_dtype()))
        self._actuation_master = sel
        self._all_actuated = act == list(range(nq))
        self._actuation_cache: dict = {}
        self.linearize_method = linearize_method
        #: samples per analytic-linearize chunk (bounds the temporaries at ~0.5 GB in float32)
        self.linearize_chunk = 16384
        #: compute the analytic Jacobians in this dtype (e.g. ``torch.float64`` for float32
        #: inputs: the world-frame pass loses ~2 more digits than the step in float32, relative
        #: Jacobian errors ~3e-4 on kuka7 vs ~2e-6; about 2x slower); ``None`` = input dtype
        self.linearize_dtype: torch.dtype | None = None

    def joint_torques(self, u: torch.Tensor) -> torch.Tensor:
        """``τ = B u`` ``[..., nq]`` (the selection of actuated joints)."""
        if len(self.actuated_joints) == self.nq and self.actuated_joints == list(range(self.nq)):
            return u
        return u @ self.actuation.to(u).transpose(0, 1)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One semi-implicit Euler step of ``dt``: ``q̇' = q̇ + dt q̈``, ``q' = q + dt q̇'``."""
        self.check_inputs(x, u)
        nq, model = self.nq, self.model
        batch = x.shape[:-1]
        xf = x.reshape(-1, self.state_dim)
        xc = xf.transpose(0, 1).contiguous()  # [nx, N] component-major
        uc = u.reshape(-1, self.control_dim).transpose(0, 1)
        prm = model.tree.constants(xc)
        if self._all_actuated:
            tau = uc
        else:  # B u, [nq, N]
            tau = torch.matmul(self._actuation_for(xc), uc)
        qdd = forward_dynamics(model.tree, xc[:nq], xc[nq:], tau, prm)  # [N, nq]
        qd_next = torch.add(xf[:, nq:], qdd, alpha=self.dt)
        q_next = torch.add(xf[:, :nq], qd_next, alpha=self.dt)
        return torch.cat([q_next, qd_next], -1).reshape(*batch, self.state_dim)

    def _actuation_for(self, like: torch.Tensor) -> torch.Tensor:
        """The selection ``B [nq, nu]`` in ``like``'s dtype/device (cached)."""
        key = (like.dtype, like.device)
        sel = self._actuation_cache.get(key)
        if sel is None:
            sel = self._actuation_cache[key] = self._actuation_master.to(like)
        return sel

    def linearize(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``f_x [..., nx, nx]``, ``f_u [..., nx, nu]`` for the whole batch at once.

        Analytic route: from ``ID(q, q̇, q̈) = B u − D q̇``, ``∂q̈/∂q = −H⁻¹ ∂ID/∂q``,
        ``∂q̈/∂q̇ = −H⁻¹ (∂ID/∂q̇ + D)``, ``∂q̈/∂u = H⁻¹ B``, reusing the Cholesky factor of the
        step; RNEA's partials are analytic
        (:meth:`RigidBodyModel.inverse_dynamics_derivatives`) at the solved ``q̈``. The chain rule
        through the Euler step then gives ``f_x``, ``f_u`` in closed form.
        """
        if self.linearize_method == "autodiff":
            return super().linearize(x, u)
        self.check_inputs(x, u)
        batch = x.shape[:-1]
        out_dtype = x.dtype
        xf = x.reshape(-1, self.state_dim)
        uf = u.reshape(-1, self.control_dim)
        if self.linearize_dtype is not None:
            xf, uf = xf.to(self.linearize_dtype), uf.to(self.linearize_dtype)
        n_samples = xf.shape[0]
        chunk = max(1, int(self.linearize_chunk))
        if n_samples <= chunk:
            fx, fu = (t.contiguous() for t in self._linearize_flat(xf, uf))
        else:  # bounded memory (and cache-friendlier) for huge batches, e.g. whole [B, T] sets
            fx = xf.new_empty(n_samples, self.state_dim, self.state_dim)
            fu = xf.new_empty(n_samples, self.state_dim, self.control_dim)
            for start in range(0, n_samples, chunk):
                sl = slice(start, start + chunk)
                fx[sl], fu[sl] = self._linearize_flat(xf[sl], uf[sl])
        return (
            fx.reshape(*batch, self.state_dim, self.state_dim).to(out_dtype),
            fu.reshape(*batch, self.state_dim, self.control_dim).to(out_dtype),
        )

    def _linearize_flat(
        self, x: torch.Tensor, u: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Analytic Jacobians for ``x [N, nx]``, ``u [N, nu]``."""
        nq, nu, dt, model = self.nq, self.control_dim, self.dt, self.model
        xc = x.transpose(0, 1).contiguous()  # [nx, N]
        q, qd = xc[:nq], xc[nq:]
        n_samples = q.shape[1]
        tau = self.joint_torques(u).transpose(0, 1)
        prm = model.tree.constants(q)
        # one world-frame pass: H, b, q̈ and the RNEA partials at q̈ ([nq, nq, N] each)
        _, factor, d_q, d_qd = forward_dynamics_derivatives(model.tree, q, qd, tau, prm)
        damping = prm["damping"].squeeze(-1)
        d_damp = torch.cat(
            [torch.zeros(nq, nq, dtype=x.dtype, device=x.device), torch.diag(damping)]
        )
        sel = self.actuation.to(x)  # [nq, nu]
        d_id = torch.cat([d_q, d_qd], 1)  # [nq, 2nq, N]
        rhs = torch.cat(
            [
                d_id + d_damp.transpose(0, 1).unsqueeze(-1),
                sel.unsqueeze(-1).expand(nq, nu, n_samples),
            ],
            1,
        )  # [nq, 2nq + nu, N]
        sol = spd_solve(factor, rhs)  # [nq, 2nq + nu, N]: H⁻¹ [∂ID/∂q, ∂ID/∂q̇ + D, B]
        # q̈' partials: A_q = −sol_q, A_q̇ = −sol_q̇, A_u = sol_u; q̇' = q̇ + dt q̈, q' = q + dt q̇'
        eye = torch.eye(nq, dtype=x.dtype, device=x.device).unsqueeze(-1)
        v_q = sol[:, :nq] * (-dt)
        v_qd = eye - dt * sol[:, nq : 2 * nq]
        v_u = sol[:, 2 * nq :] * dt
        fx = torch.cat(
            [torch.cat([eye + dt * v_q, dt * v_qd], 1), torch.cat([v_q, v_qd], 1)], 0
        )  # [nx, nx, N]
        fu = torch.cat([dt * v_u, v_u], 0)
        return fx.permute(2, 0, 1), fu.permute(2, 0, 1)

    def extra_repr(self) -> str:
        return f"dt={self.dt}, nq={self.nq}, actuated={self.actuated_joints}"
