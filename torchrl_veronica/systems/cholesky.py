"""Batched Cholesky factor and solve of the joint-space inertia ``H`` (forward dynamics, the
chain rule of ``RigidBodyDynamics.linearize``): LAPACK for small batches, a column-by-column
factorisation in plain torch ops for large ones."""

from __future__ import annotations

import torch

#: largest batch solved by LAPACK's batched Cholesky (beyond it the column loop is faster)
_LAPACK_MAX_BATCH = 256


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


def spd_factor(h: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Cholesky factor of ``h [n, n, N]``: LAPACK on ``[N, n, n]`` for small batches (one call),
    else :func:`_cholesky`'s columns (faster than batched LAPACK on many tiny matrices)."""
    if h.shape[-1] <= _LAPACK_MAX_BATCH:
        return (torch.linalg.cholesky_ex(h.permute(2, 0, 1))[0],)
    return _cholesky(h)


def spd_solve(factor: tuple[torch.Tensor, ...], b: torch.Tensor) -> torch.Tensor:
    """Solve ``H X = B`` for ``B [n, R, N]`` given :func:`spd_factor`'s factor."""
    if len(factor) == 1:
        return torch.cholesky_solve(b.permute(2, 0, 1), factor[0]).permute(1, 2, 0)
    return _cholesky_solve(*factor, b)
