"""Analytic partial derivatives of the RNEA and of forward dynamics (world-frame pass).

In world-frame spatial algebra written with 3-vectors (in the spirit of Carpentier & Mansard,
RSS 2018, Pinocchio's ``rnea-derivatives``), vectorised over the bodies: vectors ``[3, n, N]``,
matrices ``[3, 3, n, N]`` (body index = dim 1). Used by ``RigidBodyDynamics.linearize``; the
world-frame mass matrix here reuses the same terms.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .cholesky import spd_factor, spd_solve
from .kinematics import world_poses
from .spatial import (
    Sp,
    crf,
    crm,
    cross,
    dot,
    mm,
    mtv,
    mv,
    outer,
    skew,
    sp_add,
    sp_dot,
    sp_inertia,
)

if TYPE_CHECKING:
    from .kinematic_tree import KinematicTree


def tree_accumulate(tree: KinematicTree, x: torch.Tensor, dim: int) -> torch.Tensor:
    """Sum of ``x`` over each body's ancestors and itself (root -> body)."""
    if tree.is_chain:
        return x.cumsum(dim)
    parts = x.unbind(dim)
    out: list[torch.Tensor] = []
    for i, par in enumerate(tree.parents):
        out.append(parts[i] if par < 0 else out[par] + parts[i])
    return torch.stack(out, dim)


def subtree_sum(tree: KinematicTree, x: torch.Tensor, dim: int) -> torch.Tensor:
    """Sum of ``x`` over each body's subtree (itself and its descendants)."""
    if tree.is_chain:
        return x.flip(dim).cumsum(dim).flip(dim)
    out = list(x.unbind(dim))
    for i in reversed(range(tree.nq)):
        par = tree.parents[i]
        if par >= 0:
            out[par] = out[par] + out[i]
    return torch.stack(out, dim)


def world_terms(
    tree: KinematicTree, q: torch.Tensor, qd: torch.Tensor, prm: dict, derivatives: bool = True
) -> dict:
    """World-frame spatial quantities that do not depend on ``q̈``, stacked over bodies.

    Vectors ``[3, n, N]``, matrices ``[3, 3, n, N]``: motion axes ``S``, velocities ``v``,
    velocity-product + gravity accelerations ``a⁰`` (at ``q̈ = 0``), ``w = S × v``, inertias
    ``(m, h, I_o)`` about the world origin, momenta, ``B`` blocks (``b22 = 0``), their
    subtree sums (suffix ``C``) and ``u = I^C S``.
    """
    wr, wp = world_poses(tree, q, prm)
    n_samples = q.shape[1]
    rot = torch.stack([r.expand(3, 3, n_samples) for r in wr], 2)  # [3, 3, n, N]
    pos = torch.stack([p.expand(3, n_samples) for p in wp], 1)  # [3, n, N]
    c = prm["stack"]
    eye = c["eye"]
    ax = mv(rot, c["axes"])
    rev = c["revolute"]  # [n, 1]: 1 revolute, 0 prismatic
    s = (ax * rev, cross(pos, ax) * rev + ax * (1.0 - rev))
    vel = (tree_accumulate(tree, s[0] * qd, 1), tree_accumulate(tree, s[1] * qd, 1))
    vs = crm(vel, s)
    g = (-prm["gravity"]).unsqueeze(1)  # [3, 1, 1]
    a0 = (tree_accumulate(tree, vs[0] * qd, 1), tree_accumulate(tree, vs[1] * qd, 1) + g)
    m = c["mass"]  # [n, 1]
    cm = mv(rot, c["first_moment"])
    h = cm + m * pos
    i_o = (
        mm(mm(rot, c["inertia"]), rot.transpose(0, 1))
        + m * (dot(pos, pos) * eye - outer(pos, pos))
        - (outer(cm, pos) + outer(pos, cm) - 2.0 * dot(pos, cm) * eye)
    )
    mom = sp_inertia(m, h, i_o, vel)
    t = {"s": s, "v": vel, "a0": a0, "mom": mom, "m": m, "h": h, "io": i_o}
    t["mC"] = subtree_sum(tree, m, 0)
    t["hC"] = subtree_sum(tree, h, 1)
    t["ioC"] = subtree_sum(tree, i_o, 2)
    t["u"] = sp_inertia(t["mC"], t["hC"], t["ioC"], s)  # I^C_j S_j
    if not derivatives:
        return t
    # X = crf(v) I6 = [[W I_o − V [h]×, W [h]× + m V], [−W [h]×, m W]];
    # B = X + Xᵀ + [[−[n]×, −[f]×], [−[f]×, 0]] with (n, f) the momentum
    hs = skew(h)
    w_hs = cross(vel[0], hs)
    x11 = cross(vel[0], i_o) - cross(vel[1], hs)
    x12 = w_hs + m * skew(vel[1])
    fsk = skew(mom[1])
    b11 = x11 + x11.transpose(0, 1) - skew(mom[0])
    b12 = x12 - w_hs.transpose(0, 1) - fsk
    t["w"] = crm(s, vel)
    t["b11C"] = subtree_sum(tree, b11, 2)
    t["b12C"] = subtree_sum(tree, b12, 2)
    # b21 = b12ᵀ − 2 [f]× per body, hence for the subtree sums too
    t["b21C"] = t["b12C"].transpose(0, 1) - 2.0 * skew(subtree_sum(tree, mom[1], 1))
    return t


def pair_dot(a: Sp, b: Sp) -> torch.Tensor:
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


def world_mass_matrix(tree: KinematicTree, t: dict) -> torch.Tensor:
    """``H [nq, nq, N]``: ``H_jk = (I^C_j S_j) · S_k`` for ``k ⪯ j`` (world-frame CRBA)."""
    pair = pair_dot(t["u"], t["s"])
    lower = tree.ancestor_or_self.to(pair.device).unsqueeze(-1)  # [j, k]: k ⪯ j
    upper = tree.ancestor_or_self.T.to(pair.device).unsqueeze(-1)
    zero = torch.zeros((), dtype=pair.dtype, device=pair.device)
    return torch.where(lower, pair, torch.where(upper, pair.transpose(0, 1), zero))


def world_rnea(
    tree: KinematicTree, t: dict, qdd: torch.Tensor | None
) -> tuple[torch.Tensor, Sp, Sp]:
    """``τ [nq, N]`` at ``q̈`` (``None`` = 0), the accelerations and subtree forces ``F^C``."""
    acc = t["a0"]
    if qdd is not None:
        s = t["s"]
        acc = (
            acc[0] + tree_accumulate(tree, s[0] * qdd, 1),
            acc[1] + tree_accumulate(tree, s[1] * qdd, 1),
        )
    f = sp_add(sp_inertia(t["m"], t["h"], t["io"], acc), crf(t["v"], t["mom"]))
    fc = (subtree_sum(tree, f[0], 1), subtree_sum(tree, f[1], 1))
    return sp_dot(t["s"], fc), acc, fc


def world_derivatives(
    tree: KinematicTree, t: dict, acc: Sp, fc: Sp
) -> tuple[torch.Tensor, torch.Tensor]:
    """``∂τ/∂q``, ``∂τ/∂q̇`` ``[nq, nq, N]`` from :func:`world_terms` / :func:`world_rnea`."""
    s, w, u = t["s"], t["w"], t["u"]
    b11, b12, b21 = t["b11C"], t["b12C"], t["b21C"]

    def inertia_c(x: Sp) -> Sp:
        return sp_inertia(t["mC"], t["hC"], t["ioC"], x)

    def b_c(x: Sp) -> Sp:
        return mv(b11, x[0]) + mv(b12, x[1]), mv(b21, x[0])

    psi = sp_add(crm(s, acc), crm(w, t["v"]), -1.0)
    bt = (mtv(b11, s[0]) + mtv(b21, s[1]), mtv(b12, s[0]))  # B^C_jᵀ S_j
    # k ⪯ j: row j
    low_q = -(pair_dot(u, psi) + pair_dot(bt, w))
    low_v = pair_dot(bt, s) - 2.0 * pair_dot(u, w)
    # k ≻ j: column k, through S_j · Y_k, S_j · Z_k
    y = sp_add(sp_add(crf(s, fc), inertia_c(psi), -1.0), b_c(w), -1.0)
    z = sp_add(b_c(s), inertia_c(w), -2.0)
    up_q = pair_dot(s, y)
    up_v = pair_dot(s, z)
    lower = tree.ancestor_or_self.to(low_q.device).unsqueeze(-1)
    upper = tree.strict_descendant.to(low_q.device).unsqueeze(-1)  # [j, k]: k ≻ j
    zero = torch.zeros((), dtype=low_q.dtype, device=low_q.device)
    d_q = torch.where(lower, low_q, torch.where(upper, up_q, zero))
    d_v = torch.where(lower, low_v, torch.where(upper, up_v, zero))
    return d_q, d_v


def rnea_derivatives(
    tree: KinematicTree, q: torch.Tensor, qd: torch.Tensor, qdd: torch.Tensor, prm: dict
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
    t = world_terms(tree, q, qd, prm)
    tau, acc, fc = world_rnea(tree, t, qdd)
    return (tau, *world_derivatives(tree, t, acc, fc))


def forward_dynamics_derivatives(
    tree: KinematicTree, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, prm: dict
) -> tuple[torch.Tensor, tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
    """World-frame pass: ``q̈``, the :func:`spd_factor` of ``H``, ``∂ID/∂q``, ``∂ID/∂q̇``."""
    t = world_terms(tree, q, qd, prm)
    bias, _, _ = world_rnea(tree, t, None)
    damping = prm["damping"]
    factor = spd_factor(world_mass_matrix(tree, t))
    rhs = tau - damping * qd - bias
    qdd = spd_solve(factor, rhs.unsqueeze(1)).squeeze(1)
    _, acc, fc = world_rnea(tree, t, qdd)
    d_q, d_v = world_derivatives(tree, t, acc, fc)
    return qdd, factor, d_q, d_v
