"""The constants of a fixed-base kinematic tree, read by the rigid-body algorithms.

As Pinocchio's ``Model``: :class:`KinematicTree` holds what does not change with the state (the
topology, the joints, the placements, the inertias, gravity), built once from the URDF
(:func:`.urdf_parser.parse_urdf` gives the arrays, :meth:`KinematicTree.build` the tree); the
algorithms (:mod:`.kinematics`, :mod:`.rnea`, :mod:`.crba`, :mod:`.rnea_derivatives`) are free
functions of a tree and the state, and :class:`~torchrl_veronica.systems.RigidBodyModel` holds a
tree and calls them. Bodies are numbered in topological order (a parent before its children);
body ``i`` moves with active joint ``i``, its frame is the URDF child-link frame of that joint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass(frozen=True, eq=False)
class KinematicTree:
    """A fixed-base tree of ``nq`` bodies, each moved by one revolute or prismatic joint.

    Every tensor is float64 on the CPU, indexed by body first; :meth:`constants` gives them in
    another dtype/device, laid out for the component-major algorithms (batch last).

    Attributes:
        parents: parent body of each body (``-1``: the fixed base), topologically ordered.
        joint_types: ``"revolute"`` or ``"prismatic"`` per body.
        revolute: ``joint_types[i] == "revolute"``.
        children: the child bodies of each body.
        ancestors: the ancestors of each body, root first (the parent last).
        is_chain: ``parents == [-1, 0, 1, ...]`` (the algorithms use cumulative sums then).
        ancestor_or_self: ``[nq, nq]`` bool, ``[j, k]``: ``k`` is ``j`` or an ancestor of ``j``.
        strict_descendant: ``[nq, nq]`` bool, ``[j, k]``: ``k`` is a descendant of ``j``
            (``ancestor_or_self.T`` without the diagonal).
        tree_rotation, tree_translation: ``[nq, 3, 3]``, ``[nq, 3]``: the joint placement, pose
            of body ``i`` in its parent's frame at ``q_i = 0`` (``R0``, ``p0``).
        axes: ``[nq, 3]`` unit joint axes ``a`` in the body frame: the pose at ``q_i`` is
            ``(R0 Rot(a, q_i), p0)`` (revolute) or ``(R0, p0 + q_i R0 a)`` (prismatic).
        tree_rot_skew, tree_rot_skew2, tree_rot_axis: ``R0 [a]×``, ``R0 [a]×²`` ``[nq, 3, 3]``
            and ``R0 a`` ``[nq, 3]`` (``R0 Rot(a, q) = R0 + sin q R0 [a]× + (1 − cos q) R0
            [a]×²``).
        mass, first_moment, inertia: ``[nq]``, ``[nq, 3]``, ``[nq, 3, 3]``: each body's mass
            ``m``, first moment ``m c`` and rotational inertia about its frame origin, in its frame
            (fixed and locked subtrees merged in, the payload included).
        joint_damping: ``[nq]`` viscous damping ``d`` (``τ_damp = −d q̇``).
        gravity: ``[3]`` world gravity.
        link_names: every URDF link with a frame, in the order of ``link_rotation``.
        link_body: ``{link: body}`` the link is rigidly attached to (``-1``: the base).
        link_rotation, link_translation: ``[n_links, 3, 3]``, ``[n_links, 3]``: the pose of each
            link's frame in its body's frame.
        spatial: the 6-D constants of the body-frame pass (:func:`.rnea.spatial_pass`), motion
            vectors ``(ω, v)``: ``"basis"`` ``[4, nq, 6, 6, 1]`` (``X_i = X0 + sin q X1 +
            (1 − cos q) X2 + q X3`` maps parent to body coordinates), ``"S"`` ``[nq, 6, 1]``
            (motion subspaces), ``"vel_prod"`` ``[nq, 6, 6, 1]`` (``v × S q̇ = q̇ vel_prod v``),
            ``"inertia6"`` ``[nq, 6, 6]`` (spatial inertias), ``"world"`` ``[6, 2, 1]`` (the
            base's ``(v, a) = (0, −g)``: gravity as a base acceleration).
    """

    parents: tuple[int, ...]
    joint_types: tuple[str, ...]
    revolute: tuple[bool, ...]
    children: tuple[tuple[int, ...], ...]
    ancestors: tuple[tuple[int, ...], ...]
    is_chain: bool
    ancestor_or_self: torch.Tensor
    strict_descendant: torch.Tensor
    tree_rotation: torch.Tensor
    tree_translation: torch.Tensor
    axes: torch.Tensor
    tree_rot_skew: torch.Tensor
    tree_rot_skew2: torch.Tensor
    tree_rot_axis: torch.Tensor
    mass: torch.Tensor
    first_moment: torch.Tensor
    inertia: torch.Tensor
    joint_damping: torch.Tensor
    gravity: torch.Tensor
    link_names: tuple[str, ...]
    link_body: Mapping[str, int]
    link_rotation: torch.Tensor
    link_translation: torch.Tensor
    spatial: Mapping[str, torch.Tensor]
    _cache: dict = field(default_factory=dict, init=False, repr=False)

    @property
    def nq(self) -> int:
        """Number of bodies (= active joints)."""
        return len(self.parents)

    @classmethod
    def build(
        cls,
        *,
        parents: Sequence[int],
        joint_types: Sequence[str],
        tree_rotation: np.ndarray,
        tree_translation: np.ndarray,
        axes: np.ndarray,
        mass: np.ndarray,
        first_moment: np.ndarray,
        inertia: np.ndarray,
        joint_damping: np.ndarray,
        gravity: Sequence[float],
        link_frames: Mapping[str, tuple[int, np.ndarray, np.ndarray]],
    ) -> KinematicTree:
        """The tree of :func:`.urdf_parser.parse_urdf`'s arrays (float64 copies); derives the
        topology masks, the rotation terms and the spatial constants.

        Raises:
            ValueError: no body, or ``parents`` not topologically ordered.
        """
        n = len(parents)
        if n == 0:
            raise ValueError("a RigidBodyModel needs at least one active joint, got none")
        for i, p in enumerate(parents):
            if not -1 <= p < i:
                raise ValueError(
                    f"parents must be topologically ordered (-1 = world), got {list(parents)}"
                )
        ancestors: list[tuple[int, ...]] = []  # root -> parent, per body
        for i in range(n):
            par = parents[i]
            ancestors.append(() if par < 0 else (*ancestors[par], par))
        anc = torch.zeros(n, n, dtype=torch.bool)  # [j, k]: k is j or an ancestor of j
        for j in range(n):
            anc[j, [*ancestors[j], j]] = True
        dt = torch.float64

        def f64(x) -> torch.Tensor:
            return torch.as_tensor(x, dtype=dt).clone()

        rot0, ax = f64(tree_rotation), f64(axes)
        zero = torch.zeros(n, dtype=dt)
        skew = torch.stack(
            [
                torch.stack([zero, -ax[:, 2], ax[:, 1]], -1),
                torch.stack([ax[:, 2], zero, -ax[:, 0]], -1),
                torch.stack([-ax[:, 1], ax[:, 0], zero], -1),
            ],
            -2,
        )
        revolute = tuple(t == "revolute" for t in joint_types)
        consts = {
            "tree_translation": f64(tree_translation),
            "mass": f64(mass),
            "first_moment": f64(first_moment),
            "inertia": f64(inertia),
            "gravity": f64(gravity),
        }
        return cls(
            parents=tuple(parents),
            joint_types=tuple(joint_types),
            revolute=revolute,
            children=tuple(tuple(j for j in range(n) if parents[j] == i) for i in range(n)),
            ancestors=tuple(ancestors),
            is_chain=list(parents) == list(range(-1, n - 1)),
            ancestor_or_self=anc,
            strict_descendant=anc.T & ~torch.eye(n, dtype=torch.bool),  # [j, k]: k ≻ j
            tree_rotation=rot0,
            axes=ax,
            tree_rot_skew=rot0 @ skew,
            tree_rot_skew2=rot0 @ skew @ skew,
            tree_rot_axis=(rot0 @ ax.unsqueeze(-1)).squeeze(-1),
            joint_damping=f64(joint_damping),
            link_names=tuple(link_frames),
            link_body={name: int(b) for name, (b, _, _) in link_frames.items()},
            link_rotation=f64(np.stack([r for _, r, _ in link_frames.values()])),
            link_translation=f64(np.stack([p for _, _, p in link_frames.values()])),
            spatial=_spatial_constants(revolute, rot0, ax, **consts),
            **consts,
        )

    def constants(self, like: torch.Tensor) -> dict:
        """The constants in ``like``'s dtype/device, as the algorithms read them (cached).

        Per body, component-major with a trailing 1 (``"tree_rotation"`` ... ``"inertia"``:
        tuples over bodies of ``[3, 3, 1]`` / ``[3, 1]``; ``"mass"``: of scalars), ``"gravity"``
        ``[3, 1]``, ``"eye"`` ``[3, 3, 1]``, ``"damping"`` ``[nq, 1]``, ``"link_rotation"`` /
        ``"link_translation"`` (as the fields); ``"stack"``: per-body constants stacked on the
        body dim for ``[3, nq, N]`` tensors (:mod:`.rnea_derivatives`); ``"sp"``: :attr:`spatial`
        with ``"X_basis"`` (per body ``[nb * 6, 6]``: ``X0``, then ``X1, X2`` (revolute) or
        ``X3`` (prismatic)), ``"S_list"``, ``"vel_prod_list"`` and ``"damping"``.
        Cast from the float64 fields, so a ``.float()`` model loses no precision.
        """
        key = (like.dtype, like.device)
        prm = self._cache.get(key)
        if prm is None:
            prm = self._cache[key] = self._cast(like.dtype, like.device)
        return prm

    def _cast(self, dtype: torch.dtype, device: torch.device) -> dict:
        kw = {"device": device, "dtype": dtype}
        per_body = (
            "tree_rotation",
            "tree_rot_skew",
            "tree_rot_skew2",
            "tree_translation",
            "tree_rot_axis",
            "axes",
            "first_moment",
            "inertia",
        )
        prm = {k: getattr(self, k).to(**kw).unsqueeze(-1).unbind(0) for k in per_body}
        prm["mass"] = self.mass.to(**kw).unbind(0)
        prm["gravity"] = self.gravity.to(**kw).unsqueeze(-1)
        prm["eye"] = torch.eye(3, **kw).unsqueeze(-1)
        prm["damping"] = self.joint_damping.to(**kw).unsqueeze(-1)
        prm["link_rotation"] = self.link_rotation.to(**kw)
        prm["link_translation"] = self.link_translation.to(**kw)
        rev = torch.tensor(self.revolute, **kw).unsqueeze(-1)
        prm["stack"] = {  # per-body constants stacked on the body dim, for [3, n, N] tensors
            "axes": self.axes.to(**kw).T.unsqueeze(-1),
            "first_moment": self.first_moment.to(**kw).T.unsqueeze(-1),
            "inertia": self.inertia.to(**kw).permute(1, 2, 0).unsqueeze(-1),
            "mass": self.mass.to(**kw).unsqueeze(-1),
            "revolute": rev,
            "eye": torch.eye(3, **kw)[:, :, None, None],
        }
        sp = {k: v.to(**kw) for k, v in self.spatial.items()}
        basis = sp.pop("basis").squeeze(-1)  # [4, n, 6, 6]
        sp["X_basis"] = [  # [nb * 6, 6]: X0, then sin/1-cos (revolute) or q (prismatic)
            (basis[[0, 1, 2], i] if rev else basis[[0, 3], i]).reshape(-1, 6)
            for i, rev in enumerate(self.revolute)
        ]
        sp["S_list"] = sp["S"].unbind(0)
        sp["vel_prod_list"] = sp["vel_prod"].squeeze(-1).unbind(0)
        sp["damping"] = self.joint_damping.to(**kw).unsqueeze(-1)
        prm["sp"] = sp
        return prm


def _spatial_constants(
    revolute: Sequence[bool],
    tree_rotation: torch.Tensor,
    axes: torch.Tensor,
    *,
    tree_translation: torch.Tensor,
    mass: torch.Tensor,
    first_moment: torch.Tensor,
    inertia: torch.Tensor,
    gravity: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Float64 6-D constants of the body-frame pass (:attr:`KinematicTree.spatial`).

    Motion vectors are ``(ω, v)``; ``X_i = [[E, 0], [−E [p]×, E]]`` maps parent to body ``i``
    coordinates (``E = Rᵀ``), affine in ``(sin q, 1 − cos q)`` for a revolute joint
    (``R = R0 Rot(a, q)``) and in ``q`` for a prismatic one (``p = p0 + q R0 a``):
    ``X_i = X0 + sin q X1 + (1 − cos q) X2 + q X3``.
    """
    n = len(revolute)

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
    rot0 = tree_rotation.numpy()
    pos0 = tree_translation.numpy()
    ax = axes.numpy()
    for i in range(n):
        r0, p0, a = rot0[i], pos0[i], ax[i]
        k = skew(a)
        basis[0, i] = xmat(r0.T, p0)
        if revolute[i]:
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
        hs = skew(first_moment[i].numpy())
        inertia6[i, :3, :3] = inertia[i].numpy()
        inertia6[i, :3, 3:] = hs
        inertia6[i, 3:, :3] = -hs
        inertia6[i, 3:, 3:] = float(mass[i]) * np.eye(3)
    world = np.zeros((2 + n, 6))
    world[1, 3:] = -gravity.numpy()  # a_0 = −g: gravity as a base acceleration
    t = torch.as_tensor
    return {
        "basis": t(basis).unsqueeze(-1),  # [4, n, 6, 6, 1]
        "S": t(s_axes).unsqueeze(-1),  # [n, 6, 1]
        "vel_prod": t(vel_prod).unsqueeze(-1),  # [n, 6, 6, 1]
        "inertia6": t(inertia6),  # [n, 6, 6]
        "world": t(world[:2]).T.unsqueeze(-1).contiguous(),  # [6, 2, 1]: (v, a) = (0, −g)
    }
