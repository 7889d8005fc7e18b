"""The expert's local feedback law around a demonstration: ``u(x) ≈ u_t + K_t (x − x_t)``.

A DDP solution is not one control sequence but a feedback law: its backward pass gives the
box-QP gains ``K_t`` of eq. TO around the trajectory (paper Appendix A). Behaviour cloning on the
states of the demonstrations alone teaches the policy nothing about the states next to them, which
is where a closed loop drifts (compounding error). :func:`local_feedback_gains` recomputes the
gains of eq. TO (the task's cost, no ADMM terms) along any trajectory, e.g. ADMM's ``X^PL, U^PL``
or DAgger's relabelled solutions, so that ``data.FeedbackNoise`` can label perturbed states with
the expert's first-order answer (Mordatch & Todorov 2014, "Combining the benefits of function
approximation and trajectory optimization", RSS: noisy states, targets from the local feedback;
beyond the paper).
"""

from __future__ import annotations

import torch

from .box_ddp import BoxDDP
from .dynamics_contract import linearize

__all__ = ["local_feedback_gains"]


@torch.no_grad()
def local_feedback_gains(
    solver,
    states: torch.Tensor,
    actions: torch.Tensor,
    x_goal: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Box-QP feedback gains of eq. TO along a given trajectory (one backward pass).

    Args:
        solver: the task's ``BoxDDP`` (its cost, dynamics, bounds and regularization schedule),
            or a wrapper of one (``ShardedSolver``, ``NeighbourWarmStart``: the gains are
            computed here, in one process).
        states: ``[B, T+1, nx]``, or ``[B, T, nx]`` (then ``x_T`` is the step from ``x_{T−1}``).
        actions: ``[B, T, nu]``.
        x_goal: goal states ``[B, nx]`` or ``[nx]`` (``None``: the cost's own goal).

    Returns:
        ``(K [B, T, nu, nx], ok [B])`` in the dtype and device of ``states``: the gains of the
        backward pass at ``solver.mu_init`` (raised by ``mu_factor`` up to ``mu_max`` where
        it fails, as the solver does), zero rows for clamped controls; ``ok`` False (and
        ``K = 0``) where no regularization gave a finite pass.

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> from torchrl_veronica.teacher import make_solver
        >>> from torchrl_veronica.config import TeacherConfig
        >>> task = make_task("cartpole_swingup", horizon=5)
        >>> solver = make_solver(task, TeacherConfig(max_iterations=5))
        >>> x0 = task.sample(2, generator=torch.Generator().manual_seed(0))["state"]
        >>> sol = solver.solve(x0)
        >>> K, ok = local_feedback_gains(solver, sol["state"], sol["action"])
        >>> K.shape, bool(ok.all())
        (torch.Size([2, 5, 1, 4]), True)
    """
    while not isinstance(solver, BoxDDP) and hasattr(solver, "solver"):
        solver = solver.solver
    if not isinstance(solver, BoxDDP):
        raise TypeError(f"solver must be a BoxDDP or wrap one, got {type(solver).__name__}")
    B, T, nu = actions.shape
    if states.ndim != 3 or states.shape[0] != B or states.shape[1] not in (T, T + 1):
        raise ValueError(
            f"states must have shape [{B}, {T} or {T + 1}, nx] for actions of shape "
            f"{tuple(actions.shape)}, got {tuple(states.shape)}"
        )
    out_dtype, out_device = states.dtype, states.device
    X = states.to(dtype=solver.dtype, device=solver.device)
    U = actions.to(dtype=solver.dtype, device=solver.device)
    if X.shape[1] == T:
        X = torch.cat([X, solver.dynamics.step(X[:, -1], U[:, -1]).unsqueeze(1)], 1)
    goal = solver.cost.x_goal if x_goal is None else x_goal
    if goal is not None:
        goal = torch.as_tensor(goal).to(X).expand(B, X.shape[-1])
    with torch.enable_grad():
        fx, fu = linearize(solver.dynamics, X[:, :-1], U)
    fx, fu = fx.detach(), fu.detach()
    K = X.new_zeros(B, T, nu, X.shape[-1])
    ok = torch.zeros(B, dtype=torch.bool, device=X.device)
    mu = X.new_full((B,), max(float(solver.mu_init), float(solver.mu_min)))
    boxed = torch.ones(B, dtype=torch.bool, device=X.device)
    todo = torch.arange(B, device=X.device)
    while todo.numel() > 0:
        g = None if goal is None else goal[todo]
        _, Kt, _, _, good, _ = solver.backward_pass(
            fx[todo], fu[todo], X[todo], U[todo], g, None, None, mu[todo],
            torch.zeros_like(U[todo]), boxed[todo],
        )  # fmt: skip
        K[todo], ok[todo] = Kt, good
        todo = todo[~good]
        mu[todo] = mu[todo] * solver.mu_factor
        todo = todo[mu[todo] <= solver.mu_max]
    return K.to(dtype=out_dtype, device=out_device), ok.to(out_device)
