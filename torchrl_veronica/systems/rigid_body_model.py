"""Fixed-base rigid-body dynamics from a URDF: RNEA, CRBA, forward dynamics, forward kinematics.

The equations of motion ``H(q) q̈ + b(q, q̇) = τ − D q̇`` (the continuous-time system the paper's
trajectory optimisation (TO) discretises, Appendix A). The kinematic tree (joint types, axes, parent
links) comes from pytorch-kinematics, the ``<inertial>``, ``<dynamics damping>`` and
``<limit effort>`` data from the URDF parser it bundles, all origins are rebuilt in float64.

Conventions (Featherstone's spatial algebra): every body frame is the URDF
child-link frame of its joint; motion vectors ``(ω, v)`` give the angular velocity and the velocity
of the frame origin, both in body coordinates; a body's inertia is kept as its mass ``m``, first
moment ``h = m c`` and rotational inertia ``I_o`` about the frame origin, which add up when links
are merged. Links attached by fixed joints, and the subtrees behind locked joints, are merged into
their parent body (they cost nothing at run time). Everything is batched over any leading shape of
``q``, on component-major tensors (the batch flattened and last). ``inverse_dynamics``,
``mass_matrix`` and ``forward_dynamics`` share one body-frame 6-D pass (:meth:`_spatial_pass`): a
Python loop over the (few) bodies propagates velocity, acceleration and the body Jacobian with
constant-basis matmuls, then RNEA's backward pass (``τ = Σ Jᵀ f``) and the CRBA
(``H = Σ Jᵀ I J``) are vectorised over bodies; ``q̈`` comes from LAPACK's Cholesky at batch <= 256
and a column-by-column one beyond. There are no in-place updates of tensors that may need
gradients, so ``torch.func`` transforms (``jacrev``, ``jacfwd``, ``vmap``) work through every
method. The RNEA partials used by ``RigidBodyDynamics.linearize`` are analytic, in world-frame
spatial algebra written with 3-vectors.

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
from dataclasses import dataclass, field

import numpy as np
import pytorch_kinematics as pk
import torch
from pytorch_kinematics.urdf_parser_py.urdf import URDF

GRAVITY = (0.0, 0.0, -9.81)


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(a) for a in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def _pose(origin) -> tuple[np.ndarray, np.ndarray]:
    if origin is None:
        return np.eye(3), np.zeros(3)
    xyz = origin.xyz if origin.xyz is not None else [0.0, 0.0, 0.0]
    rpy = origin.rpy if origin.rpy is not None else [0.0, 0.0, 0.0]
    return _rpy_matrix(rpy), np.asarray(xyz, dtype=np.float64)


@dataclass
class _Inertia:
    """Mass, first moment ``m c`` and inertia about the frame origin, in one frame (float64)."""

    mass: float = 0.0
    first_moment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    @staticmethod
    def at_point(mass: float, com: np.ndarray, inertia_com: np.ndarray) -> _Inertia:
        c = np.asarray(com, dtype=np.float64)
        i_o = inertia_com + mass * (c @ c * np.eye(3) - np.outer(c, c))
        return _Inertia(float(mass), mass * c, i_o)

    def moved(self, rot: np.ndarray, pos: np.ndarray) -> _Inertia:
        """The same inertia expressed in a parent frame where this frame has pose ``(rot, pos)``."""
        c = rot @ self.first_moment
        p = pos
        i_new = (
            rot @ self.inertia @ rot.T
            + self.mass * (p @ p * np.eye(3) - np.outer(p, p))
            - (np.outer(c, p) + np.outer(p, c) - 2.0 * (p @ c) * np.eye(3))
        )
        return _Inertia(self.mass, c + self.mass * p, i_new)

    def __add__(self, other: _Inertia) -> _Inertia:
        return _Inertia(
            self.mass + other.mass,
            self.first_moment + other.first_moment,
            self.inertia + other.inertia,
        )


# Component-major ("batch-last") 3-D algebra: vectors are ``[3, N]``, matrices ``[3, 3, N]``,
# scalars ``[N]`` (constants keep a trailing 1). Elementwise ops and reductions over the small
# leading dims then run over contiguous batch rows, several times faster on CPU than ``[N, 3]``.
def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a × b`` over the leading dim 3. Small batches: one fused kernel (per-op overhead
    dominates); large ones: six row products (several times faster on CPU than
    ``linalg.cross`` over a strided leading dim)."""
    if max(a.numel(), b.numel()) < _FUSED_CROSS_NUMEL:
        # align the trailing dims as the component-wise form does (a[i] with b[i]);
        # linalg.cross broadcasts the rest itself
        if a.ndim < b.ndim:
            a = a.reshape(3, *([1] * (b.ndim - a.ndim)), *a.shape[1:])
        elif b.ndim < a.ndim:
            b = b.reshape(3, *([1] * (a.ndim - b.ndim)), *b.shape[1:])
        return torch.linalg.cross(a, b, dim=0)
    return torch.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


_FUSED_CROSS_NUMEL = 3 * 4096
#: largest batch solved by LAPACK's batched Cholesky (beyond it the column loop is faster)
_LAPACK_MAX_BATCH = 256
#: largest batch whose spatial pass stacks all bodies (beyond: per-body loops, less memory)
_SPATIAL_STACK_MAX_BATCH = 64


def _mv(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``m @ v``."""
    return (m * v.unsqueeze(0)).sum(1)


def _mtv(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``mᵀ @ v``."""
    return (m * v.unsqueeze(1)).sum(0)


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b``."""
    return (a.unsqueeze(2) * b.unsqueeze(0)).sum(1)


def _outer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a.unsqueeze(1) * b.unsqueeze(0)


def _dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(0)


def _cholesky(h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cholesky ``H = L Lᵀ`` of ``h [n, n, N]``; returns ``L [n, n, N]`` and ``1 / diag(L) [n, N]``.

    Column by column in plain torch ops (batched LAPACK on tiny matrices is ~10x slower on CPU);
    differentiable and ``vmap``-able.
    """
    n = h.shape[0]
    cols: list[torch.Tensor] = []
    invs: list[torch.Tensor] = []
    for j in range(n):
        s = h[j:, j]
        if j:
            prev = torch.stack(cols, 1)[j:]  # [n - j, j, N]
            s = s - (prev * prev[:1]).sum(1)
        inv = torch.rsqrt(s[0])
        col = s * inv
        if j:
            col = torch.cat([col.new_zeros(j, *col.shape[1:]), col])
        cols.append(col)
        invs.append(inv)
    return torch.stack(cols, 1), torch.stack(invs)


def _cholesky_solve(chol: torch.Tensor, inv_diag: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve ``L Lᵀ X = B`` for ``B [n, R, N]`` given :func:`_cholesky`'s factors."""
    n = chol.shape[0]
    ys = []
    rem = b
    for k in range(n):
        yk = rem[0] * inv_diag[k]
        ys.append(yk)
        if k + 1 < n:
            rem = torch.addcmul(rem[1:], chol[k + 1 :, k].unsqueeze(1), yk, value=-1.0)
    xs: list[torch.Tensor] = [None] * n  # type: ignore[list-item]
    rem = torch.stack(ys)
    for k in reversed(range(n)):
        xk = rem[k] * inv_diag[k]
        xs[k] = xk
        if k:
            rem = torch.addcmul(rem[:k], chol[k, :k].unsqueeze(1), xk, value=-1.0)
    return torch.stack(xs)


def _spd_factor(h: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Cholesky factor of ``h [n, n, N]``: LAPACK on ``[N, n, n]`` for small batches (one call),
    else :func:`_cholesky`'s columns (faster than batched LAPACK on many tiny matrices)."""
    if h.shape[-1] <= _LAPACK_MAX_BATCH:
        return (torch.linalg.cholesky_ex(h.permute(2, 0, 1))[0],)
    return _cholesky(h)


def _spd_solve(factor: tuple[torch.Tensor, ...], b: torch.Tensor) -> torch.Tensor:
    """Solve ``H X = B`` for ``B [n, R, N]`` given :func:`_spd_factor`'s factor."""
    if len(factor) == 1:
        return torch.cholesky_solve(b.permute(2, 0, 1), factor[0]).permute(1, 2, 0)
    return _cholesky_solve(*factor, b)


_SKEW_GEN: dict = {}


def _skew(a: torch.Tensor) -> torch.Tensor:
    """``[a]×`` ``[3, 3, ...]`` of ``a [3, ...]`` (one matmul with a constant ``[9, 3]`` map)."""
    key = (a.dtype, a.device)
    gen = _SKEW_GEN.get(key)
    if gen is None:
        g = torch.zeros(3, 3, 3, dtype=torch.float64)
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):  # [a]×_ij = −ε_ijk a_k
            g[i, j, k], g[j, i, k] = -1.0, 1.0
        gen = _SKEW_GEN[key] = g.reshape(9, 3).to(dtype=a.dtype, device=a.device)
    return torch.matmul(gen, a.reshape(3, -1)).reshape(3, 3, *a.shape[1:])


# Spatial vectors are pairs (angular, linear) of 3-vectors, in world coordinates at the origin.
_Sp = tuple[torch.Tensor, torch.Tensor]


def _crm(a: _Sp, b: _Sp) -> _Sp:
    """Spatial motion cross product ``a × b``."""
    return _cross(a[0], b[0]), _cross(a[0], b[1]) + _cross(a[1], b[0])


def _crf(a: _Sp, f: _Sp) -> _Sp:
    """Spatial force cross product ``a ×* f``."""
    return _cross(a[0], f[0]) + _cross(a[1], f[1]), _cross(a[0], f[1])


def _sp_add(a: _Sp, b: _Sp, scale: torch.Tensor | float = 1.0) -> _Sp:
    return a[0] + scale * b[0], a[1] + scale * b[1]


def _sp_dot(a: _Sp, b: _Sp) -> torch.Tensor:
    return _dot(a[0], b[0]) + _dot(a[1], b[1])


def _sp_inertia(m: torch.Tensor, h: torch.Tensor, i_o: torch.Tensor, x: _Sp) -> _Sp:
    """Spatial inertia ``[[I_o, [h]×], [−[h]×, m]]`` (about the origin) times motion ``x``."""
    return _mv(i_o, x[0]) + _cross(h, x[1]), m * x[1] - _cross(h, x[0])


def _sp_stack(xs: list[_Sp]) -> _Sp:
    """Columns ``[3, K, N]`` of a list of spatial vectors."""
    return torch.stack([x[0] for x in xs], 1), torch.stack([x[1] for x in xs], 1)


def _sp_dot_cols(a: _Sp, cols: _Sp) -> torch.Tensor:
    """``a · col_k`` for every column -> ``[K, N]``."""
    return (a[0].unsqueeze(1) * cols[0]).sum(0) + (a[1].unsqueeze(1) * cols[1]).sum(0)


def _to_cm(x: torch.Tensor, n: int) -> torch.Tensor:
    """``[..., n]`` -> ``[n, N]``."""
    return x.reshape(-1, n).transpose(0, 1).contiguous()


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
        """Float64 6-D constants of the body-frame pass (see :meth:`_spatial_pass`).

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
        """Parse a fixed-base URDF.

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
            ValueError: unknown joint/link names, unsupported joint types, negative payload mass.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise ValueError(f"URDF path {path!r} does not exist")
        with open(path) as f:
            text = f.read()
        robot = URDF.from_xml_string(text)
        chain = pk.build_chain_from_urdf(text)  # kinematic tree (topology, joint order)
        payload_mass = float(payload_mass)
        if not payload_mass >= 0.0:
            raise ValueError(f"payload_mass must be >= 0, got {payload_mass!r}")
        offset = np.asarray(payload_offset, dtype=np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"payload_offset must be 3 finite numbers, got {payload_offset!r}")
        payload_offset = tuple(float(v) for v in offset)

        joints_by_child = {j.child: j for j in robot.joints}
        links = {link.name: link for link in robot.links}
        movable = [
            j.name for j in robot.joints if j.type in ("revolute", "continuous", "prismatic")
        ]
        bad = [
            j.name
            for j in robot.joints
            if j.type not in ("revolute", "continuous", "prismatic", "fixed")
        ]
        if bad:
            raise ValueError(
                f"unsupported joint types for {bad}: only revolute/continuous/prismatic/fixed"
            )

        def resolve(j: str | int, what: str) -> str:
            if isinstance(j, (int, np.integer)) and not isinstance(j, bool):
                if not 0 <= int(j) < len(movable):
                    raise ValueError(
                        f"{what} index {j} out of range for {len(movable)} movable joints"
                    )
                return movable[int(j)]
            if j not in movable:
                raise ValueError(
                    f"{what} {j!r} is not a movable joint of {path}; choose from {movable}"
                )
            return str(j)

        active = (
            movable
            if active_joints is None
            else [resolve(j, "active joint") for j in active_joints]
        )
        if len(set(active)) != len(active):
            raise ValueError(f"active_joints has duplicates: {active_joints!r}")
        locked_in = {
            resolve(k, "locked joint"): float(v) for k, v in (locked_positions or {}).items()
        }
        clash = set(locked_in) & set(active)
        if clash:
            raise ValueError(f"joints {sorted(clash)} are both active and locked")
        locked = {j: locked_in.get(j, 0.0) for j in movable if j not in active}

        # Depth-first traversal of the pk tree: PyBullet numbers joints in this order.
        root = chain._root
        order: list = []

        def walk(frame):
            for ch in frame.children:
                order.append(ch)
                walk(ch)

        walk(root)
        bullet_index = {fr.joint.name: k for k, fr in enumerate(order)}

        # Body index per link, pose of each link in its body's frame, merged inertia per body.
        body_of: dict[str, int] = {root.link.name: -1}
        pose_in_body: dict[str, tuple[np.ndarray, np.ndarray]] = {
            root.link.name: (np.eye(3), np.zeros(3))
        }
        names, types, parents, tree_r, tree_p, axes = [], [], [], [], [], []
        damping, effort, lower, upper, pb_idx = [], [], [], [], []
        for fr in order:
            joint = joints_by_child[fr.link.name]
            rot_o, pos_o = _pose(joint.origin)
            par_body = body_of[joint.parent]
            r_pb, p_pb = pose_in_body[joint.parent]
            rot = r_pb @ rot_o
            pos = p_pb + r_pb @ pos_o
            axis = np.asarray(
                joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], dtype=np.float64
            )
            if joint.type != "fixed":
                axis = axis / np.linalg.norm(axis)
            if joint.name in active:
                body_of[fr.link.name] = len(names)
                pose_in_body[fr.link.name] = (np.eye(3), np.zeros(3))
                names.append(joint.name)
                types.append("prismatic" if joint.type == "prismatic" else "revolute")
                parents.append(par_body)
                tree_r.append(rot)
                tree_p.append(pos)
                axes.append(axis)
                d = joint.dynamics.damping if joint.dynamics is not None else None
                damping.append(float(d) if d else 0.0)
                lim = joint.limit
                eff = float(lim.effort) if lim is not None and lim.effort else math.inf
                effort.append(eff)
                if joint.type == "continuous" or lim is None or lim.lower is None:
                    lower.append(-math.inf)
                    upper.append(math.inf)
                else:
                    lower.append(float(lim.lower))
                    upper.append(float(lim.upper))
                pb_idx.append(bullet_index[joint.name])
            else:
                if joint.name in locked:
                    val = locked[joint.name]
                    if joint.type == "prismatic":
                        pos = pos + rot @ (axis * val)
                    else:
                        rot = rot @ _axis_angle_matrix(axis, val)
                body_of[fr.link.name] = par_body
                pose_in_body[fr.link.name] = (rot, pos)

        n = len(names)
        if n == 0:
            raise ValueError(f"no active joints: {path} has movable joints {movable}")
        if joint_damping is not None:
            d_arr = (
                np.broadcast_to(np.asarray(joint_damping, dtype=np.float64), (n,))
                if np.ndim(joint_damping) == 0
                else np.asarray(joint_damping, dtype=np.float64)
            )
            if d_arr.shape != (n,) or not np.all(np.isfinite(d_arr)) or np.any(d_arr < 0):
                raise ValueError(
                    f"joint_damping must be a number or {n} numbers, finite and >= 0, "
                    f"got {joint_damping!r}"
                )
            damping = [float(v) for v in d_arr]
        inertias = [_Inertia() for _ in range(n)]
        for name, link in links.items():
            if name not in body_of:
                raise ValueError(f"link {name!r} is not connected to the root {root.link.name!r}")
            b = body_of[name]
            if b < 0 or link.inertial is None:
                continue
            ine = link.inertial
            r_i, p_i = _pose(ine.origin)
            t = ine.inertia
            i_c = np.array(
                [[t.ixx, t.ixy, t.ixz], [t.ixy, t.iyy, t.iyz], [t.ixz, t.iyz, t.izz]],
                dtype=np.float64,
            )
            local = _Inertia.at_point(float(ine.mass), p_i, r_i @ i_c @ r_i.T)
            inertias[b] = inertias[b] + local.moved(*pose_in_body[name])
        if payload_mass > 0.0:
            if payload_link is None:
                leaves = [n_ for n_ in links if n_ not in {j.parent for j in robot.joints}]
                if len(leaves) != 1:
                    raise ValueError(f"payload_link is required: the URDF has leaves {leaves}")
                payload_link = leaves[0]
            if payload_link not in body_of:
                raise ValueError(
                    f"payload_link {payload_link!r} is not a link; choose from {list(links)}"
                )
            b = body_of[payload_link]
            if b >= 0:
                pt = _Inertia.at_point(
                    payload_mass, np.asarray(payload_offset, float), np.zeros((3, 3))
                )
                inertias[b] = inertias[b] + pt.moved(*pose_in_body[payload_link])

        link_frames = {
            name: (body_of[name], *pose_in_body[name])
            for name in [root.link.name, *[fr.link.name for fr in order]]
        }
        return cls(
            joint_names=names,
            joint_types=types,
            parents=parents,
            tree_rotation=np.stack(tree_r),
            tree_translation=np.stack(tree_p),
            axes=np.stack(axes),
            mass=np.array([i.mass for i in inertias]),
            first_moment=np.stack([i.first_moment for i in inertias]),
            inertia=np.stack([i.inertia for i in inertias]),
            joint_damping=np.array(damping),
            effort_limits=np.array(effort),
            link_frames=link_frames,
            locked_positions=locked,
            pybullet_joint_indices=pb_idx,
            joint_lower=np.array(lower),
            joint_upper=np.array(upper),
            gravity=gravity,
            urdf_path=path,
            payload=(payload_mass, payload_link if payload_mass > 0.0 else None, payload_offset),
        )

    # ------------------------------------------------------------------ kinematics
    def _check(self, name: str, t: torch.Tensor) -> None:
        if not isinstance(t, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if t.ndim == 0 or t.shape[-1] != self.nq:
            raise ValueError(f"{name} must have last dim nq={self.nq}, got shape {tuple(t.shape)}")

    def _joint_transforms(
        self, q: torch.Tensor, prm: dict
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per body ``(R_i [3, 3, N], p_i [3, N])``: pose of body ``i`` in its parent's frame."""
        rots, poss = [], []
        for i in range(self.nq):
            qi = q[i]
            if self._revolute[i]:
                # R0 Rot(a, q) = R0 + sin q (R0 K) + (1 - cos q) (R0 K²)
                rots.append(
                    prm["tree_rotation"][i]
                    + torch.sin(qi) * prm["tree_rot_skew"][i]
                    + (1.0 - torch.cos(qi)) * prm["tree_rot_skew2"][i]
                )
                poss.append(prm["tree_translation"][i])
            else:
                rots.append(prm["tree_rotation"][i])
                poss.append(prm["tree_translation"][i] + qi * prm["tree_rot_axis"][i])
        return rots, poss

    def _world_poses(
        self, q: torch.Tensor, prm: dict
    ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        rots, poss = self._joint_transforms(q, prm)
        wr, wp = [], []
        for i in range(self.nq):
            par = self.parents[i]
            if par < 0:
                wr.append(rots[i])
                wp.append(poss[i])
            else:
                wr.append(_mm(wr[par], rots[i]))
                wp.append(wp[par] + _mv(wr[par], poss[i]))
        return wr, wp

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
        wr, wp = self._world_poses(_to_cm(q, self.nq), prm)
        rot = _mm(wr[b], r_l.unsqueeze(-1)).expand(3, 3, -1)
        pos = (wp[b] + _mv(wr[b], p_l.unsqueeze(-1))).expand(3, -1)
        return rot.permute(2, 0, 1).reshape(*batch, 3, 3), pos.transpose(0, 1).reshape(*batch, 3)

    def link_position(self, q: torch.Tensor, link: str) -> torch.Tensor:
        """World position ``[..., 3]`` of the origin of URDF link ``link`` (forward kinematics)."""
        return self.link_pose(q, link)[1]

    # ------------------------------------------------------------------ dynamics
    def _spatial_pass(
        self,
        q: torch.Tensor,
        qd: torch.Tensor | None,
        qdd: torch.Tensor | None,
        prm: dict,
        *,
        gravity: bool = True,
        forces: bool = True,
        mass: bool = True,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Body-frame RNEA and mass matrix in one pass over ``q, q̇, q̈ [nq, N]`` (``None`` = 0).

        The forward recursion carries, per body ``k`` in its own frame, the columns ``[v_k, a_k,
        J_k]`` (velocity, acceleration, and the body Jacobian ``J_k = [X_{k←j} S_j]_j``, zero for
        non-ancestors ``j``): ``cols_k = X_k cols_parent + [S_k q̇_k, S_k q̈_k + q̇_k v_k × S_k,
        S_k e_kᵀ]``. The rest is vectorised over bodies: ``f_k = I_k a_k + v_k ×* I_k v_k``,
        ``τ = Σ_k J_kᵀ f_k`` (RNEA's backward pass) and ``H = Σ_k J_kᵀ I_k J_k`` (CRBA).
        Returns ``(τ [nq, N] or None, H [nq, nq, N] or None)``.
        """
        sp = prm["sp"]
        n = self.nq
        sin_q = torch.sin(q).unbind(0) if any(self._revolute) else None
        cos_q = (1.0 - torch.cos(q)).unbind(0) if any(self._revolute) else None
        q_l = q.unbind(0)
        world = sp["world"] if gravity else torch.zeros_like(sp["world"])
        qd_l = qd.unbind(0) if qd is not None else None
        qdd_l = qdd.unbind(0) if qdd is not None else None
        n_samples = q.shape[1]
        # cols[k] [6, 3 + k, N]: v_k, a_k, J_k columns 0..k (later columns are zero)
        cols: list[torch.Tensor] = []
        for k in range(n):
            par = self.parents[k]
            src = world if par < 0 else cols[par]
            y = torch.matmul(sp["X_basis"][k], src.flatten(1)).unflatten(1, src.shape[1:])
            y = y.unflatten(0, (-1, 6))  # X0 src, X1 src, ...
            if self._revolute[k]:
                new = torch.addcmul(torch.addcmul(y[0], y[1], sin_q[k]), y[2], cos_q[k])
            else:
                new = torch.addcmul(y[0], y[1], q_l[k])
            s_k = sp["S_list"][k]
            v, a = new[:, 0], new[:, 1]
            if qd_l is not None:
                v = torch.addcmul(v, s_k, qd_l[k])
                a = torch.addcmul(a, torch.matmul(sp["vel_prod_list"][k], v), qd_l[k])
            if qdd_l is not None:
                a = torch.addcmul(a, s_k, qdd_l[k])
            parts = [torch.stack([v, a], 1)]
            if par >= 0:
                parts.append(new[:, 2:])
            gap = k - 1 - par  # columns of non-ancestors between the parent and k
            if gap:
                parts.append(v.new_zeros(6, gap, v.shape[-1]))
            parts.append(s_k.expand(6, n_samples).unsqueeze(1))
            cols.append(torch.cat(parts, 1))
        # small batches: everything stacked over bodies (fewest ops); large ones: per body on
        # the trimmed columns 0..k (no big broadcast temporaries, about half the flops)
        stacked = n_samples <= _SPATIAL_STACK_MAX_BATCH
        if stacked:
            c_all = torch.stack(
                [
                    torch.nn.functional.pad(c, (0, 0, 0, n - 1 - k)) if k < n - 1 else c
                    for k, c in enumerate(cols)
                ]
            )  # [n, 6, 2 + n, N]
            va = c_all[:, :, :2]
            jac = c_all[:, :, 2:]  # [n (body), 6, n (joint), N]
        else:
            va = torch.stack([c[:, :2] for c in cols])
        tau = h_mat = None
        if forces:
            iva = torch.matmul(sp["inertia6"], va.flatten(2)).unflatten(2, (2, -1))
            vel, mom = va[:, :, 0], iva[:, :, 0]  # [n, 6, N]: v, I v
            # v ×* (I v) = (w × n + v × f, w × f) for v = (w, v), I v = (n, f)
            wx = torch.linalg.cross(vel[:, None, :3], mom.unflatten(1, (2, 3)), dim=2)
            vf = torch.linalg.cross(vel[:, 3:], mom[:, 3:], dim=1)
            f = iva[:, :, 1] + wx.flatten(1, 2)
            f = f + torch.nn.functional.pad(vf, (0, 0, 0, 3))
            if stacked:
                tau = (jac * f.unsqueeze(2)).sum(1).sum(0)  # chained sums: ~4x faster
            else:
                f_l = f.unbind(0)
                for k in range(n):
                    tk = (cols[k][:, 2:] * f_l[k].unsqueeze(1)).sum(0)
                    tk = torch.nn.functional.pad(tk, (0, 0, 0, n - 1 - k))
                    tau = tk if tau is None else tau + tk
        if mass:
            if stacked:
                ij = torch.matmul(sp["inertia6"], jac.flatten(2)).unflatten(2, (n, n_samples))
                h_mat = (jac.unsqueeze(3) * ij.unsqueeze(2)).sum(1).sum(0)
            else:
                for k in range(n):
                    jk = cols[k][:, 2:]  # [6, k + 1, N]
                    ijk = torch.matmul(sp["inertia6"][k], jk.flatten(1)).view_as(jk)
                    hk = (jk.unsqueeze(2) * ijk.unsqueeze(1)).sum(0)
                    hk = torch.nn.functional.pad(hk, (0, 0, 0, n - 1 - k, 0, n - 1 - k))
                    h_mat = hk if h_mat is None else h_mat + hk
        return tau, h_mat

    def _rnea(
        self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, prm: dict, gravity: bool = True
    ) -> torch.Tensor:
        """RNEA on component-major ``[nq, N]`` inputs; returns ``τ [nq, N]``."""
        return self._spatial_pass(q, qd, qdd, prm, gravity=gravity, mass=False)[0]

    def _crba(self, q: torch.Tensor, prm: dict) -> torch.Tensor:
        """Mass matrix ``H [nq, nq, N]`` on ``q [nq, N]``."""
        return self._spatial_pass(q, None, None, prm, forces=False)[1]

    def _forward_dynamics(
        self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, prm: dict
    ) -> torch.Tensor:
        """``q̈ [N, nq]`` (batch first) from component-major ``q, q̇, τ [nq, N]``.

        Small batches: LAPACK Cholesky on ``[N, nq, nq]`` (one call); large ones: the
        column-by-column :func:`_cholesky` on ``[nq, nq, N]`` (faster than batched LAPACK).
        """
        bias, h_mat = self._spatial_pass(q, qd, None, prm)
        rhs = tau - prm["sp"]["damping"] * qd - bias
        return _spd_solve(_spd_factor(h_mat), rhs.unsqueeze(1)).squeeze(1).transpose(0, 1)

    # ---- world-frame pass, vectorised over the bodies (body index = dim 1 of [3, n, N]) ----
    def _tree_accumulate(self, x: torch.Tensor, dim: int) -> torch.Tensor:
        """Sum of ``x`` over each body's ancestors and itself (root -> body)."""
        if self._is_chain:
            return x.cumsum(dim)
        parts = x.unbind(dim)
        out: list[torch.Tensor] = []
        for i, par in enumerate(self.parents):
            out.append(parts[i] if par < 0 else out[par] + parts[i])
        return torch.stack(out, dim)

    def _subtree_sum(self, x: torch.Tensor, dim: int) -> torch.Tensor:
        """Sum of ``x`` over each body's subtree (itself and its descendants)."""
        if self._is_chain:
            return x.flip(dim).cumsum(dim).flip(dim)
        out = list(x.unbind(dim))
        for i in reversed(range(self.nq)):
            par = self.parents[i]
            if par >= 0:
                out[par] = out[par] + out[i]
        return torch.stack(out, dim)

    def _world_terms(
        self, q: torch.Tensor, qd: torch.Tensor, prm: dict, derivatives: bool = True
    ) -> dict:
        """World-frame spatial quantities that do not depend on ``q̈``, stacked over bodies.

        Vectors ``[3, n, N]``, matrices ``[3, 3, n, N]``: motion axes ``S``, velocities ``v``,
        velocity-product + gravity accelerations ``a⁰`` (at ``q̈ = 0``), ``w = S × v``, inertias
        ``(m, h, I_o)`` about the world origin, momenta, ``B`` blocks (``b22 = 0``), their
        subtree sums (suffix ``C``) and ``u = I^C S``.
        """
        wr, wp = self._world_poses(q, prm)
        n_samples = q.shape[1]
        rot = torch.stack([r.expand(3, 3, n_samples) for r in wr], 2)  # [3, 3, n, N]
        pos = torch.stack([p.expand(3, n_samples) for p in wp], 1)  # [3, n, N]
        c = prm["stack"]
        eye = c["eye"]
        ax = _mv(rot, c["axes"])
        rev = c["revolute"]  # [n, 1]: 1 revolute, 0 prismatic
        s = (ax * rev, _cross(pos, ax) * rev + ax * (1.0 - rev))
        vel = (self._tree_accumulate(s[0] * qd, 1), self._tree_accumulate(s[1] * qd, 1))
        vs = _crm(vel, s)
        g = (-prm["gravity"]).unsqueeze(1)  # [3, 1, 1]
        a0 = (self._tree_accumulate(vs[0] * qd, 1), self._tree_accumulate(vs[1] * qd, 1) + g)
        m = c["mass"]  # [n, 1]
        cm = _mv(rot, c["first_moment"])
        h = cm + m * pos
        i_o = (
            _mm(_mm(rot, c["inertia"]), rot.transpose(0, 1))
            + m * (_dot(pos, pos) * eye - _outer(pos, pos))
            - (_outer(cm, pos) + _outer(pos, cm) - 2.0 * _dot(pos, cm) * eye)
        )
        mom = _sp_inertia(m, h, i_o, vel)
        t = {"s": s, "v": vel, "a0": a0, "mom": mom, "m": m, "h": h, "io": i_o}
        t["mC"] = self._subtree_sum(m, 0)
        t["hC"] = self._subtree_sum(h, 1)
        t["ioC"] = self._subtree_sum(i_o, 2)
        t["u"] = _sp_inertia(t["mC"], t["hC"], t["ioC"], s)  # I^C_j S_j
        if not derivatives:
            return t
        # X = crf(v) I6 = [[W I_o − V [h]×, W [h]× + m V], [−W [h]×, m W]];
        # B = X + Xᵀ + [[−[n]×, −[f]×], [−[f]×, 0]] with (n, f) the momentum
        hs = _skew(h)
        w_hs = _cross(vel[0], hs)
        x11 = _cross(vel[0], i_o) - _cross(vel[1], hs)
        x12 = w_hs + m * _skew(vel[1])
        fsk = _skew(mom[1])
        b11 = x11 + x11.transpose(0, 1) - _skew(mom[0])
        b12 = x12 - w_hs.transpose(0, 1) - fsk
        t["w"] = _crm(s, vel)
        t["b11C"] = self._subtree_sum(b11, 2)
        t["b12C"] = self._subtree_sum(b12, 2)
        # b21 = b12ᵀ − 2 [f]× per body, hence for the subtree sums too
        t["b21C"] = t["b12C"].transpose(0, 1) - 2.0 * _skew(self._subtree_sum(mom[1], 1))
        return t

    @staticmethod
    def _pair_dot(a: _Sp, b: _Sp) -> torch.Tensor:
        """``a_j · b_k`` for all body pairs: ``[n, n, N]``, as six accumulated outer products
        (no ``[3, n, n, N]`` temporaries: ~10% off ``linearize`` on kuka7)."""
        shape = torch.broadcast_shapes(
            *((*t.shape[1:2], 1, *t.shape[2:]) for t in a), *((1, *t.shape[1:]) for t in b)
        )
        out = None
        for x, y in zip(a, b, strict=True):
            for c in range(3):
                xa, yb = x[c].unsqueeze(1), y[c].unsqueeze(0)
                if out is None:
                    out = xa * yb
                    if out.shape != shape:
                        out = out.expand(shape).clone()
                else:
                    out.addcmul_(xa, yb)
        return out

    def _world_mass_matrix(self, t: dict) -> torch.Tensor:
        """``H [nq, nq, N]``: ``H_jk = (I^C_j S_j) · S_k`` for ``k ⪯ j`` (world-frame CRBA)."""
        pair = self._pair_dot(t["u"], t["s"])
        lower = self._anc_or_self.to(pair.device).unsqueeze(-1)  # [j, k]: k ⪯ j
        upper = self._anc_or_self.T.to(pair.device).unsqueeze(-1)
        zero = torch.zeros((), dtype=pair.dtype, device=pair.device)
        return torch.where(lower, pair, torch.where(upper, pair.transpose(0, 1), zero))

    def _world_rnea(self, t: dict, qdd: torch.Tensor | None) -> tuple[torch.Tensor, _Sp, _Sp]:
        """``τ [nq, N]`` at ``q̈`` (``None`` = 0), the accelerations and subtree forces ``F^C``."""
        acc = t["a0"]
        if qdd is not None:
            s = t["s"]
            acc = (
                acc[0] + self._tree_accumulate(s[0] * qdd, 1),
                acc[1] + self._tree_accumulate(s[1] * qdd, 1),
            )
        f = _sp_add(_sp_inertia(t["m"], t["h"], t["io"], acc), _crf(t["v"], t["mom"]))
        fc = (self._subtree_sum(f[0], 1), self._subtree_sum(f[1], 1))
        return _sp_dot(t["s"], fc), acc, fc

    def _world_derivatives(self, t: dict, acc: _Sp, fc: _Sp) -> tuple[torch.Tensor, torch.Tensor]:
        """``∂τ/∂q``, ``∂τ/∂q̇`` ``[nq, nq, N]`` from :meth:`_world_terms` / :meth:`_world_rnea`."""
        s, w, u = t["s"], t["w"], t["u"]
        b11, b12, b21 = t["b11C"], t["b12C"], t["b21C"]

        def inertia_c(x: _Sp) -> _Sp:
            return _sp_inertia(t["mC"], t["hC"], t["ioC"], x)

        def b_c(x: _Sp) -> _Sp:
            return _mv(b11, x[0]) + _mv(b12, x[1]), _mv(b21, x[0])

        psi = _sp_add(_crm(s, acc), _crm(w, t["v"]), -1.0)
        bt = (_mtv(b11, s[0]) + _mtv(b21, s[1]), _mtv(b12, s[0]))  # B^C_jᵀ S_j
        # k ⪯ j: row j
        low_q = -(self._pair_dot(u, psi) + self._pair_dot(bt, w))
        low_v = self._pair_dot(bt, s) - 2.0 * self._pair_dot(u, w)
        # k ≻ j: column k, through S_j · Y_k, S_j · Z_k
        y = _sp_add(_sp_add(_crf(s, fc), inertia_c(psi), -1.0), b_c(w), -1.0)
        z = _sp_add(b_c(s), inertia_c(w), -2.0)
        up_q = self._pair_dot(s, y)
        up_v = self._pair_dot(s, z)
        lower = self._anc_or_self.to(low_q.device).unsqueeze(-1)
        upper = self._strict_desc.to(low_q.device).unsqueeze(-1)  # [j, k]: k ≻ j
        zero = torch.zeros((), dtype=low_q.dtype, device=low_q.device)
        d_q = torch.where(lower, low_q, torch.where(upper, up_q, zero))
        d_v = torch.where(lower, low_v, torch.where(upper, up_v, zero))
        return d_q, d_v

    def _rnea_derivatives(
        self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, prm: dict
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``τ [nq, N]``, ``∂τ/∂q [nq, nq, N]``, ``∂τ/∂q̇ [nq, nq, N]`` (row = τ index).

        Analytic, in world-frame spatial algebra (in the spirit of Carpentier & Mansard, RSS 2018).
        With ``S_k`` the world motion axis of joint ``k``, a change of ``q_k`` moves the subtree of
        ``k`` rigidly (``∂S_j/∂q_k = S_k × S_j``). With ``w_k = S_k × v_k``,
        ``Ψ_k = S_k × a_k − w_k × v_k``, ``B_i = v_i ×* I_i − I_i v_i × + (· ×* h_i)`` and the
        subtree sums ``I^C``, ``B^C``, ``F^C``:
        ``∂τ_j/∂q_k = −S_j·(I^C_j Ψ_k + B^C_j w_k)``, ``∂τ_j/∂q̇_k = S_j·(B^C_j S_k − 2 I^C_j w_k)``
        for ``k ⪯ j``, and ``∂τ_j/∂q_k = S_j·(S_k ×* F^C_k − I^C_k Ψ_k − B^C_k w_k)``,
        ``∂τ_j/∂q̇_k = S_j·(B^C_k S_k − 2 I^C_k w_k)`` for ``k ≻ j``. ``B_i`` is kept as 3x3 blocks
        (``B_22 = 0``); everything else is vectors, so the cost is O(nq²) small vector ops.
        """
        t = self._world_terms(q, qd, prm)
        tau, acc, fc = self._world_rnea(t, qdd)
        return (tau, *self._world_derivatives(t, acc, fc))

    def _forward_dynamics_derivatives(
        self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, prm: dict
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
        """World-frame pass: ``q̈``, the :func:`_spd_factor` of ``H``, ``∂ID/∂q``, ``∂ID/∂q̇``."""
        t = self._world_terms(q, qd, prm)
        bias, _, _ = self._world_rnea(t, None)
        damping = prm["damping"]
        factor = _spd_factor(self._world_mass_matrix(t))
        rhs = tau - damping * qd - bias
        qdd = _spd_solve(factor, rhs.unsqueeze(1)).squeeze(1)
        _, acc, fc = self._world_rnea(t, qdd)
        d_q, d_v = self._world_derivatives(t, acc, fc)
        return qdd, factor, d_q, d_v

    def inverse_dynamics_derivatives(
        self, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Analytic ``∂τ/∂q`` and ``∂τ/∂q̇`` ``[..., nq, nq]`` of :meth:`inverse_dynamics`."""
        self._check("q", q)
        self._check("qd", qd)
        self._check("qdd", qdd)
        batch, (qc, qdc, qddc) = self._flat(q, qd, qdd)
        _, d_q, d_v = self._rnea_derivatives(qc, qdc, qddc, self._params(qc))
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
        tau = self._rnea(qc, qdc, qddc, self._params(qc), gravity)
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
        h = self._crba(qc, self._params(qc))
        return h.permute(2, 0, 1).reshape(*batch, self.nq, self.nq)

    def forward_dynamics(
        self, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor
    ) -> torch.Tensor:
        """``q̈ = H(q)⁻¹ (τ − D q̇ − b(q, q̇))`` by a batched Cholesky solve, ``[..., nq]``.

        Body-frame RNEA + CRBA in one pass (:meth:`_spatial_pass`): local coordinates keep float32
        errors ~200x smaller than the world-frame pass of ``linearize`` (whose moments about the
        world origin cancel).
        """
        self._check("q", q)
        self._check("qd", qd)
        self._check("tau", tau)
        batch, (qc, qdc, tc) = self._flat(q, qd, tau)
        qdd = self._forward_dynamics(qc, qdc, tc, self._params(qc))
        return qdd.reshape(*batch, self.nq)

    def extra_repr(self) -> str:
        return f"nq={self.nq}, joints={self.joint_names}, locked={self.locked_positions}"
