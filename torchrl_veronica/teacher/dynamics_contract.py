"""What the teacher needs from a dynamics object (paper eq. TO: ``x_{t+1} = f(x_t, u_t)``).

Any object with a batched, differentiable ``step(x [N, nx], u [N, nu]) -> x_next [N, nx]``,
integer ``state_dim`` and ``control_dim``, and control limits (``control_low``/``control_high``
attributes of shape ``[nu]``, or given to the solver) will do; a
:class:`~torchrl_veronica.systems.Dynamics` is one. ``linearize(x, u) -> (f_x, f_u)`` is used when
the object has it, else the Jacobians come from autograd through ``step`` (one backward pass for
the whole batch).
"""

from __future__ import annotations

import operator

import torch

__all__ = ["check_dynamics", "linearize"]


def _name(obj) -> str:
    return type(obj).__name__


def check_dynamics(dynamics, control_low=None, control_high=None):
    """Check ``dynamics`` against the contract; return ``(low [nu], high [nu], ref)``.

    ``ref`` is the tensor whose dtype and device the solver computes in: the object's own
    ``control_low`` when it is a tensor (so that ``dynamics.double()`` or ``.to(device)`` after
    construction is followed), else the given limits (as tensors), else its ``dtype`` attribute
    or torch's default dtype. Raises ``ValueError`` naming what is missing or malformed.
    """
    missing = [a for a in ("step", "state_dim", "control_dim") if not hasattr(dynamics, a)]
    if missing:
        raise ValueError(
            f"dynamics {_name(dynamics)} lacks {', '.join(missing)}: the teacher needs a batched "
            "differentiable step(x [N, nx], u [N, nu]) -> x_next [N, nx], integer state_dim and "
            "control_dim, and control limits (control_low/control_high of shape [nu], or given "
            "to the solver)"
        )
    if not callable(dynamics.step):
        raise ValueError(f"dynamics.step of {_name(dynamics)} must be callable")
    dims = {}
    for attr in ("state_dim", "control_dim"):
        value = getattr(dynamics, attr)
        try:
            dims[attr] = operator.index(value)
        except TypeError:
            dims[attr] = 0
        if isinstance(value, bool) or dims[attr] < 1:
            raise ValueError(f"dynamics.{attr} must be a positive int, got {value!r}")
    nu = dims["control_dim"]
    limits = []
    for attr, given in (("control_low", control_low), ("control_high", control_high)):
        value = getattr(dynamics, attr, None) if given is None else given
        if value is None:
            raise ValueError(
                f"dynamics {_name(dynamics)} has no {attr}: give it the attribute ([nu] = "
                f"[{nu}]) or pass {attr}=... to the solver (±inf for no limit)"
            )
        limits.append(value)
    own = getattr(dynamics, "control_low", None)
    if isinstance(own, torch.Tensor) and own.is_floating_point():
        ref = own
    else:
        tensors = [v for v in limits if isinstance(v, torch.Tensor) and v.is_floating_point()]
        dtype = getattr(dynamics, "dtype", None)
        if tensors:
            ref = tensors[0]
        elif isinstance(dtype, torch.dtype) and dtype.is_floating_point:
            ref = torch.zeros((), dtype=dtype)
        else:
            ref = torch.zeros(())
    low, high = (torch.as_tensor(v).to(ref).reshape(-1) for v in limits)
    if low.shape != (nu,) or high.shape != (nu,):
        raise ValueError(
            f"control_low/high must have shape ({nu},), got {tuple(low.shape)} and "
            f"{tuple(high.shape)}"
        )
    if bool((low > high).any()):
        raise ValueError("control_low must be <= control_high")
    # One probe step: a wrong signature or output shape fails here, named, not mid-solve.
    x = torch.zeros(2, dims["state_dim"], dtype=ref.dtype, device=ref.device)
    u = torch.zeros(2, nu, dtype=ref.dtype, device=ref.device)
    try:
        y = dynamics.step(x, u)
    except Exception as err:
        raise ValueError(
            f"dynamics.step of {_name(dynamics)} failed on x [2, {x.shape[1]}], u [2, {nu}] "
            f"({type(err).__name__}: {err}); it must take batched states and controls"
        ) from err
    if not isinstance(y, torch.Tensor) or tuple(y.shape) != tuple(x.shape):
        shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
        raise ValueError(
            f"dynamics.step of {_name(dynamics)} must return x_next [2, {x.shape[1]}] for "
            f"x [2, {x.shape[1]}], u [2, {nu}], got {shape}"
        )
    return low, high, ref


def linearize(dynamics, x: torch.Tensor, u: torch.Tensor):
    """``f_x [..., nx, nx]``, ``f_u [..., nx, nu]`` at every ``(x, u)``.

    Uses ``dynamics.linearize`` when it has one; otherwise autograd through the batched
    ``step``: the ``N`` points are replicated ``nx`` times and one backward pass with the unit
    cotangents ``e_i`` gives row ``i`` of every Jacobian (problems are independent).
    """
    own = getattr(dynamics, "linearize", None)
    if callable(own):
        return own(x, u)
    nx, nu = x.shape[-1], u.shape[-1]
    batch = x.shape[:-1]
    xf = x.detach().reshape(1, -1, nx)
    uf = u.detach().reshape(1, -1, nu)
    n = xf.shape[1]
    xr = xf.expand(nx, n, nx).reshape(nx * n, nx).requires_grad_(True)
    ur = uf.expand(nx, n, nu).reshape(nx * n, nu).requires_grad_(True)
    with torch.enable_grad():
        y = dynamics.step(xr, ur)
        eye = torch.eye(nx, dtype=y.dtype, device=y.device)
        cot = eye.unsqueeze(1).expand(nx, n, nx).reshape(nx * n, nx)
        gx, gu = torch.autograd.grad(y, (xr, ur), cot, allow_unused=True)
    gx = torch.zeros_like(xr) if gx is None else gx
    gu = torch.zeros_like(ur) if gu is None else gu
    fx = gx.reshape(nx, n, nx).transpose(0, 1)
    fu = gu.reshape(nx, n, nu).transpose(0, 1)
    return fx.reshape(*batch, nx, nx), fu.reshape(*batch, nx, nu)
