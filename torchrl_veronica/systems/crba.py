"""Composite-rigid-body algorithm (CRBA) and forward dynamics ``q̈ = H⁻¹ (τ − D q̇ − b)``.

Both use the body-frame pass of :mod:`.rnea` (``H`` and ``b`` in one pass), then a batched
Cholesky solve (:mod:`.cholesky`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from .cholesky import _spd_factor, _spd_solve
from .rnea import spatial_pass

if TYPE_CHECKING:
    from .rigid_body_model import RigidBodyModel


def mass_matrix(model: RigidBodyModel, q: torch.Tensor, prm: dict) -> torch.Tensor:
    """Mass matrix ``H [nq, nq, N]`` on ``q [nq, N]``."""
    return spatial_pass(model, q, None, None, prm, forces=False)[1]


def forward_dynamics(
    model: RigidBodyModel, q: torch.Tensor, qd: torch.Tensor, tau: torch.Tensor, prm: dict
) -> torch.Tensor:
    """``q̈ [N, nq]`` (batch first) from component-major ``q, q̇, τ [nq, N]``.

    Small batches: LAPACK Cholesky on ``[N, nq, nq]`` (one call); large ones: the
    column-by-column :func:`.cholesky._cholesky` on ``[nq, nq, N]`` (faster than batched LAPACK).
    """
    bias, h_mat = spatial_pass(model, q, qd, None, prm)
    rhs = tau - prm["sp"]["damping"] * qd - bias
    return _spd_solve(_spd_factor(h_mat), rhs.unsqueeze(1)).squeeze(1).transpose(0, 1)
