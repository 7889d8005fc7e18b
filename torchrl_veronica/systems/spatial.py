"""Component-major 3-D and spatial-vector algebra shared by the rigid-body algorithms.

Vectors are ``[3, N]``, matrices ``[3, 3, N]``, scalars ``[N]`` (constants keep a trailing 1): the
batch is flattened and last, so elementwise ops and reductions over the small leading dims run
over contiguous batch rows, several times faster on CPU than ``[N, 3]``. Spatial vectors
(Featherstone) are pairs ``(angular, linear)`` of 3-vectors.
"""

from __future__ import annotations

import torch


def cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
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


def mv(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``m @ v``."""
    return (m * v.unsqueeze(0)).sum(1)


def mtv(m: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``mᵀ @ v``."""
    return (m * v.unsqueeze(1)).sum(0)


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b``."""
    return (a.unsqueeze(2) * b.unsqueeze(0)).sum(1)


def outer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return a.unsqueeze(1) * b.unsqueeze(0)


def dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(0)


_SKEW_GEN: dict = {}


def skew(a: torch.Tensor) -> torch.Tensor:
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
Sp = tuple[torch.Tensor, torch.Tensor]


def crm(a: Sp, b: Sp) -> Sp:
    """Spatial motion cross product ``a × b``."""
    return cross(a[0], b[0]), cross(a[0], b[1]) + cross(a[1], b[0])


def crf(a: Sp, f: Sp) -> Sp:
    """Spatial force cross product ``a ×* f``."""
    return cross(a[0], f[0]) + cross(a[1], f[1]), cross(a[0], f[1])


def sp_add(a: Sp, b: Sp, scale: torch.Tensor | float = 1.0) -> Sp:
    return a[0] + scale * b[0], a[1] + scale * b[1]


def sp_dot(a: Sp, b: Sp) -> torch.Tensor:
    return dot(a[0], b[0]) + dot(a[1], b[1])


def sp_inertia(m: torch.Tensor, h: torch.Tensor, i_o: torch.Tensor, x: Sp) -> Sp:
    """Spatial inertia ``[[I_o, [h]×], [−[h]×, m]]`` (about the origin) times motion ``x``."""
    return mv(i_o, x[0]) + cross(h, x[1]), m * x[1] - cross(h, x[0])


def to_cm(x: torch.Tensor, n: int) -> torch.Tensor:
    """``[..., n]`` -> ``[n, N]``."""
    return x.reshape(-1, n).transpose(0, 1).contiguous()
