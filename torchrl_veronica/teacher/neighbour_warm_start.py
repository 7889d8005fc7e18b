"""Nearest-neighbour warm start for large batches of trajectory-optimization problems.

The first primal TO update (paper eq. admm_to without residual terms, Algorithm 2) of a large
data set solves N problems that differ only in ``(x0, x_goal)``. ``NeighbourWarmStart`` solves
an evenly spaced subset of ``num_seeds`` of them ("seeds") with the wrapped solver's own warm
start, then starts every other problem from the best of ``candidates`` guesses: the local
policies of its nearest seeds in standardized ``(x0, x_goal)`` space, each rolled out in closed
loop ``u_t = clip(U_t + K_t (x_t − X_t))`` from the problem's own ``x0`` on its own dynamics (so
every guess is dynamically feasible), and the wrapped solver's own guess; "best" is the lowest
cost of the problem's objective. The solver then optimizes as usual, so the solutions are of
the same kind (the same local optima where the guesses lie in their basins).
"""

from __future__ import annotations

import numbers
import time

import torch
from tensordict import TensorDict

from .. import keys
from .box_ddp import BoxDDP
from .sharded_solver import ShardedSolver
from .solver_wrapper import SolverWrapper

__all__ = [
    "NeighbourWarmStart",
    "closed_loop_guess",
    "nearest_seeds",
    "seed_indices",
    "standardized_features",
]


def standardized_features(x0: torch.Tensor, x_goal: torch.Tensor | None) -> torch.Tensor:
    """``[x0, x_goal]`` per problem ``[B, d]``, each column standardized over the batch
    (constant columns, e.g. a goal's zero velocities, become zeros).

    Examples:
        >>> f = standardized_features(torch.tensor([[0.0, 1.0], [2.0, 1.0]]), None)
        >>> f.tolist()
        [[-1.0, 0.0], [1.0, 0.0]]
    """
    f = x0 if x_goal is None else torch.cat([x0, x_goal.expand_as(x0)], -1)
    f = f - f.mean(0)
    std = f.std(0, correction=0) if f.shape[0] > 1 else torch.zeros_like(f[0])
    return torch.where(std > 0, f / torch.where(std > 0, std, 1.0), torch.zeros_like(f))


def seed_indices(num_problems: int, num_seeds: int) -> torch.Tensor:
    """``min(num_seeds, num_problems)`` evenly spaced problem indices (the first and last
    included).

    Sampled problems are i.i.d., so an evenly spaced subset is a random sample of their
    distribution: on 25000 uniform points in 21 dimensions its mean distance to the nearest of
    512 seeds is 3.84 (standardized), against 4.18 for farthest-point sampling, whose seeds
    crowd the corners (max 5.41 against 5.09).

    Examples:
        >>> seed_indices(10, 4).tolist()
        [0, 3, 6, 9]
    """
    s = max(1, min(int(num_seeds), int(num_problems)))
    if s == 1:
        return torch.zeros(1, dtype=torch.long)
    return torch.linspace(0, num_problems - 1, s, dtype=torch.float64).round().long()


def nearest_seeds(
    query: torch.Tensor, seeds: torch.Tensor, k: int, *, chunk: int = 4096
) -> torch.Tensor:
    """Indices ``[Q, k']`` (``k' = min(k, S)``) of each query's nearest ``seeds [S, d]``,
    nearest first, by Euclidean distance (``torch.cdist`` on ``chunk`` queries at a time; ties
    go to the lower index).

    Examples:
        >>> nearest_seeds(torch.tensor([[0.1], [2.9]]), torch.tensor([[0.0], [3.0], [1.0]]), 2)
        tensor([[0, 2],
                [1, 2]])
    """
    k = min(int(k), seeds.shape[0])
    out = []
    for i in range(0, query.shape[0], chunk):
        d = torch.cdist(query[i : i + chunk].double(), seeds.double())
        # a stable sort keeps equal distances in index order (deterministic tie-breaking)
        out.append(torch.sort(d, dim=1, stable=True).indices[:, :k])
    if not out:
        return torch.zeros(0, k, dtype=torch.long, device=query.device)
    return torch.cat(out, 0)


def closed_loop_guess(dynamics, x0, states, actions, gains, low, high):
    """Rollout ``(X [B, T+1, nx], U [B, T, nu])`` of the local policies
    ``u_t = clip(U_t + K_t (x_t − X_t))`` (``states [B, T+1, nx]``, ``actions [B, T, nu]``,
    ``gains [B, T, nu, nx]``, bounds ``low``, ``high`` ``[nu]``) on ``dynamics`` from
    ``x0 [B, nx]``; non-finite controls of a diverging rollout become zeros (its states, and so
    its cost, stay non-finite). From a policy's own ``x0`` it returns its states and actions.

    Examples:
        >>> class Int:
        ...     def step(self, x, u):
        ...         return x + u
        >>> X, U = torch.tensor([[[1.0], [0.5], [0.0]]]), torch.tensor([[[-0.5], [-0.5]]])
        >>> K, one = -torch.ones(1, 2, 1, 1), torch.ones(1)
        >>> closed_loop_guess(Int(), torch.tensor([[2.0]]), X, U, K, -one, one)[1].tolist()
        [[[-1.0], [-1.0]]]
    """
    x, xs, us = x0, [x0], []
    for t in range(actions.shape[1]):
        dx = (x - states[:, t]).unsqueeze(-1)
        u = torch.clamp(actions[:, t] + (gains[:, t] @ dx).squeeze(-1), low, high)
        u = torch.where(torch.isfinite(u), u, torch.zeros_like(u))
        x = dynamics.step(x, u)
        us.append(u)
        xs.append(x)
    return torch.stack(xs, 1), torch.stack(us, 1)


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class NeighbourWarmStart(SolverWrapper):
    """A solver whose cold solves start from the solutions of nearest neighbours.

    ``solve(x0, x_goal=...)`` without ``u_init``, ``targets`` or ``x_init`` (the first solve of
    a batch) on more than ``num_seeds`` problems: solve the seeds, warm-start the others as the
    module docstring says, solve them, and return the TensorDict[B] of the wrapped solver in
    the problems' order (``iterations`` are each problem's own). Any other call is the wrapped
    solver's. ``last_sources [B]`` of the last such solve says where each guess came from:
    ``-1`` seed, ``-2`` the wrapped solver's own guess, else the seed's problem index;
    ``last_timings`` its wall times (s) of the seed solve, the guesses and the other solve.

    Args:
        solver: a :class:`BoxDDP` or a :class:`ShardedSolver` of one.
        num_seeds: problems solved first (evenly spaced, :func:`seed_indices`).
        candidates: nearest seeds tried per problem (plus the solver's own guess).
        chunk: problems per candidate rollout (bounds the memory of the rollouts).

    Examples:
        >>> from torchrl_veronica.tasks import make_task
        >>> from torchrl_veronica.teacher import QuadraticCost
        >>> task = make_task("kuka3_reach", horizon=10)
        >>> ddp = BoxDDP(task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), 10)
        >>> nn = NeighbourWarmStart(ddp, num_seeds=2)
        >>> init = task.sample(5, generator=torch.Generator().manual_seed(0))
        >>> out = nn.solve(init["state"], x_goal=task.goal_state(init["goal"]))
        >>> out.batch_size, nn.last_sources.tolist()[0]
        (torch.Size([5]), -1)
    """

    def __init__(self, solver, num_seeds: int, *, candidates: int = 4, chunk: int = 512):
        if isinstance(solver, NeighbourWarmStart):
            raise ValueError("solver is already a NeighbourWarmStart; wrap the solver itself")
        if not isinstance(solver, (BoxDDP, ShardedSolver)):
            raise ValueError(
                f"solver must be a BoxDDP or a ShardedSolver, got {type(solver).__name__}"
            )
        self.solver = solver
        self.num_seeds = _check_int("num_seeds", num_seeds, 1)
        self.candidates = _check_int("candidates", candidates, 1)
        self.chunk = _check_int("chunk", chunk, 1)
        self.last_sources: torch.Tensor | None = None
        self.last_timings: dict[str, float] = {}

    def guesses(self, x0, goal, seed_x0, seed_goal, seed_solution) -> tuple[torch.Tensor, ...]:
        """Best guesses ``U [B, T, nu]`` for the problems ``(x0 [B, nx], goal [B, nx] or None)``
        from the solved seeds (``seed_x0``, ``seed_goal``, their solution TensorDict[S]), and
        their sources ``[B]`` (index into the seeds, or ``-2``: the solver's own guess)."""
        ddp = self.solver.solver if isinstance(self.solver, ShardedSolver) else self.solver
        low, high = ddp.control_low.to(x0), ddp.control_high.to(x0)
        both = None if goal is None else torch.cat([goal, seed_goal])
        feats = standardized_features(torch.cat([x0, seed_x0]), both)
        b = x0.shape[0]
        near = nearest_seeds(feats[:b], feats[b:], self.candidates)
        X, U = seed_solution.get(keys.STATE), seed_solution.get(keys.ACTION)
        gains = seed_solution.get(keys.FEEDBACK_GAIN)
        best_u, best_src = [], []
        for i in range(0, b, self.chunk):
            xq, nb = x0[i : i + self.chunk], near[i : i + self.chunk]
            gq = None if goal is None else goal[i : i + self.chunk]
            n, k = nb.shape
            j = nb.reshape(-1)
            Xc, Uc = closed_loop_guess(
                ddp.dynamics, xq.repeat_interleave(k, 0), X[j], U[j], gains[j], low, high
            )
            gk = None if gq is None else gq.repeat_interleave(k, 0)
            J = ddp.cost.total(Xc, Uc, gk).view(n, k)
            Uc = Uc.view(n, k, *Uc.shape[1:])
            # the solver's own guess (its warm start, else zeros) competes too
            own = ddp.warm_start(xq, gq) if ddp.warm_start is not None else None
            own = torch.zeros_like(Uc[:, 0]) if own is None else own.to(xq).clamp(low, high)
            J = torch.cat([J, ddp.cost.total(ddp.rollout(xq, own), own, gq).unsqueeze(1)], 1)
            Uc = torch.cat([Uc, own.unsqueeze(1)], 1)
            src = torch.cat([nb, torch.full_like(nb[:, :1], -2)], 1)
            J = torch.where(torch.isfinite(J), J, torch.full_like(J, torch.inf))
            pick = J.argmin(1)  # the first of equal costs: the nearest seed
            rows = torch.arange(n, device=x0.device)
            best_u.append(Uc[rows, pick])
            best_src.append(src[rows, pick])
        return torch.cat(best_u), torch.cat(best_src)

    def solve(
        self,
        x0: torch.Tensor,
        u_init: torch.Tensor | None = None,
        targets: TensorDict | None = None,
        x_goal: torch.Tensor | None = None,
        x_init: torch.Tensor | None = None,
    ) -> TensorDict:
        """The wrapped solver's ``solve``, seeded from nearest neighbours when it is a cold
        solve of more than ``num_seeds`` problems (see the class docstring)."""
        extra = {} if x_init is None else {"x_init": x_init}
        x0 = torch.as_tensor(x0)
        cold = u_init is None and targets is None and x_init is None
        if not cold or x0.ndim != 2 or x0.shape[0] <= self.num_seeds:
            self.last_sources = None
            return self.solver.solve(x0, u_init=u_init, targets=targets, x_goal=x_goal, **extra)
        ddp = self.solver.solver if isinstance(self.solver, ShardedSolver) else self.solver
        x0 = x0.to(dtype=ddp.dtype, device=ddp.device)
        n = x0.shape[0]
        goal = x_goal if x_goal is not None else ddp.cost.x_goal
        if goal is not None:
            goal = torch.as_tensor(goal).to(x0)
            if goal.shape not in ((x0.shape[1],), (n, x0.shape[1])):
                raise ValueError(
                    f"x_goal must have shape [{x0.shape[1]}] or [{n}, {x0.shape[1]}], "
                    f"got {tuple(goal.shape)}"
                )
            goal = goal.expand(n, -1)
        seeds = seed_indices(n, self.num_seeds).to(x0.device)
        rest = torch.ones(n, dtype=torch.bool, device=x0.device)
        rest[seeds] = False
        rest = rest.nonzero().squeeze(-1)

        def part(t, idx):
            return None if t is None else t[idx]

        t0 = time.perf_counter()
        seed_sol = self.solver.solve(x0[seeds], x_goal=part(goal, seeds))
        t1 = time.perf_counter()
        u_guess, src = self.guesses(
            x0[rest], part(goal, rest), x0[seeds], part(goal, seeds), seed_sol
        )
        t2 = time.perf_counter()
        rest_sol = self.solver.solve(x0[rest], u_init=u_guess, x_goal=part(goal, rest))
        self.last_timings = {"seeds": t1 - t0, "guesses": t2 - t1, "rest": time.perf_counter() - t2}
        out = torch.cat([seed_sol, rest_sol], 0)
        order = torch.argsort(torch.cat([seeds, rest]))
        src = torch.where(src >= 0, seeds[src.clamp(min=0)], src)  # seed → problem index
        sources = torch.cat([torch.full_like(seeds, -1), src])
        self.last_sources = sources[order]
        return out[order]

    def __repr__(self) -> str:
        return (
            f"NeighbourWarmStart({type(self.solver).__name__}, num_seeds={self.num_seeds}, "
            f"candidates={self.candidates})"
        )
