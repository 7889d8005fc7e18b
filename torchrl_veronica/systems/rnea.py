"""Recursive Newton-Euler (RNEA) in body coordinates, sharing its forward pass with the CRBA.

One body-frame 6-D pass (:func:`spatial_pass`): a Python loop over the (few) bodies propagates
velocity, acceleration and the body Jacobian with constant-basis matmuls (the ``X_basis`` of
:attr:`.KinematicTree.spatial`), then RNEA's backward pass (``τ = Σ Jᵀ f``) and the CRBA
(``H = Σ Jᵀ I J``, :mod:`.crba`) are vectorised over bodies. Motion vectors ``(ω, v)`` give the
angular velocity and the velocity of the frame origin, both in body coordinates. No in-place
updates of tensors that may need gradients, so ``torch.func`` transforms work through it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from .kinematic_tree import KinematicTree

#: largest batch whose spatial pass stacks all bodies (beyond: per-body loops, less memory)
_SPATIAL_STACK_MAX_BATCH = 64


def spatial_pass(
    tree: KinematicTree,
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
    n = tree.nq
    sin_q = torch.sin(q).unbind(0) if any(tree.revolute) else None
    cos_q = (1.0 - torch.cos(q)).unbind(0) if any(tree.revolute) else None
    q_l = q.unbind(0)
    world = sp["world"] if gravity else torch.zeros_like(sp["world"])
    qd_l = qd.unbind(0) if qd is not None else None
    qdd_l = qdd.unbind(0) if qdd is not None else None
    n_samples = q.shape[1]
    # cols[k] [6, 3 + k, N]: v_k, a_k, J_k columns 0..k (later columns are zero)
    cols: list[torch.Tensor] = []
    for k in range(n):
        par = tree.parents[k]
        src = world if par < 0 else cols[par]
        y = torch.matmul(sp["X_basis"][k], src.flatten(1)).unflatten(1, src.shape[1:])
        y = y.unflatten(0, (-1, 6))  # X0 src, X1 src, ...
        if tree.revolute[k]:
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


def inverse_dynamics(
    tree: KinematicTree,
    q: torch.Tensor,
    qd: torch.Tensor,
    qdd: torch.Tensor,
    prm: dict,
    gravity: bool = True,
) -> torch.Tensor:
    """RNEA on component-major ``[nq, N]`` inputs; returns ``τ [nq, N]``."""
    return spatial_pass(tree, q, qd, qdd, prm, gravity=gravity, mass=False)[0]
