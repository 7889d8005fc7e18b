"""Batched box-constrained QP by projected Newton (Tassa, Mansard & Todorov 2014, Alg. 3).

Solves, for every problem of a batch at once,
``min_x ½ xᵀHx + gᵀx  s.t.  lower ≤ x ≤ upper`` with ``H`` positive definite, and returns the
free-set mask and the Cholesky factor of the free-subspace Hessian that control-limited DDP
(paper Appendix A) uses for the feedback gains (clamped rows of ``K`` are zero).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

__all__ = ["BoxQPResult", "box_qp", "free_subspace_solve"]


class BoxQPResult(NamedTuple):
    """Output of :func:`box_qp`.

    Attributes:
        solution: ``x [M, n]``.
        free: bool ``[M, n]``, True where the bound is not active.
        cholesky: ``L [M, n, n]``, lower Cholesky factor of ``H`` restricted to the free set
            (identity on clamped rows/columns), so ``free_subspace_solve`` gives ``H_ff⁻¹ r_f``.
        ok: bool ``[M]``, False where the free Hessian was not positive definite.
        inverse: ``H_ff⁻¹ [M, n, n]`` embedded with zero clamped rows and columns, so
            ``−inverse @ Q_ux`` is the feedback gain of control-limited DDP (one batched
            product; batched LU inversion plus a product is ~3x faster than two batched
            Cholesky solves on many tiny matrices). Garbage where ``ok`` is False.
    """

    solution: torch.Tensor
    free: torch.Tensor
    cholesky: torch.Tensor
    ok: torch.Tensor
    inverse: torch.Tensor | None = None


def _masked_hessian(H: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    both = free.unsqueeze(-1) & free.unsqueeze(-2)
    eye = torch.eye(H.shape[-1], dtype=H.dtype, device=H.device).expand_as(H)
    return torch.where(both, H, eye)


def free_subspace_solve(chol: torch.Tensor, free: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """``H_ff⁻¹ rhs_f`` on the free rows, zero on clamped rows; ``rhs [M, n]`` or ``[M, n, k]``."""
    vec = rhs.ndim == free.ndim
    r = rhs.unsqueeze(-1) if vec else rhs
    r = torch.where(free.unsqueeze(-1), r, torch.zeros_like(r))
    out = torch.cholesky_solve(r, chol)
    out = torch.where(free.unsqueeze(-1), out, torch.zeros_like(out))
    return out.squeeze(-1) if vec else out


def _value(H, g, x):
    return (g * x).sum(-1) + 0.5 * torch.einsum("...i,...ij,...j->...", x, H, x)


def box_qp(
    H: torch.Tensor,
    g: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    x0: torch.Tensor | None = None,
    *,
    max_iterations: int = 100,
    min_grad: float = 1e-10,
    min_rel_improve: float = 1e-12,
    step_dec: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
    check: bool = True,
) -> BoxQPResult:
    """Projected-Newton box QP for a batch ``H [M, n, n]``, ``g, lower, upper, x0 [M, n]``.

    Bounds may be infinite. Problems whose unconstrained minimizer is inside the box are solved
    by one Cholesky solve; the others run Tassa et al.'s projected Newton iterations (active set
    from bounds and gradient signs, Newton step on the free subspace, projected Armijo line
    search), all problems in lock-step with per-problem termination. ``check=False`` skips
    the input validation (for callers that guarantee it, e.g. :class:`BoxDDP`'s inner loop).

    Examples:
        >>> H = torch.eye(2).unsqueeze(0); g = torch.tensor([[-2.0, 0.5]])
        >>> r = box_qp(H, g, -torch.ones(1, 2), torch.ones(1, 2))
        >>> r.solution.tolist(), r.free.tolist()
        ([[1.0, -0.5]], [[False, True]])
    """
    if check:
        if H.ndim != 3 or H.shape[-1] != H.shape[-2]:
            raise ValueError(f"H must have shape [M, n, n], got {tuple(H.shape)}")
        for name, t in (("g", g), ("lower", lower), ("upper", upper)):
            if t.shape != (H.shape[0], H.shape[-1]):
                raise ValueError(
                    f"{name} must have shape {(H.shape[0], H.shape[-1])}, got {tuple(t.shape)}"
                )
        if bool((lower > upper).any()):
            raise ValueError("lower must be <= upper")
    M, n = H.shape[0], H.shape[-1]

    # Fast path: unconstrained Newton solution inside the box.
    chol, info = torch.linalg.cholesky_ex(H)  # positive-definiteness test and factor
    ok = info == 0
    h_inv = torch.linalg.inv_ex(H)[0]
    x_star = -(h_inv @ g.unsqueeze(-1)).squeeze(-1)
    inside = ok & ((x_star >= lower) & (x_star <= upper)).all(-1)
    free = torch.ones(M, n, dtype=torch.bool, device=H.device)
    rest = (~inside).nonzero().squeeze(-1)
    if rest.numel() == 0:
        return BoxQPResult(x_star, free, chol, ok, h_inv)
    x = torch.where(inside.unsqueeze(-1), x_star, torch.zeros_like(x_star))
    eye = torch.eye(n, dtype=H.dtype, device=H.device).expand(M, n, n)
    chol_out = torch.where(ok.view(M, 1, 1), chol, eye).clone()

    # Projected Newton on the remaining problems; backtracking steps step_dec^j ≥ min_step.
    steps: list[float] = []
    step = step_dec
    while step >= min_step:
        steps.append(step)
        step *= step_dec
    st = torch.tensor(steps, dtype=H.dtype, device=H.device)  # [S]
    Hr, gr, lo, up = H[rest], g[rest], lower[rest], upper[rest]
    m = rest.numel()
    xr = torch.zeros(m, n, dtype=H.dtype, device=H.device) if x0 is None else x0[rest]
    xr = torch.maximum(torch.minimum(xr, up), lo)
    value = _value(Hr, gr, xr)
    done = torch.zeros(m, dtype=torch.bool, device=H.device)
    okr = torch.ones(m, dtype=torch.bool, device=H.device)
    free_r = torch.ones(m, n, dtype=torch.bool, device=H.device)
    chol_r = eye[:m].clone()
    old_value = value.clone()
    for it in range(max_iterations):
        if it > 0:
            small = (old_value - value) < min_rel_improve * old_value.abs()
            done = done | small
        if bool(done.all()):
            break
        old_value = value.clone()
        grad = gr + (Hr @ xr.unsqueeze(-1)).squeeze(-1)
        clamped = ((xr <= lo) & (grad > 0)) | ((xr >= up) & (grad < 0))
        fr = ~clamped
        live = ~done
        free_r = torch.where(live.unsqueeze(-1), fr, free_r)
        all_clamped = live & clamped.all(-1)
        L, inf = torch.linalg.cholesky_ex(_masked_hessian(Hr, fr))
        chol_r = torch.where(live.view(m, 1, 1), L, chol_r)
        bad = live & (inf != 0)
        okr = okr & ~bad
        gnorm = torch.where(fr, grad, torch.zeros_like(grad)).norm(dim=-1)
        done = done | all_clamped | bad | (live & (gnorm < min_grad))
        if bool(done.all()):
            break
        grad_clamped = gr + (
            Hr @ torch.where(clamped, xr, torch.zeros_like(xr)).unsqueeze(-1)
        ).squeeze(-1)
        target = -free_subspace_solve(L, fr, grad_clamped)
        search = torch.where(fr, target - xr, torch.zeros_like(xr))
        sdotg = (search * grad).sum(-1)
        done = done | (sdotg >= 0)
        live = ~done
        if not bool(live.any()):
            break
        # Projected Armijo backtracking, per problem: the full step first (Newton steps usually
        # pass), then every smaller step of the schedule in one batched evaluation.
        cand = torch.maximum(torch.minimum(xr + search, up), lo)
        vcand = _value(Hr, gr, cand)
        accept = live & ((vcand - value) / sdotg >= armijo)
        xc = torch.where(accept.unsqueeze(-1), cand, xr)
        vc = torch.where(accept, vcand, value)
        retry = (live & ~accept).nonzero().squeeze(-1)
        if retry.numel() > 0:
            if len(steps) == 0:
                done[retry] = True
            else:
                cands = xr[retry].unsqueeze(1) + st.view(1, -1, 1) * search[retry].unsqueeze(1)
                cands = torch.maximum(
                    torch.minimum(cands, up[retry].unsqueeze(1)), lo[retry].unsqueeze(1)
                )  # [r, S, n]
                vals = _value(Hr[retry].unsqueeze(1), gr[retry].unsqueeze(1), cands)  # [r, S]
                good = (vals - value[retry].unsqueeze(1)) / (
                    st * sdotg[retry].unsqueeze(1)
                ) >= armijo
                found = good.any(1)
                first = torch.argmax(good.to(torch.uint8), 1)
                rows = torch.arange(retry.numel(), device=H.device)[found]
                sel = retry[found]
                xc[sel] = cands[rows, first[found]]
                vc[sel] = vals[rows, first[found]]
                done[retry[~found]] = True  # no step of the schedule decreases enough
        xr = torch.where((~done).unsqueeze(-1), xc, xr)
        value = torch.where(~done, vc, value)

    x = x.index_copy(0, rest, xr)
    free = free.index_copy(0, rest, free_r)
    chol_out = chol_out.index_copy(0, rest, chol_r)
    ok = ok.index_copy(0, rest, okr)
    both = free_r.unsqueeze(-1) & free_r.unsqueeze(-2)
    safe = torch.where(okr.view(m, 1, 1), chol_r, eye[:m])  # failed factors: any invertible
    inv_r = torch.where(both, torch.cholesky_inverse(safe), torch.zeros_like(chol_r))
    return BoxQPResult(x, free, chol_out, ok, h_inv.index_copy(0, rest, inv_r))
