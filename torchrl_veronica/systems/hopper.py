"""Planar single-leg hopper with heel and toe contacts (paper Sec. 4, hybrid locomotion).

The URDF ``systems/assets/hopper.urdf`` (package data): a planar floating base as three joints
from a fixed ``world`` link, ``slide_x`` and ``slide_z`` (prismatic, massless sliders) and
``pitch`` (continuous, about y), then a leg with ``hip`` and ``knee`` (revolute about y): 5 DOF,
``x = [x, z, θ, q_hip, q_knee, ẋ, ż, θ̇, q̇_hip, q̇_knee]`` (10), ``u = [τ_hip, τ_knee]`` (2).

Links (mass; centre of mass in the link frame; inertia about y at the COM; joint origin):

* torso: 3.0 kg at (0, 0, 0), 0.0325 kg m² (a 0.1 x 0.1 x 0.35 m box), frame at the base (x, z);
* thigh: 1.0 kg at (0, 0, -0.15), 0.0075 kg m² (0.3 m rod), hip at (0, 0, -0.1) in the torso;
* shank: 0.6 kg at (0, 0, -0.15), 0.0045 kg m² (0.3 m rod), knee at (0, 0, -0.3) in the thigh;
* foot: 0.2 kg at (0.06, 0, -0.03), 0.001 kg m², fixed at (0, 0, -0.3) in the shank;
* heel, toe: massless spheres of radius 0.02 m at (-0.06, 0, -0.04) and (0.18, 0, -0.04) in
  the foot (fixed joints); the sliders are massless.

Total mass 4.8 kg (weight 47.1 N). Hip and knee torques within ±60 N m (URDF effort), no joint
damping, no position limits (the URDF writes ``lower > upper``: PyBullet reads no limit).
The heel and toe spheres are the only collision shapes. With ``θ = 0``, ``q_hip = 0.4``,
``q_knee = -0.4`` the shank is vertical and the 0.24 m foot flat (the standing posture of
``hopper_hop``); the base (torso origin) is then 0.736 m above the ground.

The torch model: the rigid-body part is :class:`RigidBodyModel` of the URDF; the ground acts on
the heel and the toe through :class:`SoftContact` (smooth normal force and Coulomb friction),
entering as generalized forces ``J_cᵀ f`` (eq. TO's ``f`` is the whole map). One step of ``dt``
is ``substeps`` semi-implicit Euler steps of ``dt / substeps`` (PyBullet's scheme; the PyBullet
env runs the same sub-steps), the control held over the step. PyBullet, the evaluation
simulator, has rigid contacts (its LCP with friction ``μ``): the model gap the paper means.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import torch

from .dynamics import Dynamics
from .rigid_body_dynamics import RigidBodyDynamics
from .rigid_body_model import RigidBodyModel
from .soft_contact import SoftContact

HOPPER_URDF = str(Path(__file__).parent / "assets" / "hopper.urdf")
"""Path of the hopper URDF shipped with the package."""

CONTACT_LINKS = ("heel", "toe")
"""URDF links whose sphere centres are the contact points (in this order)."""

CONTACT_RADIUS = 0.02
"""Radius (m) of the heel and toe collision spheres."""

JOINT_NAMES = ("slide_x", "slide_z", "pitch", "hip", "knee")
ACTUATED = (3, 4)


def _rot(c: torch.Tensor, s: torch.Tensor, a: tuple[float, float]):
    """Planar rotation about y of ``a = (a_x, a_z)``: ``(c a_x + s a_z, −s a_x + c a_z)``."""
    return c * a[0] + s * a[1], -s * a[0] + c * a[1]


def _drot(c: torch.Tensor, s: torch.Tensor, a: tuple[float, float]):
    """``d/dφ`` of :func:`_rot`."""
    return -s * a[0] + c * a[1], -c * a[0] - s * a[1]


class PlanarHopper(Dynamics):
    """The hopper ``x' = f(x, u)`` with soft heel/toe contacts (module docstring: the numbers).

    Args:
        dt: control period (s).
        substeps: semi-implicit Euler steps per control period.
        contact: the contact law (default :class:`SoftContact`: ``k = 2e4`` N/m, ``c_n = 150``
            N s/m, ``μ = 0.8``, ``c_t = 100`` N s/m).
        torque_limit: bound on ``|τ_hip|``, ``|τ_knee|`` (N m).
        urdf_path: the hopper URDF (default :data:`HOPPER_URDF`).

    Attributes:
        model: the :class:`RigidBodyModel` (5 joints), urdf_path, joint_indices (PyBullet
            indices ``[0..4]``), actuated_joints (``[3, 4]``), total_mass (kg).

    Examples:
        >>> hop = PlanarHopper()
        >>> x0, u0 = hop.rest_state()
        >>> bool((hop.step(x0, u0) - x0).abs().max() < 1e-6)
        True
        >>> [t.shape for t in hop.linearize(x0.expand(3, 10), u0.expand(3, 2))]
        [torch.Size([3, 10, 10]), torch.Size([3, 10, 2])]
    """

    def __init__(
        self,
        dt: float = 0.01,
        substeps: int = 4,
        *,
        contact: SoftContact | None = None,
        torque_limit: float = 60.0,
        urdf_path: str | os.PathLike = HOPPER_URDF,
    ) -> None:
        if isinstance(substeps, bool) or int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        torque_limit = float(torque_limit)
        if not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ValueError(f"torque_limit must be finite and > 0, got {torque_limit!r}")
        super().__init__(
            state_dim=10,
            control_dim=2,
            dt=dt,
            control_low=torch.full((2,), -torque_limit, dtype=torch.float64),
            control_high=torch.full((2,), torque_limit, dtype=torch.float64),
        )
        self.substeps = int(substeps)
        self.contact = SoftContact() if contact is None else contact
        if not isinstance(self.contact, SoftContact):
            raise ValueError(f"contact must be a SoftContact, got {type(self.contact).__name__}")
        self.urdf_path = os.fspath(urdf_path)
        model = RigidBodyModel.from_urdf(self.urdf_path)
        if tuple(model.joint_names) != JOINT_NAMES:
            raise ValueError(
                f"{self.urdf_path}: active joints must be {JOINT_NAMES}, got {model.joint_names}"
            )
        self.model = model
        inf = [math.inf] * 5
        self.rigid = RigidBodyDynamics(
            model, self.dt / self.substeps, control_low=[-v for v in inf], control_high=inf
        )
        self.joint_indices = list(model.pybullet_joint_indices)
        self.actuated_joints = list(ACTUATED)
        self.torque_limit = torque_limit
        self.total_mass = float(model.mass.sum())
        self._offsets = self._planar_offsets(model)

    # ------------------------------------------------------------------ kinematics
    @staticmethod
    def _planar_offsets(model: RigidBodyModel) -> dict:
        """Hip (torso frame), knee (thigh frame) and contact points (shank frame) in (x, z),
        read from the model's forward kinematics at ``q = 0`` (the URDF has no joint ``rpy``)."""
        q0 = torch.zeros(5, dtype=torch.float64)
        pose = {name: model.link_pose(q0, name) for name in ("torso", "thigh", "shank")}
        for name, (rot, _) in pose.items():
            if not torch.allclose(rot, torch.eye(3, dtype=torch.float64), atol=1e-12):
                raise ValueError(f"link {name!r} must have identity rotation at q = 0")
        pos = {name: p for name, (_, p) in pose.items()}
        for name in CONTACT_LINKS:
            pos[name] = model.link_position(q0, name)

        def xz(v):
            if abs(float(v[1])) > 1e-12:
                raise ValueError("the hopper must lie in the x-z plane (y = 0)")
            return float(v[0]), float(v[2])

        return {
            "hip": xz(pos["thigh"] - pos["torso"]),
            "knee": xz(pos["shank"] - pos["thigh"]),
            "contacts": [xz(pos[n] - pos["shank"]) for n in CONTACT_LINKS],
        }

    def _contact_terms(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Contact positions ``p [..., 2, 2]``, Jacobians ``J [..., 2, 2, 5]`` and Hessians
        ``∂J[:, k]/∂q_m [..., 2, 2, 5, 5]`` in closed form.

        With the link vectors ``r_i = R(φ_i) a_i`` (hip offset at ``φ_1 = θ``, knee offset at
        ``φ_2 = θ + q_hip``, contact offset at ``φ_3 = θ + q_hip + q_knee``),
        ``p = (x, z) + Σ r_i``,
        ``∂r_i/∂φ_i = (r_z, −r_x)`` and ``∂²r_i/∂φ_i² = −r_i``; ``φ_i`` depends on joints 2 ..
        i + 1, so column ``k ≥ 2`` of ``J`` sums the links ``i ≥ k − 1`` and the Hessian entry
        ``(k, m)`` is ``−Σ_{i ≥ max(k, m) − 1} r_i``.
        """
        off = self._offsets
        th, hip, knee = q[..., 2], q[..., 3], q[..., 4]
        phis = (th, th + hip, th + hip + knee)
        cs = [(torch.cos(p), torch.sin(p)) for p in phis]
        r1 = torch.stack(_rot(*cs[0], off["hip"]), -1)  # [..., 2]
        r2 = torch.stack(_rot(*cs[1], off["knee"]), -1)
        r3 = torch.stack([torch.stack(_rot(*cs[2], a), -1) for a in off["contacts"]], -2)
        r1, r2 = r1.unsqueeze(-2).expand_as(r3), r2.unsqueeze(-2).expand_as(r3)
        base = q[..., :2].unsqueeze(-2)
        pos = base + r1 + r2 + r3  # [..., 2 contacts, 2]
        suffix = [r1 + r2 + r3, r2 + r3, r3]  # Σ_{i ≥ j} r_i, j = 1, 2, 3

        def perp(r):
            return torch.stack([r[..., 1], -r[..., 0]], -1)

        zero = torch.zeros_like(r3)
        ex = torch.zeros_like(r3)
        ex[..., 0] = 1.0
        ez = torch.zeros_like(r3)
        ez[..., 1] = 1.0
        jac = torch.stack([ex, ez, perp(suffix[0]), perp(suffix[1]), perp(suffix[2])], -1)
        rows = []
        for k in range(5):
            row = []
            for m in range(5):
                row.append(zero if min(k, m) < 2 else -suffix[max(k, m) - 2])
            rows.append(torch.stack(row, -1))
        hess = torch.stack(rows, -2)  # [..., 2, 2, 5 (k), 5 (m)]
        return pos, jac, hess

    def contact_kinematics(
        self, q: torch.Tensor, qd: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Heel and toe sphere centres ``p [..., 2, 2]`` (contact, (x, z)), their velocities
        ``v = J q̇`` (``None`` without ``qd``) and Jacobians ``J [..., 2, 2, 5]`` (closed form)."""
        p, j, _ = self._contact_terms(q)
        v = None if qd is None else (j * qd.unsqueeze(-2).unsqueeze(-2)).sum(-1)
        return p, v, j

    def contact_force_jacobian(self, state: torch.Tensor) -> torch.Tensor:
        """``∂τ_c/∂x [..., 5, 10]`` of :meth:`generalized_contact_forces` (closed form, the law's
        partials by forward-mode autodiff)."""
        q, qd = state[..., :5], state[..., 5:]
        p, j, hess = self._contact_terms(q)
        v = (j * qd.unsqueeze(-2).unsqueeze(-2)).sum(-1)  # [..., 2, 2]
        gap, vt, vn = p[..., 1] - CONTACT_RADIUS, v[..., 0], v[..., 1]
        law = self.contact.forces
        (fn, ft), (dfn_g, dft_g) = torch.func.jvp(
            law, (gap, vn, vt), (torch.ones_like(gap), torch.zeros_like(vn), torch.zeros_like(vt))
        )
        _, (dfn_n, dft_n) = torch.func.jvp(
            law, (gap, vn, vt), (torch.zeros_like(gap), torch.ones_like(vn), torch.zeros_like(vt))
        )
        _, (dfn_t, dft_t) = torch.func.jvp(
            law, (gap, vn, vt), (torch.zeros_like(gap), torch.zeros_like(vn), torch.ones_like(vt))
        )
        f = torch.stack([ft, fn], -1)  # [..., 2, (x, z)]
        f_gap = torch.stack([dft_g, dfn_g], -1)  # ∂f/∂gap
        f_v = torch.stack(
            [torch.stack([dft_t, dft_n], -1), torch.stack([dfn_t, dfn_n], -1)], -2
        )  # [..., 2, (f_x, f_z), (v_x, v_z)]
        dv_dq = (hess * qd[..., None, None, :, None]).sum(-2)  # [..., 2, 2, 5 (m)]
        df_dq = f_gap.unsqueeze(-1) * j[..., 1:2, :] + f_v @ dv_dq  # [..., 2, 2, 5]
        df_dqd = f_v @ j
        jt = j.transpose(-1, -2)  # [..., 2, 5, 2]
        d_q = (hess * f[..., :, None, None]).sum(-3) + jt @ df_dq  # [..., 2, 5, 5]
        d_qd = jt @ df_dqd
        return torch.cat([d_q, d_qd], -1).sum(-3)

    def _link_vectors(self, q: torch.Tensor, qd: torch.Tensor | None):
        """World link vectors ``r = R(φ) a`` of hip, knee, heel and toe offsets (``[..., 4]``
        each for x and z) and the links' world angular rates ``ω [..., 4]`` (few ops: the
        step's path)."""
        ax, az, idx = self._offset_rows(q)
        phi = torch.cumsum(q[..., 2:5], -1)[..., idx]  # φ_1, φ_2, φ_3, φ_3
        c, s = torch.cos(phi), torch.sin(phi)
        rx = c * ax + s * az
        rz = c * az - s * ax
        omega = None if qd is None else torch.cumsum(qd[..., 2:5], -1)[..., idx]
        return rx, rz, omega

    def _offset_rows(self, like: torch.Tensor):
        key = (like.dtype, like.device)
        rows = self._offset_cache.get(key) if hasattr(self, "_offset_cache") else None
        if rows is None:
            off = self._offsets
            pts = [off["hip"], off["knee"], *off["contacts"]]
            kw = {"dtype": like.dtype, "device": like.device}
            rows = (
                torch.tensor([a[0] for a in pts], **kw),
                torch.tensor([a[1] for a in pts], **kw),
                torch.tensor([0, 1, 2, 2], device=like.device),
            )
            if not hasattr(self, "_offset_cache"):
                self._offset_cache = {}
            self._offset_cache[key] = rows
        return rows

    def _contact_state(self, state: torch.Tensor):
        """Gaps ``[..., 2]``, tangential and normal velocities ``[..., 2]`` and link vectors."""
        q, qd = state[..., :5], state[..., 5:]
        rx, rz, om = self._link_vectors(q, qd)
        base_x = rx[..., 0] + rx[..., 1]
        base_z = rz[..., 0] + rz[..., 1]
        pz = q[..., 1:2] + base_z.unsqueeze(-1) + rz[..., 2:]
        wx = (om * rz)[..., :2].sum(-1, keepdim=True)  # Σ ω r_z of hip and knee links
        wz = (om * rx)[..., :2].sum(-1, keepdim=True)
        vt = qd[..., 0:1] + wx + (om * rz)[..., 2:]
        vn = qd[..., 1:2] - wz - (om * rx)[..., 2:]
        del base_x
        return pz - CONTACT_RADIUS, vt, vn, rx, rz

    def contact_gaps(self, state: torch.Tensor) -> torch.Tensor:
        """Heights ``φ [..., 2]`` (m) of the heel and toe sphere bottoms above the ground."""
        q = state[..., :5]
        _, rz, _ = self._link_vectors(q, None)
        return q[..., 1:2] + (rz[..., 0] + rz[..., 1]).unsqueeze(-1) + rz[..., 2:] - CONTACT_RADIUS

    def contact_forces(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground forces on heel and toe: normal ``f_n [..., 2]`` and tangential ``f_t [..., 2]``
        (N, world z / x)."""
        gap, vt, vn, _, _ = self._contact_state(state)
        return self.contact.forces(gap, vn, vt)

    def generalized_contact_forces(self, state: torch.Tensor) -> torch.Tensor:
        """``τ_c = Σ_c J_cᵀ (f_t, f_n)_c`` ``[..., 5]``: the forces on the base coordinates, and
        on joint ``k`` the moments ``Σ_c Σ_{i ≥ k−1} (r_iz f_x − r_ix f_z)`` of the links it
        moves."""
        gap, vt, vn, rx, rz = self._contact_state(state)
        fn, ft = self.contact.forces(gap, vn, vt)
        fx_tot, fz_tot = ft.sum(-1, keepdim=True), fn.sum(-1, keepdim=True)
        m_contact = rz[..., 2:] * ft - rx[..., 2:] * fn  # [..., 2] the contact links' moments
        m_knee = m_contact.sum(-1, keepdim=True)
        m_hip = m_knee + rz[..., 1:2] * fx_tot - rx[..., 1:2] * fz_tot
        m_pitch = m_hip + rz[..., 0:1] * fx_tot - rx[..., 0:1] * fz_tot
        return torch.cat([fx_tot, fz_tot, m_pitch, m_hip, m_knee], -1)

    # ------------------------------------------------------------------ dynamics
    def joint_torques(self, u: torch.Tensor) -> torch.Tensor:
        """``B u`` ``[..., 5]``: the controls on the hip and the knee."""
        z = u.new_zeros(*u.shape[:-1], 3)
        return torch.cat([z, u], -1)

    def _substep(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        tau = self.joint_torques(u) + self.generalized_contact_forces(x)
        return self.rigid.step(x, tau)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """``substeps`` semi-implicit Euler steps with the control ``u`` held."""
        self.check_inputs(x, u)
        for _ in range(self.substeps):
            x = self._substep(x, u)
        return x

    def linearize(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``f_x [..., 10, 10]``, ``f_u [..., 10, 2]`` (the chain rule over the sub-steps).

        Per sub-step ``x' = F(x, τ)`` with ``τ = B u + τ_c(x)``: ``F``'s Jacobians are the
        analytic ones of :meth:`RigidBodyDynamics.linearize`, ``∂τ_c/∂x`` is closed form
        (:meth:`contact_force_jacobian`), then ``∂x'/∂x = F_x + F_τ ∂τ_c/∂x`` and
        ``∂x'/∂u = F_τ B``.
        """
        self.check_inputs(x, u)
        batch = x.shape[:-1]
        xf = x.reshape(-1, 10)
        uf = u.reshape(-1, 2)
        fx_tot = fu_tot = None
        for _ in range(self.substeps):
            tau = self.joint_torques(uf) + self.generalized_contact_forces(xf)
            a, b = self.rigid.linearize(xf, tau)
            fx = a + b @ self.contact_force_jacobian(xf)
            fu = b[..., 3:]
            if fx_tot is None:
                fx_tot, fu_tot = fx, fu
            else:
                fx_tot, fu_tot = fx @ fx_tot, fx @ fu_tot + fu
            xf = self.rigid.step(xf, tau)
        return fx_tot.reshape(*batch, 10, 10), fu_tot.reshape(*batch, 10, 2)

    # ------------------------------------------------------------------ standing
    def rest_state(
        self,
        hip: float = 0.4,
        knee: float = -0.4,
        *,
        x: float = 0.0,
        dtype: torch.dtype = torch.float64,
        iterations: int = 30,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The model's static equilibrium standing on heel and toe: ``(x [10], u [2])``.

        With the joint angles given, Newton's method finds the base height ``z``, the pitch
        ``θ`` and the holding torques ``u`` at which ``q̈ = 0`` (the heel/toe penetrations carry
        the weight and its moment; friction is 0 at rest). The sub-step ``q̇ = 0`` stays exact.
        """
        z0 = 0.1 - self._offsets["knee"][1] * math.cos(hip) + 0.3 + 0.04 + CONTACT_RADIUS
        p = torch.tensor([z0, 0.0, 0.0, 0.0], dtype=torch.float64)

        def residual(p):
            q = torch.stack(
                [
                    torch.tensor(float(x), dtype=p.dtype),
                    p[0],
                    p[1],
                    torch.tensor(hip, dtype=p.dtype),
                    torch.tensor(knee, dtype=p.dtype),
                ]
            )
            st = torch.cat([q, torch.zeros(5, dtype=p.dtype)])
            tau = self.joint_torques(p[2:]) + self.generalized_contact_forces(st)
            qdd = self.model.forward_dynamics(q, torch.zeros_like(q), tau)
            return qdd[1:]

        for _ in range(int(iterations)):
            r = residual(p)
            if float(r.abs().max()) < 1e-9:
                break
            jac = torch.func.jacfwd(residual)(p)
            p = p - torch.linalg.solve(jac, r)
        else:  # pragma: no cover - the posture has no equilibrium
            raise ValueError(f"no standing equilibrium found for hip={hip}, knee={knee}")
        state = torch.tensor(
            [float(x), float(p[0]), float(p[1]), hip, knee, 0, 0, 0, 0, 0], dtype=torch.float64
        )
        return state.to(dtype), p[2:].to(dtype)

    def extra_repr(self) -> str:
        return f"dt={self.dt}, substeps={self.substeps}, contact={self.contact}"


__all__ = ["CONTACT_LINKS", "CONTACT_RADIUS", "HOPPER_URDF", "PlanarHopper"]
