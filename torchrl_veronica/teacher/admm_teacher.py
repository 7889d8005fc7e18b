"""ADMM teacher: the trajectory side of paper Algorithm 2 (eqs. admm_to, xr_update_main,
dual_updates).

Holds, for N trajectories, the TO solution ``(X^TO, U^TO)``, the policy-learning copies
``(X^PL, U^PL)`` and the scaled duals ``(λx, λu)`` as a TensorDict[N]:

* primal TO update (eq. admm_to): box-DDP with the residual terms
  ``ρx/2‖X − X^PL + λx‖² + ρu/2‖U − U^PL + λu‖²`` (absent at the first iteration), warm-started;
* primal PL update (eq. xr_update_main), solved to a stated tolerance:
  ``min_{X,U} w Σ_{i,t} ‖π(obs(x_i^t, goal_i)) − u_i^t‖² + ρx/2‖X^TO − X + λx‖²
  + ρu/2‖U^TO − U + λu‖²`` with the paper's ``Q_BC = (1/N) Σ_{i,t} ‖π(x_i^t) − u_i^t‖²``, i.e.
  ``w = 1/N`` (``bc_scale="mean_trajectories"``, default) or ``w = 1`` (``bc_scale="sum"``).
  The problem separates per sample ``(i, t)``: ``u`` has a closed form given ``x`` and the
  remaining ``x``-problem is a small nonlinear least-squares problem, solved for all ``N·T``
  samples at once in float64 to a stated gradient tolerance by Gauss–Newton (default: the
  policy and its Jacobian only) or by a damped exact Newton method (the policy's second
  derivatives too; see :meth:`ADMMTeacher.primal_pl_update`);
* dual update (eq. dual_updates): ``λ ← λ + X^TO − X^PL`` (and likewise for U).

Residuals (documented choice, RMS over trajectories of per-trajectory Frobenius norms):
``primal = rms_i‖X^TO_i − X^PL_i‖ + rms_i‖U^TO_i − U^PL_i‖`` and
``dual = ρx·rms_i‖X^PL,p+1_i − X^PL,p_i‖ + ρu·rms_i‖U^PL,p+1_i − U^PL,p_i‖``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from .. import keys
from .._utils import check_nonnegative, check_positive
from .box_ddp import BoxDDP
from .demonstrations import trajectory_demonstrations
from .neighbour_warm_start import NeighbourWarmStart
from .sharded_solver import ShardedSolver

__all__ = ["PL_METHODS", "ADMMTeacher"]

STATE_TO = "state_to"
ACTION_TO = "action_to"
#: per-trajectory solver outputs kept by ``state_dict`` (states/actions live in the variables,
#: feedback gains are not kept: they are large and recomputed by the next TO update).
_SUMMARY = (keys.COST, "task_cost", keys.CONVERGED, keys.ITERATIONS)
#: allowed ``bc_scale`` values: BC weight ``w = 1/N`` (paper) or ``w = 1``.
BC_SCALES = ("mean_trajectories", "sum")
#: allowed ``pl_method`` values: Gauss–Newton (π and ∂π/∂x), exact Newton (also ∇²π), or
#: ``auto``: Gauss–Newton, then exact Newton for the samples still unconverged after
#: ``_AUTO_NEWTON_AFTER`` iterations.
PL_METHODS = ("auto", "gauss_newton", "newton")
_AUTO_NEWTON_AFTER = 10
#: Levenberg–Marquardt: relative damping after a first rejection, and the level past which a
#: sample counts as stalled (no decrease found: round-off floor reached).
_MU_FIRST, _MU_STALL = 1e-3, 1e6
#: a sample also stops when its step is below ``_STEP_FLOOR·eps·(1 + ‖x‖)`` (``eps`` of the
#: policy dtype): the policy cannot resolve a smaller change of its input.
_STEP_FLOOR = 1.0


def _rms_norm(d: torch.Tensor) -> float:
    return float(d.flatten(1).square().sum(-1).mean().sqrt())


class ADMMTeacher:
    """Trajectory optimization side of ADMM (paper Algorithm 2).

    Args:
        task: a ``Task`` (``goal_state``, ``observation``, ``horizon``).
        solver: a :class:`BoxDDP` for the task (or a :class:`ShardedSolver` or a
            :class:`NeighbourWarmStart` of one); its
            ``rho_x``/``rho_u`` are set to these.
        rho_x, rho_u: ADMM penalties (paper: ρx ∈ {1, 10, 50}, ρu = 1).
        bc_scale: weight ``w`` of the behaviour-cloning term in the primal PL update:
            ``"mean_trajectories"`` (default, the paper's ``Q_BC = (1/N) Σ_{i,t}``, ``w = 1/N``)
            or ``"sum"`` (``w = 1``, the un-normalized sum of earlier versions).
        pl_tolerance: stopping tolerance of the primal PL solve: every sample's gradient norm
            must satisfy ``‖∇g(x)‖ ≤ pl_tolerance·(1 + ‖∇g(b)‖)`` (see :meth:`primal_pl_update`).
        pl_max_iterations: at most this many (Gauss–)Newton iterations per PL update.
        pl_method: ``"gauss_newton"`` (default: the Hessian ``2JᵀKJ + ρx I`` from the
            policy's Jacobian alone), ``"auto"`` (Gauss–Newton, then exact Newton for the
            samples it has not converged after 10 iterations) or ``"newton"`` (adds the
            policy's curvature ``2 Σ_k κ_k r_k ∇²π_k`` from the start, a double backward per
            state dimension: 10–25× the cost per iteration). On a trained kuka7 policy (a
            run's first PL update, N = 256, T = 200) Gauss–Newton took 19 s against exact
            Newton's 569 s, X^PL within 0.06 % of the PL step (``benchmarks/pl_update.py``).
        action_weight: per-action-dimension weights ``[nu]`` of the BC term (``None``: 1), e.g.
            ``1/s²`` for a policy trained on actions standardized by ``s``, so that the PL
            update minimizes the BC loss the policy update minimized. Settable later
            (``teacher.action_weight = ...``).
        pl_steps, pl_lr: **deprecated, ignored.** Step count and learning rate of the former
            Adam-based PL update; still accepted so that existing callers keep working.
        chunk_size: solve the TO problems (and the PL problems) in batches of this many
            trajectories (``None``: all at once).

    Examples:
        See ``tests/teacher/test_admm_teacher.py``.
    """

    def __init__(
        self,
        task,
        solver: BoxDDP,
        *,
        rho_x: float,
        rho_u: float,
        bc_scale: str = "mean_trajectories",
        pl_tolerance: float = 1e-8,
        pl_max_iterations: int = 50,
        pl_method: str = "gauss_newton",
        action_weight=None,
        pl_steps: int | None = None,
        pl_lr: float | None = None,
        chunk_size: int | None = None,
    ) -> None:
        del pl_steps, pl_lr  # deprecated: the PL update is an exact solve (primal_pl_update)
        if not isinstance(solver, (BoxDDP, ShardedSolver, NeighbourWarmStart)):
            raise ValueError(
                "solver must be a BoxDDP, a ShardedSolver or a NeighbourWarmStart, got "
                f"{type(solver).__name__}"
            )
        if solver.horizon != task.horizon:
            raise ValueError(f"solver horizon {solver.horizon} != task horizon {task.horizon}")
        self.task = task
        self.solver = solver
        self.rho_x = check_positive("rho_x", rho_x)
        self.rho_u = check_positive("rho_u", rho_u)
        solver.rho_x, solver.rho_u = self.rho_x, self.rho_u
        if not isinstance(bc_scale, str) or bc_scale not in BC_SCALES:
            raise ValueError(f"bc_scale must be one of {list(BC_SCALES)!r}, got {bc_scale!r}")
        self.bc_scale = bc_scale
        self.pl_tolerance = check_nonnegative("pl_tolerance", pl_tolerance)
        if isinstance(pl_max_iterations, bool) or int(pl_max_iterations) != pl_max_iterations:
            raise ValueError(f"pl_max_iterations must be an integer, got {pl_max_iterations!r}")
        if int(pl_max_iterations) < 0:
            raise ValueError(f"pl_max_iterations must be >= 0, got {pl_max_iterations!r}")
        self.pl_max_iterations = int(pl_max_iterations)
        if not isinstance(pl_method, str) or pl_method not in PL_METHODS:
            raise ValueError(f"pl_method must be one of {list(PL_METHODS)!r}, got {pl_method!r}")
        self.pl_method = pl_method
        self.action_weight = action_weight
        if chunk_size is not None and int(chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1 or None, got {chunk_size!r}")
        self.chunk_size = None if chunk_size is None else int(chunk_size)
        self.initial: TensorDict | None = None
        self.variables: TensorDict | None = None
        self.solution: TensorDict | None = None
        self.iteration = 0
        self._pl_change: tuple[float, float] | None = None

    @property
    def action_weight(self) -> torch.Tensor | None:
        """Per-action BC weights ``[nu]`` of the primal PL update (``None``: all 1)."""
        return self._action_weight_value

    @action_weight.setter
    def action_weight(self, value) -> None:
        if value is None:
            self._action_weight_value = None
            return
        t = torch.as_tensor(value, dtype=torch.float64).detach().clone().cpu()
        if t.dim() != 1 or not bool(torch.isfinite(t).all()) or not bool((t > 0).all()):
            raise ValueError(
                f"action_weight must be None or a vector [nu] of finite values > 0, got "
                f"{t.tolist()}"
            )
        self._action_weight_value = t

    def _action_weight(self, nu: int, device) -> torch.Tensor:
        t = self._action_weight_value
        if t is None:
            return torch.ones(nu, dtype=torch.float64, device=device)
        if t.numel() != nu:
            raise ValueError(f"action_weight has {t.numel()} entries but the actions have {nu}")
        return t.to(device)

    # ------------------------------------------------------------------ setup
    def reset(self, initial: TensorDict) -> None:
        """Start from ``initial`` TensorDict[N] with ``"state" [N, nx]`` and ``"goal" [N, ng]``."""
        for key in (keys.STATE, keys.GOAL):
            if key not in initial.keys():
                raise KeyError(f"initial is missing key {key!r}")
        if initial.batch_dims != 1:
            raise ValueError(f"initial must be a TensorDict[N], got {tuple(initial.batch_size)}")
        s = self.solver
        self.initial = TensorDict(
            {
                keys.STATE: initial.get(keys.STATE).to(dtype=s.dtype, device=s.device),
                keys.GOAL: initial.get(keys.GOAL).to(dtype=s.dtype, device=s.device),
            },
            batch_size=initial.batch_size,
            device=s.device,
        )
        self.variables = None
        self.solution = None
        self.iteration = 0
        self._pl_change = None

    def _require(self, what: str) -> None:
        if self.initial is None:
            raise RuntimeError(f"call reset(initial) before {what}")
        if what != "primal_to_update()" and self.variables is None:
            raise RuntimeError(f"call primal_to_update() before {what}")

    @property
    def num_trajectories(self) -> int:
        return 0 if self.initial is None else self.initial.batch_size[0]

    def targets(self) -> TensorDict:
        """The consensus targets of eq. admm_to: ``state_pl``, ``action_pl``, duals (TD[N])."""
        self._require("targets()")
        return self.variables.select(
            keys.STATE_PL, keys.ACTION_PL, keys.DUAL_STATE, keys.DUAL_ACTION
        )

    # ------------------------------------------------------------------ ADMM steps
    def primal_to_update(self) -> TensorDict:
        """Eq. admm_to for all N trajectories (warm-started box-DDP); returns the solver output.

        Warm start: the previous ``U^TO``; with a ``BoxDDP(multiple_shooting=True)`` solver also
        the consensus states ``X^PL`` as its (infeasible) initial state trajectory (FDDP).
        """
        self._require("primal_to_update()")
        x0 = self.initial.get(keys.STATE)
        x_goal = self.task.goal_state(self.initial.get(keys.GOAL)).to(x0)
        n = x0.shape[0]
        step = self.chunk_size or n
        targets = None if self.variables is None else self.targets()
        u_init = None if self.variables is None else self.variables.get(ACTION_TO)
        x_init = None
        if self.variables is not None and getattr(self.solver, "multiple_shooting", False):
            x_init = self.variables.get(keys.STATE_PL)
        parts = []
        for i in range(0, n, step):
            sl = slice(i, i + step)
            parts.append(
                self.solver.solve(
                    x0[sl],
                    u_init=None if u_init is None else u_init[sl],
                    targets=None if targets is None else targets[sl],
                    x_goal=x_goal[sl],
                    **({} if x_init is None else {"x_init": x_init[sl]}),
                )
            )
        out = torch.cat(parts, 0) if len(parts) > 1 else parts[0]
        self.solution = out
        X, U = out.get(keys.STATE), out.get(keys.ACTION)
        if self.variables is None:
            # X^PL, U^PL start as the first TO solution; duals start at zero (Algorithm 2).
            self.variables = TensorDict(
                {
                    STATE_TO: X.clone(),
                    ACTION_TO: U.clone(),
                    keys.STATE_PL: X.clone(),
                    keys.ACTION_PL: U.clone(),
                    keys.DUAL_STATE: torch.zeros_like(X),
                    keys.DUAL_ACTION: torch.zeros_like(U),
                },
                batch_size=[n],
                device=X.device,
            )
        else:
            self.variables.set(STATE_TO, X.clone())
            self.variables.set(ACTION_TO, U.clone())
        self.iteration += 1
        return out

    def primal_pl_update(self, policy) -> dict:
        """Eq. xr_update_main: the primal PL update for all N trajectories at once.

        With ``w`` the BC weight (``bc_scale``), ``c_k`` the per-action weights
        (``action_weight``, default 1; ``w_k = w·c_k``), ``a = U^TO + λu`` and
        ``b = X^TO + λx``, the objective
        ``Σ_{i,t<T} Σ_k w_k (π_k(obs(x_i^t, goal_i)) − u_{i,k}^t)² + ρx/2‖X − b‖² + ρu/2‖U − a‖²``
        separates per sample ``(i, t)``. The terminal state only enters the residual, so
        ``x_T = b_T``. Given ``x_t`` the minimizing control is
        ``u_{t,k} = (w_k·π_k(o_t) + ρu/2·a_{t,k}) / (w_k + ρu/2)``; substituting it leaves
        ``g(x) = Σ_k κ_k (π_k(obs(x)) − a_k)² + ρx/2‖x − b‖²`` with
        ``κ_k = w_k·(ρu/2) / (w_k + ρu/2)``, whose gradient equals the gradient of the full
        objective w.r.t. ``x_t`` at that ``u_t``.

        ``g`` is minimized for all ``N·T`` samples at once (a Python loop over iterations
        only) in float64 by Levenberg–Marquardt-damped (Gauss–)Newton steps. With
        ``J = ∂π/∂x`` (through ``task.observation``: one batched vector-Jacobian product per
        action dimension) and ``K = diag(κ)``, ``H_GN = 2 JᵀKJ + ρx I``; exact Newton adds
        the curvature ``2 Σ_k κ_k (π_k − a_k) ∇²π_k`` (one double backward per state
        dimension), falling back to ``H_GN`` for samples where that matrix is not positive
        definite. The step solves ``(H + μ·s I) δ = −∇g`` with ``s = tr(H_GN)/nx``.
        Gauss–Newton converges linearly at the rate ``‖2 Σ_k κ_k r_k ∇²π_k‖ / λ_min(H_GN)``,
        small for most samples when ``κ ≪ ρx`` (the paper's ``w = 1/N``): a few iterations
        reach the tolerance at a fraction of the exact method's cost per iteration. Samples
        with large BC residuals on a curved policy converge slowly under Gauss–Newton:
        ``pl_method="auto"`` hands those still unconverged after 10 iterations to exact
        Newton, computing the curvature for them only (``benchmarks/pl_update.py``).
        Each sample starts from whichever of ``b`` and the previous ``X^PL`` has the lower
        ``g``. A step is accepted when it decreases ``g`` (or, within round-off of ``g``,
        decreases ``‖∇g‖``); the per-sample damping ``μ`` (0 at first, and again at the
        switch to Newton) shrinks ×10 on acceptance and grows ×10 (from 1e-3) on rejection.

        Stopping rule: a sample has converged when
        ``‖∇g(x)‖₂ ≤ pl_tolerance·(1 + ‖∇g(b)‖₂)`` (``∇g(b)``: the gradient at the TO
        target, so the test does not depend on the start). A sample also stops, without
        converging, when its damping exceeds 1e6 or its step is below
        ``eps·(1 + ‖x‖)`` (``eps`` of the policy dtype): no decrease is left above round-off.
        That is how a float32 policy ends: its outputs are float32-accurate only, so the
        attainable ``‖∇g‖`` is ~1e-6 to 1e-5 rather than 1e-8, and ``converged`` is ``False``
        while ``X^PL`` is exact to float32 precision. The loop ends when every sample has
        stopped or after ``pl_max_iterations`` iterations. The policy runs in eval mode on
        inputs cast to its parameters' dtype and device; its training flags, parameters and
        their ``.grad`` are left as they were.

        Args:
            policy: a ``TensorDictModule`` reading ``"observation"`` and writing ``"action"``,
                with parameters and differentiable in its input.

        Returns:
            ``q_bc``: the paper's ``Q_BC = (1/N) Σ_{i,t} ‖π(x_i^t) − u_i^t‖²`` at the solution
            (always ``1/N``-scaled and unweighted, whatever ``bc_scale`` and
            ``action_weight``); ``objective``: the minimized objective above (BC term weighted
            by ``w_k``); ``iterations``: iterations used (max
            over chunks); ``max_grad_norm``: ``max ‖∇g‖₂`` over samples; ``converged``: whether
            every sample met the tolerance. All at the float64 solution, before ``X^PL`` and
            ``U^PL`` are stored in the variables' dtype.
        """
        self._require("primal_pl_update()")
        params = list(policy.parameters())
        if not params:
            raise ValueError(
                "primal_pl_update needs a policy module with parameters (their dtype and "
                f"device set the policy input); {type(policy).__name__} has none"
            )
        p_dtype, p_device = params[0].dtype, params[0].device
        v = self.variables
        f64 = torch.float64
        X_to, U_to = v.get(STATE_TO).to(f64), v.get(ACTION_TO).to(f64)
        lam_x, lam_u = v.get(keys.DUAL_STATE).to(f64), v.get(keys.DUAL_ACTION).to(f64)
        X_old, U_old = v.get(keys.STATE_PL), v.get(keys.ACTION_PL)
        n, T = U_to.shape[:2]
        nu = U_to.shape[-1]
        w = 1.0 / n if self.bc_scale == "mean_trajectories" else 1.0
        weight = self._action_weight(nu, U_to.device)
        wk = w * weight  # the BC weight of each action dimension
        hu = 0.5 * self.rho_u
        kappa = wk * hu / (wk + hu)
        B, A = X_to + lam_x, U_to + lam_u
        goal = self.initial.get(keys.GOAL).to(f64)
        X, U, P = B.clone(), torch.empty_like(A), torch.empty_like(A)
        iterations, max_grad, converged = 0, 0.0, True
        step = self.chunk_size or n
        flags = [(m, m.training) for m in policy.modules()]
        policy.eval()
        try:
            for i in range(0, n, step):
                sl = slice(i, i + step)
                x, pi, gn, ok, it = self._solve_pl(
                    policy, p_dtype, p_device, kappa, B[sl, :T], A[sl], goal[sl], X_old[sl, :T]
                )
                X[sl, :T], P[sl] = x, pi
                iterations, max_grad = max(iterations, it), max(max_grad, float(gn.max()))
                converged = converged and bool(ok.all())
        finally:
            for m, training in flags:
                m.training = training
        U = (wk * P + hu * A) / (wk + hu)
        bc = (P - U).square().sum()
        weighted_bc = (weight * (P - U).square()).sum()
        total = w * weighted_bc + 0.5 * self.rho_x * (B - X).square().sum()
        total = total + hu * (A - U).square().sum()
        X, U = X.to(X_old.dtype), U.to(U_old.dtype)
        self._pl_change = (_rms_norm(X - X_old), _rms_norm(U - U_old))
        v.set(keys.STATE_PL, X)
        v.set(keys.ACTION_PL, U)
        return {
            "q_bc": float(bc) / n,
            "objective": float(total),
            "iterations": int(iterations),
            "max_grad_norm": max_grad,
            "converged": converged,
        }

    def _policy_derivatives(self, policy, p_dtype, p_device, x, goal, a, kappa, newton):
        """``π(obs(x, goal)) [S, nu]``, ``J = ∂π/∂x [S, nu, nx]`` and, with ``newton``, the
        curvature term ``Σ_k κ_k (π_k − a_k) ∇²π_k [S, nx, nx]`` (double backward through the
        policy; zero where the policy has no second-order graph, e.g. ReLU networks; ``None``
        without ``newton``), all in float64.

        ``J`` comes from ``nu`` batched VJPs: on the 7-DOF 3×256 residual policy they measured
        faster than ``torch.autograd.grad(is_grads_batched=True)``, ``vmap(jacrev)`` (1.2–1.3×
        slower) and ``vmap(jacfwd)`` (4×), see ``benchmarks/pl_update.py``."""
        S, nx = x.shape
        nu = a.shape[-1]
        with torch.enable_grad():
            xr = x.detach().requires_grad_(True)
            obs = self.task.observation(xr, goal)
            td = TensorDict({keys.OBSERVATION: obs.to(dtype=p_dtype, device=p_device)}, [S])
            act = policy(td).get(keys.ACTION)
            if tuple(act.shape) != (S, nu):
                raise ValueError(
                    f"policy returned an action of shape {tuple(act.shape)}, expected {(S, nu)}"
                )
            pi = act.to(dtype=x.dtype, device=x.device)
            if not pi.requires_grad:
                raise ValueError(
                    "primal_pl_update needs a policy differentiable w.r.t. its observation: "
                    "its action does not require grad (no autograd path from the input)"
                )
            rows = []
            for k in range(nu):
                (gk,) = torch.autograd.grad(
                    pi[:, k].sum(),
                    xr,
                    retain_graph=newton or k < nu - 1,
                    create_graph=newton,
                    allow_unused=True,
                )
                rows.append(torch.zeros_like(xr) if gk is None else gk)
            J = torch.stack(rows, 1)
            if not newton:
                return pi.detach(), J.detach(), None
            h = (J * (kappa * (pi - a)).detach().unsqueeze(-1)).sum(1)  # Σ_k κ_k r_k ∇π_k
            curv = torch.zeros(S, nx, nx, dtype=x.dtype, device=x.device)
            if h.requires_grad:
                for j in range(nx):
                    (hj,) = torch.autograd.grad(
                        h[:, j].sum(), xr, retain_graph=j < nx - 1, allow_unused=True
                    )
                    if hj is not None:
                        curv[:, j] = hj
        return pi.detach(), J.detach(), 0.5 * (curv + curv.transpose(-1, -2))

    def _solve_pl(self, policy, p_dtype, p_device, kappa, b, a, goal, x_prev):
        """Damped (Gauss–)Newton on ``g`` (see :meth:`primal_pl_update`) for ``b [n,T,nx]``,
        ``a [n,T,nu]`` and the per-action ``κ [nu]``; returns ``x``, ``π(x)`` (both
        ``[n,T,·]``), the final ``‖∇g‖ [S]``, the converged mask ``[S]`` and the iteration
        count."""
        nc, T, nx = b.shape
        nu = a.shape[-1]
        S = nc * T
        b, a = b.reshape(S, nx), a.reshape(S, nu)
        goal = goal.unsqueeze(1).expand(nc, T, goal.shape[-1]).reshape(S, -1)
        x_prev = x_prev.to(b).reshape(S, nx)
        rho_x, hx = self.rho_x, 0.5 * self.rho_x
        eye = torch.eye(nx, dtype=b.dtype, device=b.device)
        eps = torch.finfo(p_dtype).eps
        newton = self.pl_method == "newton"

        def evaluate(x, idx):
            pi, J, curv = self._policy_derivatives(
                policy, p_dtype, p_device, x, goal[idx], a[idx], kappa, newton
            )
            r, d = pi - a[idx], x - b[idx]
            g = (kappa * r.square()).sum(-1) + hx * d.square().sum(-1)
            grad = 2 * torch.einsum("sij,si->sj", J, kappa * r) + rho_x * d
            return [x, pi, J, curv, g, grad]

        def select(mask, new, old):
            return [
                None if o is None else torch.where(mask.view(-1, *[1] * (o.dim() - 1)), n, o)
                for n, o in zip(new, old, strict=True)
            ]

        every = torch.arange(S, device=b.device)
        state = evaluate(b.clone(), every)  # x, pi, J, curv, g, grad
        tol = self.pl_tolerance * (1 + state[5].norm(dim=-1))
        if not torch.equal(x_prev, b):
            cand = evaluate(x_prev, every)
            state = select(cand[4] < state[4], cand, state)
        mu = torch.zeros(S, dtype=b.dtype, device=b.device)
        stalled = torch.zeros(S, dtype=torch.bool, device=b.device)
        it = 0
        while True:
            x, pi, J, curv, g, grad = state
            gn = grad.norm(dim=-1)
            done = gn <= tol
            active = ~done & ~stalled
            if it >= self.pl_max_iterations or not bool(active.any()):
                break
            idx = active.nonzero().squeeze(-1)
            if self.pl_method == "auto" and it == _AUTO_NEWTON_AFTER and not newton:
                # Gauss–Newton has not converged these samples: exact Newton from here on
                # (their curvature computed now; the others never need it).
                newton = True
                state[3] = torch.zeros(S, nx, nx, dtype=b.dtype, device=b.device)
                state[3][idx] = evaluate(x[idx], idx)[3]
                curv = state[3]
                mu[idx] = 0.0
            Ja = J[idx]
            H_gn = 2 * Ja.transpose(-1, -2) @ (kappa[:, None] * Ja) + rho_x * eye
            damp = (mu[idx] * H_gn.diagonal(dim1=-2, dim2=-1).mean(-1))[:, None, None] * eye
            if curv is None:  # Gauss–Newton: always positive definite
                L = torch.linalg.cholesky(H_gn + damp)
            else:
                H = H_gn + 2 * curv[idx] + damp
                L, info = torch.linalg.cholesky_ex(H)
                indefinite = info != 0
                if bool(indefinite.any()):  # Newton matrix not positive definite: Gauss–Newton
                    L[indefinite] = torch.linalg.cholesky(H_gn[indefinite] + damp[indefinite])
            delta = -torch.cholesky_solve(grad[idx].unsqueeze(-1), L).squeeze(-1)
            xa = x[idx]
            # A step the policy cannot resolve (below its input precision): stop the sample.
            tiny = delta.norm(dim=-1) <= _STEP_FLOOR * eps * (1 + xa.norm(dim=-1))
            trial = evaluate(xa + delta, idx)
            gt, g0 = trial[4], g[idx]
            gnt = trial[5].norm(dim=-1)
            ok = (gt < g0) | ((gt <= g0 + 16 * eps * g0) & (gnt < gn[idx]))
            ok &= torch.isfinite(gt) & torch.isfinite(trial[5]).all(-1) & ~tiny
            acc, rej = idx[ok], idx[~ok]
            for s, t in zip(state, trial, strict=True):
                if s is not None:  # (the curvature is None for Gauss–Newton)
                    s[acc] = t[ok]
            mu[acc] = mu[acc] / 10
            mu[rej] = torch.clamp(mu[rej] * 10, min=_MU_FIRST)
            stalled[rej] = (mu[rej] > _MU_STALL) | tiny[~ok]
            it += 1
        return x.view(nc, T, nx), pi.view(nc, T, nu), gn, done, it

    def dual_update(self) -> None:
        """Eq. dual_updates: ``λx ← λx + X^TO − X^PL``, ``λu ← λu + U^TO − U^PL``."""
        self._require("dual_update()")
        v = self.variables
        v.set(keys.DUAL_STATE, v.get(keys.DUAL_STATE) + v.get(STATE_TO) - v.get(keys.STATE_PL))
        v.set(keys.DUAL_ACTION, v.get(keys.DUAL_ACTION) + v.get(ACTION_TO) - v.get(keys.ACTION_PL))

    def residuals(self) -> dict[str, float]:
        """Primal and dual residuals (module docstring); ``dual`` is 0 before any PL update."""
        self._require("residuals()")
        v = self.variables
        primal = _rms_norm(v.get(STATE_TO) - v.get(keys.STATE_PL)) + _rms_norm(
            v.get(ACTION_TO) - v.get(keys.ACTION_PL)
        )
        dual = 0.0
        if self._pl_change is not None:
            dual = self.rho_x * self._pl_change[0] + self.rho_u * self._pl_change[1]
        return {"primal": primal, "dual": dual}

    # ------------------------------------------------------------------ outputs
    def demonstrations(self) -> TensorDict:
        """TensorDict[N, T] of the consensus PL trajectories for behaviour cloning.

        Keys: ``observation`` (``task.observation`` of ``X^PL`` at ``t = 0 … T−1``), expert
        ``action`` (``U^PL``), ``goal``, ``state`` (``X^PL``), ``trajectory_id``, ``time_index``
        (int64) and ``cost`` (the trajectory's last TO task cost, repeated over ``t``). Floating
        entries are in torch's default dtype, on the CPU.
        """
        self._require("demonstrations()")
        v = self.variables
        cost = self.solution.get("task_cost") if self.solution is not None else None
        return trajectory_demonstrations(
            self.task,
            v.get(keys.STATE_PL),
            v.get(keys.ACTION_PL),
            self.initial.get(keys.GOAL),
            cost,
        )

    # ------------------------------------------------------------------ resume
    def state_dict(self) -> dict:
        """Plain dict (tensors on CPU) for ``torch.save``: iteration, initial conditions, the
        ADMM variables and a summary of the last TO solution (costs, convergence)."""
        return {
            "iteration": self.iteration,
            "rho_x": self.rho_x,
            "rho_u": self.rho_u,
            "initial": None if self.initial is None else self.initial.cpu().to_dict(),
            "variables": None if self.variables is None else self.variables.cpu().to_dict(),
            "solution": None
            if self.solution is None
            else self.solution.select(*_SUMMARY).cpu().to_dict(),
            "pl_change": self._pl_change,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned (on the solver's device and dtype)."""
        for key in ("iteration", "initial", "variables", "solution"):
            if key not in state:
                raise KeyError(f"teacher state is missing key {key!r}")
        dev, dt = self.solver.device, self.solver.dtype

        def td(d):
            if d is None:
                return None
            out = TensorDict.from_dict(d, device=dev)
            return out.apply(lambda t: t.to(dt) if t.dtype.is_floating_point else t)

        self.iteration = int(state["iteration"])
        self.initial = td(state["initial"])
        if self.initial is not None:
            self.initial.batch_size = self.initial.get(keys.STATE).shape[:1]
        self.variables = td(state["variables"])
        if self.variables is not None:
            self.variables.batch_size = self.variables.get(keys.STATE_PL).shape[:1]
        self.solution = td(state["solution"])
        if self.solution is not None:
            self.solution.batch_size = self.solution.get(keys.COST).shape[:1]
        pl = state.get("pl_change")
        self._pl_change = None if pl is None else (float(pl[0]), float(pl[1]))
