"""Fixed-base rigid-body model from a URDF: ``H(q) q̈ + b(q, q̇) = τ − D q̇`` (paper Appendix A).

The equations of motion are the continuous-time system the paper's trajectory optimisation (TO)
discretises. As in Pinocchio, the model (constants of the kinematic tree and its inertias) is
kept apart from the algorithms, one family per file, all on component-major tensors (the batch
flattened and last, see :mod:`.spatial`):

* :mod:`.urdf_parser`: the URDF -> tree, inertias, damping, effort limits (merging fixed and
  locked joints);
* :mod:`.kinematics`: joint and world poses (forward kinematics);
* :mod:`.rnea`: body-frame recursive Newton-Euler, one pass shared with the CRBA;
* :mod:`.crba`: the mass matrix and forward dynamics (batched Cholesky, :mod:`.cholesky`);
* :mod:`.rnea_derivatives`: the analytic RNEA / forward-dynamics partials of
  ``RigidBodyDynamics.linearize`` (world-frame pass).

:class:`RigidBodyModel` holds the constants and is the public API: it checks and flattens the
inputs, calls the algorithms and restores the batch shape, over any leading shape of ``q``.
There are no in-place updates of tensors that may need gradients, so ``torch.func`` transforms
(``jacrev``, ``jacfwd``, ``vmap``) work through every method.

Simulator agreement (tests/systems): PyBullet's ``calculateMassMatrix`` /
``calculateInverseDynamics`` to 1e-8 (float64), its torque-controlled ``stepSimulation`` to 1e-10
per step when its links' default 0.04 linear/angular damping is zeroed (PyBullet applies URDF joint
damping exactly as the explicit torque ``−d q̇`` used here). Not modelled: PyBullet's joint position
limits (a constraint; see ``write_simulator_urdf(joint_limits=False)``) and its 100 rad/s joint
speed clamp.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from . import crba, rnea, rnea_derivatives
from .kinematics import world_poses
from .spatial import _mm, _mv, _to_cm
from .urdf_parser import parse_urdf

GRAVITY = (0.0, 0.0, -9.81)


class RigidBodyModel(torch.nn.Module):
    """A fixed-base kinematic tree with inertias: ``H(q) q̈ + b(q, q̇) = τ − D q̇`` (paper App. A).

    Build it with :meth:`from_urdf`. Only the active joints are state; all other movable joints are
    locked (held at their locked position, merged into the parent body). ``q``, ``qd``, ``qdd``,
    ``tau`` have shape ``[..., nq]``; the model is an ``nn.Module`` so ``.double()``/``.to()``
    move every buffer.

    Attributes:
        nq: number of active joints.
        joint_names: URDF names of the active joints, in state order.
        joint_types: ``"revolute"`` or ``"prismatic"`` per active joint.
        pybullet_joint_indices: PyBullet joint index of every active joint (depth-first order of
            the URDF tree, fixed joints included, as PyBullet numbers them).
        joint_damping: ``[nq]`` viscous joint damping ``d`` (URDF ``<dynamics damping>``), applied
            as ``τ_damp = −d q̇`` in :meth:`forward_dynamics` only.
        effort_limits: ``[nq]`` URDF ``<limit effort>`` (``inf`` where absent or ``0``).
        locked_positions: ``{joint name: position}`` of every locked movable joint.
        payload_mass, payload_link, payload_offset: the point-mass payload (``0.0, None, ...``
            when there is none).
        urdf_path: the URDF the model was built from.
        link_names: every URDF link name :meth:`link_position` accepts.

    The constants (kinematics, inertias, damping, gravity) are fixed at construction: the
    buffers mirror them for inspection and ``.to()``, but the methods read float64 copies cast
    to the input's dtype/device, so editing a buffer or loading a state dict does not change the
    dynamics. ``H`` is assumed positive definite (a singular tree gives NaN, not an error).

    Examples:
        >>> import os, pybullet_data
        >>> m = RigidBodyModel.from_urdf(os.path.join(pybullet_data.getDataPath(), "cartpole.urdf"))
        >>> m.nq, m.joint_types
        (2, ['prismatic', 'revolute'])
        >>> m.mass_matrix(torch.zeros(4, 2)).shape
        torch.Size([4, 2, 2])
    """

    def __init__(
        self,
        *,
        joint_names: list[str],
        joint_types: list[str],
        parents: list[int],
        tree_rotation: np.ndarray,
        tree_translation: np.ndarray,
        axes: np.ndarray,
        mass: np.ndarray,
        first_moment: np.ndarray,
        inertia: np.ndarray,
        joint_damping: np.ndarray,
        effort_limits: np.ndarray,
        link_frames: Mapping[str, tuple[int, np.ndarray, np.ndarray]],
        locked_positions: Mapping[str, float] | None = None,
        pybullet_joint_indices: list[int] | None = None,
        joint_lower: np.ndarray | None = None,
        joint_upper: np.ndarray | None = None,
        gravity: Sequence[float] = GRAVITY,
        urdf_path: str | None = None,
        payload: tuple[float, str | None, tuple[float, float, float]] = (
            0.0,
            None,
            (0.0, 0.0, 0.0),
        ),
    ) -> None:
        super().__init__()
        n = len(joint_names)
        if n == 0:
            raise ValueError("a RigidBodyModel needs at least one active joint, got none")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(
                    f"parents must be topologically ordered (-1 = world), got {parents}"
                )
        self.nq = n
        self.joint_names = list(joint_names)
        self.joint_types = list(joint_types)
        self.parents = list(parents)
        self.child_bodies = [[j for j in range(n) if parents[j] == i] for i in range(n)]
        self.ancestors: list[list[int]] = []  # root -> parent, per body
        for i in range(n):
            par = parents[i]
            self.ancestors.append([] if par < 0 else [*self.ancestors[par], par])
        self._is_chain = list(parents) == list(range(-1, n - 1))
        anc = torch.zeros(n, n, dtype=torch.bool)  # [j, k]: k is j or an ancestor of j
        for j in range(n):
            anc[j, [*self.ancestors[j], j]] = True
        self._anc_or_self = anc
        self._strict_desc = anc.T & ~torch.eye(n, dtype=torch.bool)  # [j, k]: k ≻ j
        self.locked_positions = dict(locked_positions or {})
        self.pybullet_joint_indices = list(pybullet_joint_indices or [])
        self.urdf_path = urdf_path
        self.payload_mass = float(payload[0])
        self.payload_link = payload[1]
        self.payload_offset = tuple(float(v) for v in payload[2])
        self._revolute = [t == "revolute" for t in joint_types]
        dt = torch.float64
        self.register_buffer("tree_rotation", torch.as_tensor(tree_rotation, dtype=dt))
        self.register_buffer("tree_translation", torch.as_tensor(tree_translation, dtype=dt))
        self.register_buffer("axes", torch.as_tensor(axes, dtype=dt))
        self.register_buffer("mass", torch.as_tensor(mass, dtype=dt))
        self.register_buffer("first_moment", torch.as_tensor(first_moment, dtype=dt))
        self.register_buffer("inertia", torch.as_tensor(inertia, dtype=dt))
        self.register_buffer("joint_damping", torch.as_tensor(joint_damping, dtype=dt))
        self.register_buffer("effort_limits", torch.as_tensor(effort_limits, dtype=dt))
        inf = torch.full((n,), math.inf, dtype=dt)
        self.register_buffer(
            "joint_lower",
            inf.neg() if joint_lower is None else torch.as_tensor(joint_lower, dtype=dt),
        )
        self.register_buffer(
            "joint_upper", inf if joint_upper is None else torch.as_tensor(joint_upper, dtype=dt)
        )
        self.register_buffer("gravity", torch.as_tensor(gravity, dtype=dt))
        self.link_names = list(link_frames)
        self._link_body = {name: int(b) for name, (b, _, _) in link_frames.items()}
        self.register_buffer(
            "link_rotation",
            torch.as_tensor(np.stack([r for _, r, _ in link_frames.values()]), dtype=dt),
        )
        self.register_buffer(
            "link_translation",
            torch.as_tensor(np.stack([p for _, _, p in link_frames.values()]), dtype=dt),
        )
        self._link_row = {name: i for i, name in enumerate(link_frames)}
        ax = self.axes
        zero = torch.zeros(n, dtype=dt)
        skew = torch.stack(
            [
                torch.stack([zero, -ax[:, 2], ax[:, 1]], -1),
                torch.stack([ax[:, 2], zero, -ax[:, 0]], -1),
                torch.stack([-ax[:, 1], ax[:, 0], zero], -1),
            ],
            -2,
        )
        rot0 = self.tree_rotation
        self.register_buffer("tree_rot_skew", rot0 @ skew)
        self.register_buffer("tree_rot_skew2", rot0 @ skew @ skew)
        self.register_buffer("tree_rot_axis", (rot0 @ ax.unsqueeze(-1)).squeeze(-1))
        # Float64 master copies of every constant; methods use them cast to their input's
        # dtype/device (see _params), so the buffers' own dtype never limits precision.
        self._master = {
            k: getattr(self, k).detach().clone()
            for k in (
                *self._PARAMS,
                "mass",
                "gravity",
                "joint_damping",
                "link_rotation",
                "link_translation",
            )
        }
        self._spatial_master = self._spatial_constants()
        self._param_cache: dict = {}

    _PARAMS = (
        "tree_rotation",
        "tree_rot_skew",
        "tree_rot_skew2",
        "tree_translation",
        "tree_rot_axis",
        "axes",
        "first_moment",
        "inertia",
    )

    def _spatial_constants(self) -> dict:
        """Float64 6-D constants of the body-frame pass (see :func:`.rnea.spatial_pass`).

        Motion vectors are ``(ω, v)``; ``X_i = [[E, 0], [−E [p]×, E]]`` maps parent to body ``i``
        coordinates (``E = Rᵀ``), affine in ``(sin q, 1 − cos q)`` for a revolute joint
        (``R = R0 Rot(a, q)``) and in ``q`` for a prismatic one (``p = p0 + q R0 a``):
        ``X_i = X0 + sin q X1 + (1 − cos q) X2 + q X3``.
        """
        n = self.nq

        def skew(a: np.ndarray) -> np.ndarray:
            return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])

        def xmat(e: np.ndarray, p: np.ndarray) -> np.ndarray:
            x = np.zeros((6, 6))
            x[:3, :3] = e
            x[3:, 3:] = e
            x[3:, :3] = -e @ skew(p)
            return x

        basis = np.zeros((4, n, 6, 6))
        s_axes = np.zeros((n, 6))
        vel_prod = np.zeros((n, 6, 6))
        inertia6 = np.zeros((n, 6, 6))
        rot0 = self.tree_rotation.numpy()
        pos0 = self.tree_translation.numpy()
        axes = self.axes.numpy()
        for i in range(n):
            r0, p0, a = rot0[i], pos0[i], axes[i]
            k = skew(a)
            basis[0, i] = xmat(r0.T, p0)
            if self._revolute[i]:
                basis[1, i] = xmat((r0 @ k).T, p0)
                basis[2, i] = xmat((r0 @ k @ k).T, p0)
                s_axes[i, :3] = a
            else:
                basis[3, i, 3:, :3] = -r0.T @ skew(r0 @ a)
                s_axes[i, 3:] = a
            # v × (S q̇) = q̇ (−crm(S) v), crm((w, v)) = [[[w]×, 0], [[v]×, [w]×]]
            sw, sv = skew(s_axes[i, :3]), skew(s_axes[i, 3:])
            vel_prod[i, :3, :3] = -sw
            vel_prod[i, 3:, :3] = -sv
            vel_prod[i, 3:, 3:] = -sw
            hs = skew(self.first_moment[i].numpy())
            inertia6[i, :3, :3] = self.inertia[i].numpy()
            inertia6[i, :3, 3:] = hs
            inertia6[i, 3:, :3] = -hs
            inertia6[i, 3:, 3:] = float(self.mass[i]) * np.eye(3)
        world = np.zeros((2 + n, 6))
        world[1, 3:] = -self.gravity.numpy()  # a_0 = −g: gravity as a base acceleration
        t = torch.as_tensor
        return {
            "basis": t(basis).unsqueeze(-1),  # [4, n, 6, 6, 1]
            "S": t(s_axes).unsqueeze(-1),  # [n, 6, 1]
            "vel_prod": t(vel_prod).unsqueeze(-1),  # [n, 6, 6, 1]
            "inertia6": t(inertia6),  # [n, 6, 6]
            "world": t(world[:2]).T.unsqueeze(-1).contiguous(),  # [6, 2, 1]: (v, a) = (0, −g)
        }

    def _params(self, like: torch.Tensor) -> dict:
        """Model constants in ``like``'s dtype/device, per body, component-major (trailing 1).

        Built from the float64 copies taken at construction (so ``.float()`` then ``.double()``
        loses no precision) and cached per (dtype, device).
        """
        key = (like.dtype, like.device)
        prm = self._param_cache.get(key)
        if prm is None:
            kw = {"device": like.device, "dtype": like.dtype}
            mst = self._master
            prm = {k: mst[k].to(**kw).unsqueeze(-1).unbind(0) for k in self._PARAMS}
            prm["mass"] = mst["mass"].to(**kw).unbind(0)
            prm["gravity"] = mst["gravity"].to(**kw).unsqueeze(-1)
            prm["eye"] = torch.eye(3, **kw).unsqueeze(-1)
            prm["damping"] = mst["joint_damping"].to(**kw).unsqueeze(-1)
            prm["link_rotation"] = mst["link_rotation"].to(**kw)
            prm["link_translation"] = mst["link_translation"].to(**kw)
            rev = torch.tensor(self._revolute, **kw).unsqueeze(-1)
            prm["stack"] = {  # per-body constants stacked on the body dim, for [3, n, N] tensors
                "axes": mst["axes"].to(**kw).T.unsqueeze(-1),
                "first_moment": mst["first_moment"].to(**kw).T.unsqueeze(-1),
                "inertia": mst["inertia"].to(**kw).permute(1, 2, 0).unsqueeze(-1),
                "mass": mst["mass"].to(**kw).unsqueeze(-1),
                "revolute": rev,
                "eye": torch.eye(3, **kw)[:, :, None, None],
            }
            sp = {k: v.to(**kw) for k, v in self._spatial_master.items()}
            basis = sp.pop("basis").squeeze(-1)  # [4, n, 6, 6]
            sp["X_basis"] = [  # [nb * 6, 6]: X0, then sin/1-cos (revolute) or q (prismatic)
                (basis[[0, 1, 2], i] if rev else basis[[0, 3], i]).reshape(-1, 6)
                for i, rev in enumerate(self._revolute)
            ]
            sp["S_list"] = sp["S"].unbind(0)
            sp["vel_prod_list"] = sp["vel_prod"].squeeze(-1).unbind(0)
            sp["damping"] = mst["joint_damping"].to(**kw).unsqueeze(-1)
            prm["sp"] = sp
            self._param_cache[key] = prm
        return prm

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_urdf(
        cls,
        path: str | os.PathLike,
        *,
        active_joints: Sequence[str | int] | None = None,
        locked_positions: Mapping[str | int, float] | None = None,
        payload_mass: float = 0.0,
        payload_link: str | None = None,
        payload_offset: Sequence[float] = (0.0, 0.0, 0.0),
        joint_damping: float | Sequence[float] | None = None,
        gravity: Sequence[float] = GRAVITY,
    ) -> RigidBodyModel:
        """Parse a fixed-base URDF (:func:`~torchrl_veronica.systems.urdf_parser.parse_urdf`).

        Args:
            path: URDF file.
            active_joints: joints kept as state, by URDF name or by index among the movable joints
                (URDF order); ``None`` = every revolute/continuous/prismatic joint.
            locked_positions: ``{joint: position}`` for non-active joints (default ``0``).
            payload_mass: point mass (kg) rigidly attached to ``payload_link`` (pick-and-place).
            payload_link: link holding the payload; ``None`` = the unique leaf link.
            payload_offset: payload position in ``payload_link``'s frame (m).
            joint_damping: override of the URDF damping of the active joints (a scalar or
                ``[nq]``); the simulator must then be given the same values
                (``p.changeDynamics(..., jointDamping=d)``).
            gravity: world gravity vector (default ``(0, 0, -9.81)``).

        Raises:
            ValueError: unknown joint/link names, unsupported joint types (floating, planar,
                spherical: named), an active mimic joint (named), negative payload mass, a file
                that is not a URDF.

        Warns:
            UserWarning: links whose rotational inertia no body has (set to zero, as PyBullet
                does).
        """
        parsed = parse_urdf(
            path,
            active_joints=active_joints,
            locked_positions=locked_positions,
            payload_mass=payload_mass,
            payload_link=payload_link,
            payload_offset=payload_offset,
            joint_damping=joint_damping,
        )
        return cls(**parsed, gravity=gravity)

    # ------------------------------------------------------------------ inputs, kinematics
    def _check(self, name: str, t: torch.Tensor) -> None:
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.ndim == 0 or t.shape[-1] != self.nq:
            raise ValueError(f"{name} must have last dim nq={self.nq}, got shape {tuple(t.shape)}")

    def link_pose(self, q: torch.Tensor, link: str) -> tuple[torch.Tensor, torch.Tensor]:
        """World rotation ``[..., 3, 3]`` and origin ``[..., 3]`` of URDF link ``link``'s frame."""
        self._check("q", q)
        if link not in self._link_body:
            raise ValueError(f"unknown link {link!r}; choose from {self.link_names}")
        b = self._link_body[link]
        row = self._link_row[link]
        prm = self._params(q)
        r_l = prm["link_rotation"][row]
        p_l = prm["link_translation"][row]
        batch = q.shape[:-1]
        if b < 0:
            return r_l.expand(*batch, 3, 3), p_l.expand(*batch, 3)
        wr, wp = world_poses(self, _to_cm(q, self.nq), prm)
        rot = _mm(wr[b], r_l.unsqueeze(-1)).expand(3, 3, -1)
        pos = (wp[b] + _mv(wr[b], p_l.unsqueeze(-1))).expand(3, -1)
        return rot.permute(2, 0, 1).reshape(*batch, 3, 3), pos.transpose(0, 1).reshape(*batch, 3)

    def link_position(self, q: torch.Tensor, link: str) -> torch.Tensor:
        """World position ``[..., 3]`` of the origin of URDF link ``link`` (forward kinematics)."""
        return self.link_pose(q, link)[1]

    # ------------------------------------------------------------------ dynamics
    def inverse_dynamics_derivatives(
        self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Analytic ``∂τ/∂q`` and ``∂τ/∂q̇`` ``[..., nq, nq]`` of :meth:`inverse_dynamics`."""
        self._check("q", q)
        self._check("qd", qd)
        self._check("qdd", qdd)
        batch, (qc, qdc, qddc) = self._flat(q, qd, qdd)
        _, d_q, d_v = rnea_derivatives.rnea_derivatives(self, qc, qdc, qddc, self._params(qc))
        shape = (*batch, self.nq, self.nq)
        return d_q.permute(2, 0, 1).reshape(shape), d_v.permute(2, 0, 1).reshape(shape)

    def _flat(self, *xs: torch.Tensor) -> tuple[torch.Size, list[torch.Tensor]]:
        xs = torch.broadcast_tensors(*xs)
        return xs[0].shape[:-1], [_to_cm(x, self.nq) for x in xs]

    def inverse_dynamics(
        self,
        q: torch.Tensor,
        qd: torch.Tensor,
        qdd: torch.Tensor,
        *,
        gravity: bool = True,
    ) -> torch.Tensor:
        """Recursive Newton-Euler ``τ = H(q) q̈ + b(q, q̇)`` ``[..., nq]`` (rigid body, no damping).

        ``gravity=False`` drops the gravity term (``H q̈ + C q̇`` only).
        """
        self._check("q", q)
        self._check("qd", qd)
        self._check("qdd", qdd)
        batch, (qc, qdc, qddc) = self._flat(q, qd, qdd)
        tau = rnea.inverse_dynamics(self, qc, qdc, qddc, self._params(qc), gravity)
        return tau.transpose(0, 1).reshape(*batch, self.nq)

    def bias_forces(self, q: torch.Tensor, qd: torch.Tensor) -> torch.Tensor:
        """``b(q, q̇)``: Coriolis, centrifugal and gravity torques (RNEA with ``q̈ = 0``)."""
        return self.inverse_dynamics(q, qd, torch.zeros_like(qd))

    def gravity_torques(self, q: torch.Tensor) -> torch.Tensor:
        """``g(q)``: joint torques that hold the tree still against gravity."""
        z = torch.zeros_like(q)
        return self.inverse_dynamics(q, z, z)

    def mass_matrix(self, q: torch.Tensor) -> torch.Tensor:
        """Joint-space inertia ``H(q)`` ``[..., nq, nq]`` by the composite-rigid-body algorithm."""
        self._check("q", q)
        batch, (qc,) = self._flat(q)
        h = crba.mass_matrix(self, qc, self._params(qc))
        return h.permute(2, 0, 1).reshape(*batch, self.nq, self.nq)

    def forward_dynamics(
        self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        """``q̈ = H(q)⁻¹ (τ − D q̇ − b(q, q̇))`` by a batched Cholesky solve, ``[..., nq]``.

        Body-frame RNEA + CRBA in one pass (:func:`.rnea.spatial_pass`): local coordinates keep
        float32 errors ~200x smaller than the world-frame pass of ``linearize`` (whose moments
        about the world origin cancel).
        """
        self._check("q", q)
        self._check("qd", qd)
        self._check("tau", tau)
        batch, (qc, qdc, tc) = self._flat(q, qd, tau)
        qdd = crba.forward_dynamics(self, qc, qdc, tc, self._params(qc))
        return qdd.reshape(*batch, self.nq)

    def extra_repr(self) -> str:
        return f"nq={self.nq}, joints={self.joint_names}, locked={self.locked_positions}"
