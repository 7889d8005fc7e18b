"""Fixed-base rigid-body model from a URDF: ``H(q) q̈ + b(q, q̇) = τ − D q̇`` (paper Appendix A).

The equations of motion are the continuous-time system the paper's trajectory optimisation (TO)
discretises. As in Pinocchio, the model (constants of the kinematic tree and its inertias) is
kept apart from the algorithms, one family per file, all on component-major tensors (the batch
flattened and last, see :mod:`.spatial`):

* :mod:`.urdf_parser`: the URDF -> tree, inertias, damping, effort limits (merging fixed and
  locked joints);
* :mod:`.kinematic_tree`: :class:`~.kinematic_tree.KinematicTree`, the constants (topology,
  placements, inertias, gravity) with public fields, the one thing the algorithms read;
* :mod:`.kinematics`: joint and world poses (forward kinematics);
* :mod:`.rnea`: body-frame recursive Newton-Euler, one pass shared with the CRBA;
* :mod:`.crba`: the mass matrix and forward dynamics (batched Cholesky, :mod:`.cholesky`);
* :mod:`.rnea_derivatives`: the analytic RNEA / forward-dynamics partials of
  ``RigidBodyDynamics.linearize`` (world-frame pass).

The algorithms are free functions of a tree and the state. :class:`RigidBodyModel` holds a tree
and is the public API: it checks and flattens the inputs, calls the algorithms and restores the
batch shape, over any leading shape of ``q``.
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
from .kinematic_tree import KinematicTree
from .kinematics import world_poses
from .spatial import mm, mv, to_cm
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
        tree: the :class:`~.kinematic_tree.KinematicTree` the methods compute on.

    The constants (kinematics, inertias, damping, gravity) are fixed at construction, in
    :attr:`tree`: the buffers are copies for inspection and ``.to()``, but the methods read the
    tree's float64 constants cast to the input's dtype/device, so editing a buffer or loading a
    state dict does not change the dynamics. ``H`` is assumed positive definite (a singular tree
    gives NaN, not an error).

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
        self.tree = KinematicTree.build(
            parents=parents,
            joint_types=joint_types,
            tree_rotation=tree_rotation,
            tree_translation=tree_translation,
            axes=axes,
            mass=mass,
            first_moment=first_moment,
            inertia=inertia,
            joint_damping=joint_damping,
            gravity=gravity,
            link_frames=link_frames,
        )
        tree = self.tree
        n = self.nq = tree.nq
        self.joint_names = list(joint_names)
        self.joint_types = list(joint_types)
        self.parents = list(parents)
        self.child_bodies = [list(c) for c in tree.children]
        self.ancestors: list[list[int]] = [list(a) for a in tree.ancestors]  # root -> parent
        self.locked_positions = dict(locked_positions or {})
        self.pybullet_joint_indices = list(pybullet_joint_indices or [])
        self.urdf_path = urdf_path
        self.payload_mass = float(payload[0])
        self.payload_link = payload[1]
        self.payload_offset = tuple(float(v) for v in payload[2])
        self.link_names = list(tree.link_names)
        self._link_row = {name: i for i, name in enumerate(tree.link_names)}
        # Buffers: copies of the tree's float64 constants (and the limits), for inspection and
        # ``.to()``; the methods read the tree's own constants (KinematicTree.constants).
        dt = torch.float64
        inf = torch.full((n,), math.inf, dtype=dt)
        lower = inf.neg() if joint_lower is None else torch.as_tensor(joint_lower, dtype=dt)
        upper = inf if joint_upper is None else torch.as_tensor(joint_upper, dtype=dt)
        limits = {
            "effort_limits": torch.as_tensor(effort_limits, dtype=dt),
            "joint_lower": lower,
            "joint_upper": upper,
        }
        for name in self._BUFFERS:
            self.register_buffer(
                name, limits[name] if name in limits else getattr(tree, name).clone()
            )

    _BUFFERS = (
        "tree_rotation",
        "tree_translation",
        "axes",
        "mass",
        "first_moment",
        "inertia",
        "joint_damping",
        "effort_limits",
        "joint_lower",
        "joint_upper",
        "gravity",
        "link_rotation",
        "link_translation",
        "tree_rot_skew",
        "tree_rot_skew2",
        "tree_rot_axis",
    )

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
        if link not in self.tree.link_body:
            raise ValueError(f"unknown link {link!r}; choose from {self.link_names}")
        b = self.tree.link_body[link]
        row = self._link_row[link]
        prm = self.tree.constants(q)
        r_l = prm["link_rotation"][row]
        p_l = prm["link_translation"][row]
        batch = q.shape[:-1]
        if b < 0:
            return r_l.expand(*batch, 3, 3), p_l.expand(*batch, 3)
        wr, wp = world_poses(self.tree, to_cm(q, self.nq), prm)
        n = q[..., 0].numel()  # a body behind prismatic joints only has one (q-free) rotation
        rot = mm(wr[b], r_l.unsqueeze(-1)).expand(3, 3, n)
        pos = (wp[b] + mv(wr[b], p_l.unsqueeze(-1))).expand(3, n)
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
        _, d_q, d_v = rnea_derivatives.rnea_derivatives(
            self.tree, qc, qdc, qddc, self.tree.constants(qc)
        )
        shape = (*batch, self.nq, self.nq)
        return d_q.permute(2, 0, 1).reshape(shape), d_v.permute(2, 0, 1).reshape(shape)

    def _flat(self, *xs: torch.Tensor) -> tuple[torch.Size, list[torch.Tensor]]:
        xs = torch.broadcast_tensors(*xs)
        return xs[0].shape[:-1], [to_cm(x, self.nq) for x in xs]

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
        tau = rnea.inverse_dynamics(self.tree, qc, qdc, qddc, self.tree.constants(qc), gravity)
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
        h = crba.mass_matrix(self.tree, qc, self.tree.constants(qc))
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
        qdd = crba.forward_dynamics(self.tree, qc, qdc, tc, self.tree.constants(qc))
        return qdd.reshape(*batch, self.nq)

    def extra_repr(self) -> str:
        return f"nq={self.nq}, joints={self.joint_names}, locked={self.locked_positions}"
