"""Batched control-limited DDP (paper Appendix A; Tassa, Mansard & Todorov 2014).

Solves B trajectory optimization problems (eq. TO, with the ADMM residual terms of eq. admm_to)
at once: one ``dynamics.linearize`` call on the whole ``[B, T]`` nominal trajectory per
iteration, a backward pass over time with a batched box-QP per step, and a forward pass with a
per-problem backtracking line search. Regularization, acceptance and convergence are per problem;
converged problems leave the active batch (each iteration gathers the active ones), so a batch
costs the sum of its problems' iterations. ``multiple_shooting=True`` is FDDP (Mastalli et al.
2020, "Crocoddyl: an efficient and versatile framework for multi-contact optimal control"):
``solve(x_init=...)`` starts from an infeasible state trajectory whose gaps the steps close.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict

from .. import keys
from .._utils import check_choice, check_nonnegative, check_positive
from .box_qp import box_qp
from .ddp_iterate import DDPDirection, DDPIterate, DDPProblems, DDPStep, rows
from .dynamics_contract import check_dynamics, linearize
from .quadratic_cost import QuadraticCost

__all__ = ["BoxDDP"]

_ONE_SHOT_ROLLOUTS = 256
_DEFAULT_ALPHAS = tuple(0.5**i for i in range(11))


class BoxDDP:
    """Control-limited iterative LQR/DDP over a batch of problems.

    Args:
        dynamics: any batched differentiable dynamics: ``step(x [N, nx], u [N, nu])``,
            ``state_dim``, ``control_dim`` and control limits (attributes ``control_low``/
            ``control_high`` or the arguments below); ``linearize(x, u)`` is used if present,
            else autograd through ``step`` (see :mod:`.dynamics_contract`). A
            :class:`~torchrl_veronica.systems.Dynamics` is one. The dtype and device of its
            ``control_low`` (else of the given limits) are used for all computations.
        cost: :class:`QuadraticCost`.
        horizon: number of control steps ``T``.
        control_low, control_high: ``[nu]`` bounds (default: the dynamics' limits; may be inf).
        max_iterations: DDP iterations per problem.
        tolerance: convergence threshold on the expected reduction ``−(ΔV₁ + ΔV₂)`` of the
            backward pass and on the accepted cost decrease, both relative to ``1 + |J|``.
        rho_x, rho_u: ADMM penalties of eq. admm_to (used when ``targets`` are given).
        mu_init, mu_min, mu_max, mu_factor: Levenberg–Marquardt schedule, per problem:
            ``μ ← max(μ·factor, μ_min)`` when the backward pass fails, no step is accepted or
            the accepted ``α ≤ step_increase``; ``μ ← μ/factor`` (0 below ``μ_min``) when the
            accepted ``α ≥ step_decrease`` (Crocoddyl's rule); a problem whose ``μ`` exceeds
            ``μ_max`` stops (not converged).
        line_search: step sizes ``α``, tried largest first in batched rollouts of groups of
            step sizes; the largest accepted one is taken.
        armijo: accept ``α`` when ``J_old − J_new ≥ armijo · expected(α)``, with the expected
            reduction ``−(α ΔV₁ + α² ΔV₂)`` of the backward pass.
        regularization: ``"both"`` (default, Crocoddyl's rule) adds ``μI`` to ``Q_uu`` and to
            the propagated ``V_xx``; ``"state"`` adds ``μ f_uᵀf_u`` to ``Q_uu`` and
            ``μ f_uᵀf_x`` to ``Q_ux`` (``V_xx + μI`` in the gains only, Tassa et al. 2012);
            ``"control"`` adds ``μI`` to ``Q_uu``. The defaults ``μ_init = μ_min = 1e-9``,
            factor 10, are Crocoddyl's.
        step_decrease, step_increase: thresholds of the ``μ`` schedule above.
        box_gains: ``"after_full_step"`` (default, Crocoddyl's ``SolverBoxFDDP`` from a start
            that is not known to be good): until a problem first accepts a full step ``α = 1``
            its backward pass uses the unconstrained gains ``k = −Q_uu⁻¹Q_u``, ``K = −Q_uu⁻¹Q_ux``
            (controls are clamped in the forward pass), then the box-QP gains; far from the
            optimum, box-QP gains freeze the feedback of clamped controls and the line search
            stalls at tiny steps. ``"always"``: box-QP gains from the first iteration (Tassa et
            al. 2014; best when the initial guess is already good).
        backward_dtype: dtype of the linearization and the backward pass (e.g.
            ``torch.float32`` for float64 dynamics); rollouts, costs, the line search and the
            returned trajectories stay in the dynamics' dtype, so accepted steps are exact
            rollouts and only the search direction is computed in lower precision. Default:
            the dynamics' dtype. The dynamics is copied once with ``.to(backward_dtype)``.
        multiple_shooting: FDDP (Mastalli et al. 2020, as Crocoddyl's ``SolverBoxFDDP``):
            the states are decision variables too and the defects ("gaps")
            ``f̄_{t+1} = f(x_t, u_t) − x_{t+1}``, ``f̄_0 = x0 − x_0`` of a state trajectory
            given to ``solve(x_init=...)`` (e.g. ADMM's ``X^PL``) enter the backward pass
            (``V_x ← V_x + V_xx f̄``) and the expected reduction; a step of size ``α`` leaves
            gaps ``(1 − α) f̄`` (a full step closes them and rolls out), steps that increase
            the cost by less than ``2·|expected|`` are accepted while gaps remain, and a problem
            converges only once it is feasible. ``False`` (default): every start is a rollout
            of the controls (single shooting), as before.
        max_batch: at most this many problems take a DDP iteration at once (``None``: all
            active ones). The others wait, and a problem that converges or stops hands its
            place to the next waiting one (continuous batching, in index order): the
            per-iteration memory (linearization, backward pass, line search) is that of
            ``max_batch`` problems, yet the whole set pays one straggler tail, not one per
            chunk as solving it in chunks of ``max_batch`` does. Each problem's iterates are
            those of the unbatched solve (the problems are independent).
        warm_start: optional initial guess ``warm_start(x0 [B, nx], x_goal [B, nx] or None) →
            U [B, T, nu]`` used when ``solve`` gets no ``u_init`` (e.g. a task's swing-up
            heuristic, or gravity compensation plus PD towards the goal); it only seeds the
            DDP iterations, which then optimize the cost as usual.

    Examples:
        >>> class Int:  # any object with step, state_dim, control_dim and limits
        ...     state_dim, control_dim = 1, 1
        ...     control_low, control_high = torch.tensor([-1.0]), torch.tensor([1.0])
        ...     def step(self, x, u):
        ...         return x + u
        >>> ddp = BoxDDP(Int(), QuadraticCost([1.0], [0.1], [1.0]), 5)
        >>> out = ddp.solve(torch.tensor([[3.0]]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 1.0)
        (torch.Size([1, 5, 1]), True)
    """

    def __init__(
        self,
        dynamics,
        cost: QuadraticCost,
        horizon: int,
        *,
        control_low=None,
        control_high=None,
        max_iterations: int = 100,
        tolerance: float = 1e-6,
        rho_x: float = 0.0,
        rho_u: float = 0.0,
        mu_init: float = 1e-9,
        mu_min: float = 1e-9,
        mu_max: float = 1e10,
        mu_factor: float = 10.0,
        line_search: Sequence[float] = _DEFAULT_ALPHAS,
        armijo: float = 1e-4,
        regularization: str = "both",
        step_decrease: float = 0.5,
        step_increase: float = 0.01,
        box_gains: str = "after_full_step",
        multiple_shooting: bool = False,
        backward_dtype: torch.dtype | None = None,
        max_batch: int | None = None,
        warm_start: Callable[[torch.Tensor, torch.Tensor | None], torch.Tensor] | None = None,
    ) -> None:
        low, high, self._ref = check_dynamics(dynamics, control_low, control_high)
        if not isinstance(cost, QuadraticCost):
            raise ValueError(f"cost must be a QuadraticCost, got {type(cost).__name__}")
        if cost.state_dim != dynamics.state_dim or cost.control_dim != dynamics.control_dim:
            raise ValueError(
                f"cost dims (nx={cost.state_dim}, nu={cost.control_dim}) do not match dynamics "
                f"(nx={dynamics.state_dim}, nu={dynamics.control_dim})"
            )
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon!r}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations!r}")
        self.dynamics = dynamics
        self.cost = cost
        self.horizon = int(horizon)
        self.max_iterations = int(max_iterations)
        self.tolerance = check_nonnegative("tolerance", tolerance)
        self.rho_x = check_nonnegative("rho_x", rho_x)
        self.rho_u = check_nonnegative("rho_u", rho_u)
        self.mu_init = check_nonnegative("mu_init", mu_init)
        self.mu_min = check_positive("mu_min", mu_min)
        self.mu_max = check_positive("mu_max", mu_max)
        self.mu_factor = check_positive("mu_factor", mu_factor)
        if self.mu_factor <= 1:
            raise ValueError(f"mu_factor must be > 1, got {mu_factor!r}")
        alphas = [float(a) for a in line_search]
        if not alphas or any(not (0 < a <= 1) for a in alphas):
            raise ValueError(
                f"line_search must be a non-empty list of steps in (0, 1], got {alphas}"
            )
        self.line_search = alphas
        self.armijo = check_nonnegative("armijo", armijo)
        self.regularization = check_choice(
            "regularization", regularization, ("state", "control", "both")
        )
        self.step_decrease = check_nonnegative("step_decrease", step_decrease)
        self.step_increase = check_nonnegative("step_increase", step_increase)
        self.box_gains = check_choice("box_gains", box_gains, ("after_full_step", "always"))
        if not isinstance(multiple_shooting, bool):
            raise ValueError(f"multiple_shooting must be a bool, got {multiple_shooting!r}")
        self.multiple_shooting = multiple_shooting
        if backward_dtype is not None:
            if not isinstance(backward_dtype, torch.dtype) or not backward_dtype.is_floating_point:
                raise ValueError(
                    f"backward_dtype must be a floating torch.dtype or None, got {backward_dtype!r}"
                )
            if not callable(getattr(dynamics, "to", None)):
                raise ValueError(
                    f"backward_dtype needs a dynamics with .to(dtype) (e.g. a torch Module), "
                    f"{type(dynamics).__name__} has none"
                )
        self.backward_dtype = backward_dtype
        if max_batch is not None and (
            isinstance(max_batch, bool) or not isinstance(max_batch, int) or max_batch < 1
        ):
            raise ValueError(f"max_batch must be an int >= 1 or None, got {max_batch!r}")
        self.max_batch = max_batch
        self._dynamics_copy = None
        if warm_start is not None and not callable(warm_start):
            raise ValueError(
                f"warm_start must be callable or None, got {type(warm_start).__name__}"
            )
        self.warm_start = warm_start
        self.control_low = low
        self.control_high = high

    # ------------------------------------------------------------------ helpers
    @property
    def _reference(self) -> torch.Tensor:
        # the dynamics' own limits when it has them (followed through .double() / .to(device))
        own = getattr(self.dynamics, "control_low", None)
        return own if isinstance(own, torch.Tensor) and own.is_floating_point() else self._ref

    @property
    def dtype(self) -> torch.dtype:
        return self._reference.dtype

    @property
    def device(self) -> torch.device:
        return self._reference.device

    def _bounds(self):
        ref = self._reference
        return self.control_low.to(ref), self.control_high.to(ref)

    def _clamp(self, u):
        low, high = self._bounds()
        return torch.maximum(torch.minimum(u, high), low)

    def _linearization_dynamics(self):
        """The dynamics in ``backward_dtype`` (a cached copy), or the dynamics itself."""
        dt = self.backward_dtype
        if dt is None or dt == self.dtype:
            return self.dynamics
        key = (dt, self.dtype, self.device)
        if self._dynamics_copy is None or self._dynamics_copy[0] != key:
            self._dynamics_copy = (key, copy.deepcopy(self.dynamics).to(dtype=dt))
        return self._dynamics_copy[1]

    def rollout(self, x0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop states ``[B, T+1, nx]`` from ``x0 [B, nx]`` and ``actions [B, T, nu]``."""
        xs = [x0]
        for t in range(actions.shape[1]):
            xs.append(self.dynamics.step(xs[-1], actions[:, t]))
        return torch.stack(xs, 1)

    def _closed_loop(self, x0, X, U, k, K, alphas, gaps=None):
        """Rollouts for every step size at once: ``alphas [A]`` → states ``[A, b, T+1, nx]``.

        With ``gaps [b, T+1, nx]`` (FDDP), each state is shifted by ``(α − 1) f̄_t`` (Crocoddyl's
        ``SolverFDDP::forwardPass``), which leaves gaps ``(1 − α) f̄``; ``α = 1`` is a rollout.
        """
        A, b = alphas.shape[0], x0.shape[0]
        a = alphas.view(A, 1, 1)
        x = x0.unsqueeze(0).expand(A, *x0.shape)
        if gaps is not None:
            x = x + (a - 1) * gaps[:, 0]
        xs, us = [x], []
        for t in range(U.shape[1]):
            dx = (x - X[:, t]).unsqueeze(-1)
            u = self._clamp(U[:, t] + a * k[:, t] + (K[:, t] @ dx).squeeze(-1))
            x = self.dynamics.step(x.reshape(A * b, -1), u.reshape(A * b, -1)).reshape(A, b, -1)
            if gaps is not None:
                x = x + (a - 1) * gaps[:, t + 1]
            us.append(u)
            xs.append(x)
        return torch.stack(xs, 2), torch.stack(us, 2)

    def backward_pass(self, fx, fu, X, U, goal, x_ref, u_ref, mu, k_warm, boxed, gaps=None):
        """One backward pass for a batch; returns ``k, K, dV1, dV2, ok, gap_terms``.

        ``fx [b,T,nx,nx]``, ``fu [b,T,nx,nu]``: the dynamics' Jacobians along ``X [b,T+1,nx]``,
        ``U [b,T,nu]``; ``goal``, ``x_ref``, ``u_ref``: the cost's goal and ADMM references
        (``None``: none); ``mu [b]``: the regularization; ``k_warm [b,T,nu]``: the box-QP warm
        starts; ``boxed [b]``: box-QP (else unconstrained) gains.

        With ``gaps [b, T+1, nx]`` (FDDP), ``V_x ← V_x + V_xx f̄_t`` at every node (the
        gradient at the end of the interval, Crocoddyl's ``computeValueFunction``) and
        ``gap_terms = (Σ V_x·f̄, Σ f̄ᵀV_xx f̄, W = V_xx f̄ [b, T+1, nx])`` for the expected
        reduction; else ``gap_terms`` is None.

        ``boxed [b]`` selects the box-QP gains; the other problems get unconstrained gains.
        Per step, the whole ``Q`` function comes from two products with ``F = [f_x f_u]``:
        ``q = l + FᵀV_x`` and ``Q = ℓ + Fᵀ V_xx F``; the expected reduction and the finiteness
        checks are done once after the loop (a failed problem never touches the others).
        """
        b, T = U.shape[:2]
        nx, nu = X.shape[-1], U.shape[-1]
        rx, ru = self.rho_x, self.rho_u
        xr_s = None if x_ref is None else x_ref[:, :-1]
        l_x, l_u, l_xx, l_uu, l_ux = self.cost.stage_derivatives(
            X[:, :-1], U, goal, xr_s, u_ref, rx, ru
        )
        xr_f = None if x_ref is None else x_ref[:, -1]
        Vx, Vxx = self.cost.terminal_derivatives(X[:, -1], goal, xr_f, rx)
        # Working dtype: the linearization's (backward_dtype); the cost derivatives come from
        # the full-precision trajectory, the gains go back to it.
        wd, out_dt = fx.dtype, X.dtype
        if wd != out_dt:
            l_x, l_u, l_xx, l_uu, l_ux, Vx, Vxx = (
                t.to(wd) for t in (l_x, l_u, l_xx, l_uu, l_ux, Vx, Vxx)
            )
            mu, k_warm = mu.to(wd), k_warm.to(wd)
            gaps = None if gaps is None else gaps.to(wd)
        Vxx = Vxx.expand(b, nx, nx)
        if gaps is not None:
            ws = [(Vxx @ gaps[:, -1].unsqueeze(-1)).squeeze(-1)]
            Vx = Vx + ws[0]
            gV = (Vx * gaps[:, -1]).sum(-1)
        l_vec = torch.cat([l_x, l_u], -1)  # [b, T, nx + nu]
        l_mat = torch.cat(
            [torch.cat([l_xx, l_ux.transpose(-1, -2)], -1), torch.cat([l_ux, l_uu], -1)], -2
        )  # [nx + nu, nx + nu]
        F = torch.cat([fx, fu], -1)  # [b, T, nx, nx + nu]
        Ft = F.transpose(-1, -2)
        low, high = self._bounds()
        low, high = (low - U).to(wd), (high - U).to(wd)  # bounds on δu, [b, T, nu]
        if not bool(boxed.all()):  # unconstrained gains: no bounds
            inf = torch.tensor(float("inf"), dtype=wd, device=U.device)
            low = torch.where(boxed.view(b, 1, 1), low, -inf)
            high = torch.where(boxed.view(b, 1, 1), high, inf)
        low, high = low.unbind(1), high.unbind(1)
        mu3 = mu.view(b, 1, 1)
        reg = self.regularization
        if reg != "state":
            mu_u = mu3 * torch.eye(nu, dtype=wd, device=U.device)
        if reg == "both":
            mu_x = mu3 * torch.eye(nx, dtype=wd, device=U.device)
        ks, Ks, qus, quus, oks = [], [], [], [], []
        for t in range(T - 1, -1, -1):
            Ft_t = Ft[:, t]
            q = torch.baddbmm(l_vec[:, t].unsqueeze(-1), Ft_t, Vx.unsqueeze(-1)).squeeze(-1)
            Qm = l_mat + Ft_t @ (Vxx @ F[:, t])
            Qx, Qu = q[:, :nx], q[:, nx:]
            Qxx, Qux, Quu = Qm[:, :nx, :nx], Qm[:, nx:, :nx], Qm[:, nx:, nx:]
            if reg == "state":
                FtF = Ft_t[:, nx:] @ F[:, t]  # [f_uᵀf_x  f_uᵀf_u]
                H = Quu + mu3 * FtF[:, :, nx:]
                Qux_r = Qux + mu3 * FtF[:, :, :nx]
            else:
                H, Qux_r = Quu + mu_u, Qux
            res = box_qp(H, Qu, low[t], high[t], k_warm[:, t], check=False)
            kt = res.solution
            Kt = -(res.inverse @ Qux_r)
            ks.append(kt)
            Ks.append(Kt)
            qus.append(Qu)
            quus.append(Quu)
            oks.append(res.ok)
            # Value function of the closed-loop policy δu = k + Kδx to first order in the
            # gradient (as Crocoddyl): V_x = Q_x + KᵀQ_u, V_xx = Q_xx + Q_xuK. Without clamped
            # controls and μ = 0 this equals Tassa's form; with clamps it keeps the expected
            # reduction α·ΔV₁ exact to first order, which the Armijo test relies on.
            Vx = torch.baddbmm(Qx.unsqueeze(-1), Kt.transpose(-1, -2), Qu.unsqueeze(-1))
            Vx = Vx.squeeze(-1)
            Vxx = torch.baddbmm(Qxx, Qux.transpose(-1, -2), Kt)
            Vxx = 0.5 * (Vxx + Vxx.transpose(-1, -2))
            if reg == "both":
                Vxx = Vxx + mu_x
            if gaps is not None:
                ws.append((Vxx @ gaps[:, t].unsqueeze(-1)).squeeze(-1))
                Vx = Vx + ws[-1]
                gV = gV + (Vx * gaps[:, t]).sum(-1)
        k = torch.stack(ks[::-1], 1)
        K = torch.stack(Ks[::-1], 1)
        ok = torch.stack(oks, 1).all(1) & torch.isfinite(k).all(-1).all(-1)
        ok = ok & torch.isfinite(K).flatten(1).all(-1)
        k = torch.where(ok.view(b, 1, 1), k, torch.zeros_like(k))
        K = torch.where(ok.view(b, 1, 1, 1), K, torch.zeros_like(K))
        Qu_all = torch.stack(qus[::-1], 1)
        Quu_all = torch.stack(quus[::-1], 1)
        dV1 = (k * Qu_all).sum((-1, -2))
        dV2 = 0.5 * (k.unsqueeze(-2) @ Quu_all @ k.unsqueeze(-1)).flatten(1).sum(-1)
        gap_terms = None
        if gaps is not None:
            W = torch.stack(ws[::-1], 1)  # [b, T+1, nx]
            gap_terms = (gV, (W * gaps).sum((-1, -2)), W)
        if wd != out_dt:
            k, K, dV1, dV2 = (t.to(out_dt) for t in (k, K, dV1, dV2))
            if gap_terms is not None:
                gap_terms = tuple(t.to(out_dt) for t in gap_terms)
        return k, K, dV1, dV2, ok, gap_terms

    # ------------------------------------------------------------------ solve
    @torch.no_grad()
    def solve(
        self,
        x0: torch.Tensor,
        u_init: torch.Tensor | None = None,
        targets: TensorDict | None = None,
        x_goal: torch.Tensor | None = None,
        x_init: torch.Tensor | None = None,
    ) -> TensorDict:
        """Solve ``B`` problems from ``x0 [B, nx]``.

        Args:
            x0: initial states ``[B, nx]``.
            u_init: warm start ``[B, T, nu]`` (clipped into the bounds); by default the
                constructor's ``warm_start(x0)``, else zeros.
            targets: TensorDict[B] with ``state_pl [B,T+1,nx]``, ``action_pl [B,T,nu]``,
                ``dual_state``, ``dual_action`` (same shapes): adds the ADMM residual terms of
                eq. admm_to with the solver's ``rho_x``, ``rho_u``.
            x_goal: goal state ``[nx]`` or ``[B, nx]`` overriding the cost's.
            x_init: with ``multiple_shooting=True``, a state trajectory ``[B, T+1, nx]`` to
                start from with ``u_init`` (need not be dynamically feasible, e.g. ADMM's
                ``X^PL``); by default the rollout of the controls.

        Returns:
            TensorDict[B] with ``state [B,T+1,nx]``, ``action [B,T,nu]``, ``feedback_gain
            [B,T,nu,nx]``, ``feedforward [B,T,nu]``, ``cost [B]`` (the objective minimized,
            residual terms included), ``task_cost [B]`` (without residual terms), ``converged
            [B]``, ``iterations [B]``. A problem whose initial rollout has a non-finite cost
            is returned as rolled out (``converged`` False, ``iterations`` 0): warm-start
            unstable systems (e.g. with gravity-compensating torques). With
            ``multiple_shooting``, also ``gap [B]``: the largest remaining defect
            ``|f̄|_∞`` (0 once a full step was taken; a problem that stops with gaps returns
            its gapped states).

        The iteration is Crocoddyl's ``SolverDDP::solve`` split the same way, each step batched
        over the problems it concerns: :class:`DDPProblems` (the checked inputs),
        :meth:`_active_problems`, :meth:`_compute_direction` (linearization and
        :meth:`backward_pass`), :meth:`_stopping_criteria`, :meth:`_forward_pass` (the line search
        of ``tryStep``) and :meth:`_accept_step`.
        """
        problems = DDPProblems.from_inputs(
            x0, targets, x_goal, self.cost.x_goal, state_dim=self.dynamics.state_dim,
            control_dim=self.dynamics.control_dim, horizon=self.horizon, dtype=self.dtype,
            device=self.device,
        )  # fmt: skip
        it = self._initial_iterate(problems, u_init, x_init)
        while True:
            idx = self._active_problems(it)
            if idx.numel() == 0:
                break
            it.iterations[idx] += 1
            direction = self._compute_direction(problems, it, idx)
            conv_now = self._stopping_criteria(it, idx, direction)
            step = self._forward_pass(problems, it, idx, direction, direction.ok & ~conv_now)
            self._accept_step(it, idx, direction, step, conv_now)
        return self._result(problems, it)

    # ------------------------------------------------------------------ solve steps
    def _total(self, problems: DDPProblems, X, U, idx) -> torch.Tensor:
        """The objective of eq. admm_to of problems ``idx`` at ``(X, U)``."""
        goal, x_ref, u_ref = problems.select(idx)
        return self.cost.total(X, U, goal, x_ref, u_ref, self.rho_x, self.rho_u)

    def _initial_iterate(self, problems: DDPProblems, u_init, x_init) -> DDPIterate:
        """The starting point: warm-start controls, their rollout (or ``x_init`` and its gaps)."""
        dyn, x0 = self.dynamics, problems.x0
        nx, nu, T, B = dyn.state_dim, dyn.control_dim, self.horizon, x0.shape[0]
        if u_init is None and self.warm_start is not None:
            u_init = self.warm_start(x0, problems.goal)
        if u_init is None:
            U = torch.zeros(B, T, nu, dtype=self.dtype, device=self.device)
        else:
            u_init = torch.as_tensor(u_init)
            if u_init.shape != (B, T, nu):
                raise ValueError(f"u_init must have shape {(B, T, nu)}, got {tuple(u_init.shape)}")
            U = self._clamp(u_init.to(x0))
        gaps = None
        if x_init is not None:
            if not self.multiple_shooting:
                raise ValueError(
                    "x_init (a state trajectory to start from) needs "
                    "BoxDDP(multiple_shooting=True); single shooting starts from the rollout"
                )
            x_init = torch.as_tensor(x_init)
            if x_init.shape != (B, T + 1, nx):
                raise ValueError(
                    f"x_init must have shape {(B, T + 1, nx)}, got {tuple(x_init.shape)}"
                )
            X = x_init.to(x0).clone()
            # Gaps f̄_0 = x0 − x_0, f̄_{t+1} = f(x_t, u_t) − x_{t+1}: one batched step.
            nxt = dyn.step(X[:, :-1].reshape(B * T, nx), U.reshape(B * T, nu)).reshape(B, T, nx)
            gaps = torch.cat([(x0 - X[:, 0]).unsqueeze(1), nxt - X[:, 1:]], 1)
        else:
            X = self.rollout(x0, U)
            if self.multiple_shooting:
                gaps = torch.zeros_like(X)
        J = self._total(problems, X, U, torch.arange(B, device=self.device))
        active = torch.isfinite(J)
        if gaps is not None:
            active &= torch.isfinite(gaps).flatten(1).all(-1)
        flags = {"dtype": torch.bool, "device": self.device}
        return DDPIterate(
            X=X,
            U=U,
            J=J,
            mu=torch.full((B,), self.mu_init, dtype=self.dtype, device=self.device),
            k=torch.zeros_like(U),
            K=torch.zeros(B, T, nu, nx, dtype=self.dtype, device=self.device),
            gaps=gaps,
            active=active,
            # Crocoddyl's is_feasible: FDDP problems become feasible at their first full step.
            feasible=torch.full((B,), gaps is None, **flags),
            boxed=torch.full((B,), self.box_gains == "always", **flags),
            converged=torch.zeros(B, **flags),
            iterations=torch.zeros(B, dtype=torch.long, device=self.device),
        )

    def _active_problems(self, it: DDPIterate) -> torch.Tensor:
        """Indices of the problems that take this iteration: every unfinished one below
        ``max_iterations``, or the first ``max_batch`` of them."""
        idx = (it.active & (it.iterations < self.max_iterations)).nonzero().squeeze(-1)
        return idx if self.max_batch is None else idx[: self.max_batch]

    def _compute_direction(self, problems: DDPProblems, it: DDPIterate, idx) -> DDPDirection:
        """Linearize problems ``idx`` along their nominal trajectory and run the backward pass,
        retrying failed ones with more regularization (Crocoddyl's ``computeDirection``)."""
        Xa, Ua, mua = it.X[idx], it.U[idx], it.mu[idx]
        lin_dyn = self._linearization_dynamics()
        lin_dt = self.dtype if lin_dyn is self.dynamics else self.backward_dtype
        with torch.enable_grad():
            fx, fu = linearize(lin_dyn, Xa[:, :-1].to(lin_dt), Ua.to(lin_dt))
        fx, fu = fx.detach(), fu.detach()
        ga, xra, ura = problems.select(idx)
        boxa, gapa = it.boxed[idx], rows(it.gaps, idx)
        ka, Ka, dV1, dV2, ok, gt = self.backward_pass(
            fx, fu, Xa, Ua, ga, xra, ura, mua, it.k[idx], boxa, gapa
        )
        retry = (~ok).nonzero().squeeze(-1)
        while retry.numel() > 0:
            mua[retry] = torch.clamp(mua[retry] * self.mu_factor, min=self.mu_min)
            retry = retry[mua[retry] <= self.mu_max]
            if retry.numel() == 0:
                break
            r = self.backward_pass(
                fx[retry], fu[retry], Xa[retry], Ua[retry], rows(ga, retry), rows(xra, retry),
                rows(ura, retry), mua[retry], ka[retry], boxa[retry], rows(gapa, retry),
            )  # fmt: skip
            ka[retry], Ka[retry], dV1[retry], dV2[retry], ok[retry] = r[:5]
            if gt is not None:
                for mine, new in zip(gt, r[5], strict=True):
                    mine[retry] = new
            retry = retry[~r[4]]
        return DDPDirection(ka, Ka, dV1, dV2, ok, gt, mua)

    def _stopping_criteria(self, it: DDPIterate, idx, d: DDPDirection) -> torch.Tensor:
        """Problems ``idx`` converged before stepping: a feasible direction whose expected
        reduction ``−(ΔV₁ + ΔV₂)`` is below ``tolerance · (1 + |J|)``."""
        scale = 1.0 + it.J[idx].abs()
        return d.ok & it.feasible[idx] & (-(d.dV1 + d.dV2) < self.tolerance * scale)

    def _forward_pass(
        self, problems: DDPProblems, it: DDPIterate, idx, d: DDPDirection, pending
    ) -> DDPStep:
        """Per-problem backtracking line search along ``d`` (Crocoddyl's ``tryStep`` loop).

        Step sizes in groups: the largest ``α`` alone first (usually accepted), then groups
        that are each one batched rollout of about ``_ONE_SHOT_ROLLOUTS`` trajectories (one
        ``α`` at a time for large batches, where compute dominates; all the remaining ones at
        once for small batches, where per-call overhead dominates). The largest accepted
        ``α`` of each problem is taken.
        """
        Xa, Ua, Ja = it.X[idx], it.U[idx], it.J[idx]
        feas_a, gapa = it.feasible[idx], rows(it.gaps, idx)
        accepted = torch.zeros_like(d.ok)
        alpha = torch.zeros_like(Ja)
        Xn, Un, Jn = Xa.clone(), Ua.clone(), Ja.clone()
        pending = pending.clone()
        remaining = list(self.line_search)
        while remaining:
            p = pending.nonzero().squeeze(-1)
            if p.numel() == 0:
                break
            first_try = len(remaining) == len(self.line_search)
            size = 1 if first_try else max(1, _ONE_SHOT_ROLLOUTS // p.numel())
            group, remaining = remaining[:size], remaining[size:]
            alphas = torch.tensor(group, dtype=self.dtype, device=self.device)
            Xt, Ut = self._closed_loop(
                problems.x0[idx[p]], Xa[p], Ua[p], d.k[p], d.K[p], alphas, rows(gapa, p)
            )
            A, b = len(group), p.numel()
            Jt = self._total(problems, Xt.flatten(0, 1), Ut.flatten(0, 1), idx[p].repeat(A))
            Jt = Jt.view(A, b)
            good = self._sufficient_decrease(Ja[p], Jt, alphas.view(A, 1), d, p, Xt, Xa[p], feas_a)
            any_good = good.any(0)
            first = torch.argmax(good.to(torch.uint8), 0)  # largest accepted step
            sel = p[any_good]
            cols = torch.arange(b, device=self.device)[any_good]
            best = first[any_good]
            Xn[sel], Un[sel], Jn[sel] = Xt[best, cols], Ut[best, cols], Jt[best, cols]
            accepted[sel] = True
            alpha[sel] = alphas[best]
            pending[sel] = False
        return DDPStep(Xn, Un, Jn, accepted, alpha)

    def _sufficient_decrease(self, J, Jt, a, d: DDPDirection, p, Xt, Xa, feas_a) -> torch.Tensor:
        """Armijo test ``[A, b]`` of the trial costs ``Jt`` against the expected reduction."""
        if d.gap_terms is None:
            expected = -(a * d.dV1[p] + a * a * d.dV2[p])
            return torch.isfinite(Jt) & ((J - Jt) >= self.armijo * expected)
        # FDDP's expected reduction α d₀ + ½α² d₁ (Crocoddyl's SolverFDDP::expectedImprovement),
        # with the gap terms of the backward pass and dv = Σ (V_xx f̄)·(x_try − x) of this rollout.
        gV, fVf, W = (g[p] for g in d.gap_terms)
        dv = (W.unsqueeze(0) * (Xt - Xa.unsqueeze(0))).sum((-1, -2))
        d0 = -d.dV1[p] - gV + dv
        d1 = -2.0 * d.dV2[p] + fVf - 2.0 * dv
        expected = a * d0 + 0.5 * a * a * d1
        dJ = J - Jt
        # while gaps remain, a small cost increase that closes them is accepted
        return torch.isfinite(Jt) & torch.where(
            expected >= 0, dJ >= self.armijo * expected, ~feas_a[p] & (dJ > 2.0 * expected)
        )

    def _accept_step(self, it: DDPIterate, idx, d: DDPDirection, s: DDPStep, conv_now) -> None:
        """Write the step of problems ``idx`` into ``it``: the regularization schedule,
        convergence, box-QP gains and (FDDP) the remaining gaps."""
        Ja, feas_a = it.J[idx], it.feasible[idx]
        mua = d.mu
        dec = mua / self.mu_factor
        big = s.accepted & (s.alpha >= self.step_decrease)
        mua = torch.where(big, torch.where(dec < self.mu_min, 0.0, dec), mua)
        failed = (~s.accepted & ~conv_now) | (s.accepted & (s.alpha <= self.step_increase))
        mua = torch.where(failed, torch.clamp(mua * self.mu_factor, min=self.mu_min), mua)
        small_step = s.accepted & feas_a & ((Ja - s.J) < self.tolerance * (1.0 + Ja.abs()))
        conv = conv_now | small_step
        it.X[idx], it.U[idx], it.J[idx], it.mu[idx] = s.X, s.U, s.J, mua
        # Box-QP gains from the first full step on, or when the clamped step found nothing.
        full = s.accepted & (s.alpha >= 1.0)
        it.boxed[idx] = it.boxed[idx] | full | ~s.accepted
        it.k[idx], it.K[idx] = d.k, d.K
        if it.gaps is not None:
            gapa = it.gaps[idx]
            it.gaps[idx] = torch.where(
                full.view(-1, 1, 1), 0.0, gapa * (1.0 - s.alpha).view(-1, 1, 1)
            )
            it.feasible[idx] = feas_a | full
        it.converged[idx] = conv
        it.active[idx] = ~conv & (mua <= self.mu_max)

    def _result(self, problems: DDPProblems, it: DDPIterate) -> TensorDict:
        """The solutions as a TensorDict[B] (see :meth:`solve`)."""
        task_cost = self.cost.total(it.X, it.U, problems.goal)
        extra = {} if it.gaps is None else {"gap": it.gaps.abs().flatten(1).amax(-1)}
        return TensorDict(
            {
                **extra,
                keys.STATE: it.X,
                keys.ACTION: it.U,
                keys.FEEDBACK_GAIN: it.K,
                keys.FEEDFORWARD: it.k,
                keys.COST: it.J,
                "task_cost": task_cost,
                keys.CONVERGED: it.converged,
                keys.ITERATIONS: it.iterations,
            },
            batch_size=[it.X.shape[0]],
            device=self.device,
        )
