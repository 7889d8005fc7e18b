"""Composite-rigid-body algorithm (CRBA) and forward dynamics ``q̈ = H⁻¹ (τ − D q̇ − b)``.

Both use the body-frame pass of :mod:`.rnea` (``H`` and ``b`` in one pass), then a batched
Cholesky solve (:mod:`.cholesky`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .cholesky import spd_factor, spd_solve
from .rnea import spatial_pass

if TYPE_CHECKING:
    from .kinematic_tree import KinematicTree


def mass_matrix(tree: KinematicTree, q: torch.Tensor, prm: dict) -> torch.Tensor:
    """Mass matrix ``H [nq, nq, N]`` on ``q [nq, N]``."""
    return spatial_pass(tree, q, None, None, prm, forces=False)[1]


def forward_dynamics(
    tree: KinematicTree, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, prm: dict
) -> torch.Tensor:
    """``q̈ [N, nq]`` (batch first) from component-major ``q, q̇, τ [nq, N]``.

    Small batches: LAPACK Cholesky on ``[N, nq, nq]`` (one call); large ones: the
    column-by-column :func:`.cholesky._cholesky` on ``[nq, nq, N]`` (faster than batched LAPACK).
    """
    bias, h_mat = spatial_pass(tree, q, qd, None, prm)
    rhs = tau - prm["sp"]["damping"] * qd - bias
    return spd_solve(spd_factor(h_mat), rhs.unsqueeze(1)).squeeze(1).transpose(0, 1)
