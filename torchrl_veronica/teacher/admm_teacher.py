"""ADMM teacher: the trajectory side of paper Algorithm 1 (eqs. admm_to, xr_update_main,
dual_updates).

Holds, for N trajectories, the TO solution ``(X^TO, U^TO)``, the policy-learning copies
``(X^PL, U^PL)`` and the scaled duals ``(λx, λu)`` as a TensorDict[N]:

* primal TO update (eq. admm_to): box-DDP with the residual terms
  ``ρx/2‖X − X^PL + λx‖² + ρu/2‖U − U^PL + λu‖²`` (absent at the first iteration), warm-started;
* primal PL update (eq. xr_update_main):
  ``min_{X,U} Q_BC(X, U, W) + ρx/2‖X^TO − X + λx‖² + ρu/2‖U^TO − U + λu‖²`` with
  ``Q_BC = Σ_t ‖π(obs(x_t, goal)) − u_t‖²``, by Adam on all trajectories at once (the objective
  is separable per trajectory and Adam is element-wise, so this equals N independent solves);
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

__all__ = ["ADMMTeacher"]

STATE_TO = "state_to"
ACTION_TO = "action_to"
#: per-trajectory solver outputs kept by ``state_dict`` (states/actions live in the variables,
#: feedback gains are not kept: they are large and recomputed by the next TO update).
_SUMMARY = (keys.COST, "task_cost", keys.CONVERGED, keys.ITERATIONS)


def _rms_norm(d: torch.Tensor) -> float:
    return float(d.flatten(1).square().sum(-1).mean().sqrt())


class ADMMTeacher:
    """Trajectory optimization side of ADMM (paper Algorithm 1).

    Args:
        task: a ``Task`` (``goal_state``, ``observation``, ``horizon``).
        solver: a :class:`BoxDDP` for the task; its ``rho_x``/``rho_u`` are set to these.
        rho_x, rho_u: ADMM penalties (paper: ρx ∈ {1, 10, 50}, ρu = 1).
        pl_steps: Adam steps of the primal PL update.
        pl_lr: Adam learning rate of the primal PL update.
        chunk_size: solve the TO problems in batches of this many (``None``: all at once).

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
        pl_steps: int = 50,
        pl_lr: float = 1e-2,
        chunk_size: int | None = None,
    ) -> None:
        if not isinstance(solver, BoxDDP):
            raise ValueError(f"solver must be a BoxDDP, got {type(solver).__name__}")
        if solver.horizon != task.horizon:
            raise ValueError(f"solver horizon {solver.horizon} != task horizon {task.horizon}")
        self.task = task
        self.solver = solver
        self.rho_x = check_positive("rho_x", rho_x)
        self.rho_u = check_positive("rho_u", rho_u)
        solver.rho_x, solver.rho_u = self.rho_x, self.rho_u
        if int(pl_steps) < 0:
            raise ValueError(f"pl_steps must be >= 0, got {pl_steps!r}")
        self.pl_steps = int(pl_steps)
        self.pl_lr = check_nonnegative("pl_lr", pl_lr)
        if chunk_size is not None and int(chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1 or None, got {chunk_size!r}")
        self.chunk_size = None if chunk_size is None else int(chunk_size)
        self.initial: TensorDict | None = None
        self.variables: TensorDict | None = None
        self.solution: TensorDict | None = None
        self.iteration = 0
        self._pl_change: tuple[float, float] | None = None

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
        """Eq. admm_to for all N trajectories (warm-started box-DDP); returns the solver output."""
        self._require("primal_to_update()")
        x0 = self.initial.get(keys.STATE)
        x_goal = self.task.goal_state(self.initial.get(keys.GOAL)).to(x0)
        n = x0.shape[0]
        step = self.chunk_size or n
        targets = None if self.variables is None else self.targets()
        u_init = None if self.variables is None else self.variables.get(ACTION_TO)
        parts = []
        for i in range(0, n, step):
            sl = slice(i, i + step)
            parts.append(
                self.solver.solve(
                    x0[sl],
                    u_init=None if u_init is None else u_init[sl],
                    targets=None if targets is None else targets[sl],
                    x_goal=x_goal[sl],
                )
            )
        out = torch.cat(parts, 0) if len(parts) > 1 else parts[0]
        self.solution = out
        X, U = out.get(keys.STATE), out.get(keys.ACTION)
        if self.variables is None:
            # X^PL, U^PL start as the first TO solution; duals start at zero (Algorithm 1).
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

    def primal_pl_update(self, policy) -> dict[str, float]:
        """Eq. xr_update_main by ``pl_steps`` Adam steps over all trajectories at once.

        Args:
            policy: a ``TensorDictModule`` reading ``"observation"`` and writing ``"action"``;
                its parameters are not updated.

        Returns:
            ``{"q_bc": ..., "objective": ...}`` at the final iterate (sums over trajectories).
        """
        self._require("primal_pl_update()")
        v = self.variables
        X_to, U_to = v.get(STATE_TO), v.get(ACTION_TO)
        lam_x, lam_u = v.get(keys.DUAL_STATE), v.get(keys.DUAL_ACTION)
        X_old, U_old = v.get(keys.STATE_PL), v.get(keys.ACTION_PL)
        X = X_old.detach().clone().requires_grad_(True)
        U = U_old.detach().clone().requires_grad_(True)
        n, T = U.shape[:2]
        goal = self.initial.get(keys.GOAL).unsqueeze(1).expand(n, T, -1)
        params = [p for p in policy.parameters()]
        p_dtype = params[0].dtype if params else X.dtype
        p_device = params[0].device if params else X.device

        def objective():
            obs = self.task.observation(X[:, :T], goal.to(X))
            td = TensorDict(
                {keys.OBSERVATION: obs.to(dtype=p_dtype, device=p_device)}, batch_size=[n, T]
            )
            act = policy(td).get(keys.ACTION).to(U)
            q_bc = (act - U).square().sum()
            res = 0.5 * self.rho_x * (X_to - X + lam_x).square().sum()
            res = res + 0.5 * self.rho_u * (U_to - U + lam_u).square().sum()
            return q_bc, q_bc + res

        opt = torch.optim.Adam([X, U], lr=self.pl_lr)
        with torch.enable_grad():
            for _ in range(self.pl_steps):
                _, total = objective()
                gx, gu = torch.autograd.grad(total, [X, U])
                X.grad, U.grad = gx, gu
                opt.step()
            q_bc, total = objective()
        X, U = X.detach(), U.detach()
        self._pl_change = (_rms_norm(X - X_old), _rms_norm(U - U_old))
        v.set(keys.STATE_PL, X)
        v.set(keys.ACTION_PL, U)
        return {"q_bc": float(q_bc.detach()), "objective": float(total.detach())}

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
        X, U = v.get(keys.STATE_PL), v.get(keys.ACTION_PL)
        n, T = U.shape[:2]
        goal = self.initial.get(keys.GOAL).unsqueeze(1).expand(n, T, -1)
        obs = self.task.observation(X[:, :T], goal.to(X))
        cost = self.solution.get("task_cost") if self.solution is not None else None
        if cost is None:
            cost = torch.full((n,), float("nan"), dtype=X.dtype, device=X.device)
        fdt = torch.get_default_dtype()
        return (
            TensorDict(
                {
                    keys.OBSERVATION: obs.to(fdt),
                    keys.ACTION: U.to(fdt),
                    keys.GOAL: goal.to(fdt),
                    keys.STATE: X[:, :T].to(fdt),
                    keys.TRAJECTORY_ID: torch.arange(n, device=X.device).view(n, 1).expand(n, T),
                    keys.TIME_INDEX: torch.arange(T, device=X.device).view(1, T).expand(n, T),
                    keys.COST: cost.to(fdt).view(n, 1).expand(n, T),
                },
                batch_size=[n, T],
                device=X.device,
            )
            .to("cpu")
            .clone()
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
