"""``ShardedSolver``: a trajectory-optimization solver's batch split over Ray workers.

When the N problems of the primal TO update (paper eq. admm_to, Algorithm 1) or of the TO
baseline outgrow one machine, each of ``num_workers`` Ray tasks solves a contiguous share of
the batch with a copy of the wrapped solver (problems are independent: box-DDP regularizes,
line-searches and stops per problem), and the shares are concatenated back in order. Everything
per problem travels with its share: the initial states, warm starts ``u_init``, ADMM targets
(``state_pl``, ``action_pl``, duals), goals ``x_goal`` and a per-problem ``cost.x_goal``.

Ray is an optional dependency (``pip install "torchrl_veronica[ray]"``); it is imported and,
unless a Ray session is already running in this process, started (``ray.init(address)``) on the
first solve.
"""

from __future__ import annotations

import functools
import numbers

import torch
from tensordict import TensorDict

from .solver_wrapper import SolverWrapper

__all__ = ["ShardedSolver", "contiguous_shares", "init_ray", "ray_map"]


def _import_ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise ImportError(
            "sharding over Ray workers needs the ray package: pip install 'torchrl_veronica[ray]'"
        ) from None
    return ray


def init_ray(address: str | None = None):
    """The ``ray`` module with a session up: an already running one is kept as it is (whatever
    its address); otherwise ``ray.init(address=address)`` (``None``: a new local Ray on this
    machine; ``"auto"`` or ``"ray://host:10001"``: an existing cluster)."""
    ray = _import_ray()
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    return ray


def contiguous_shares(n: int, num_workers: int) -> list[slice]:
    """``min(n, num_workers)`` contiguous slices covering ``range(n)``, sizes differing by at
    most one (the first ``n % k`` one longer).

    Examples:
        >>> contiguous_shares(7, 3)
        [slice(0, 3, None), slice(3, 5, None), slice(5, 7, None)]
    """
    k = max(1, min(int(n), int(num_workers)))
    base, extra = divmod(int(n), k)
    out, start = [], 0
    for i in range(k):
        stop = start + base + (1 if i < extra else 0)
        out.append(slice(start, stop))
        start = stop
    return out


def _threads_then(fn, threads: int, *args):
    """Run ``fn(*args)`` in a Ray worker with ``threads`` torch threads (its CPU share)."""
    torch.set_num_threads(max(1, int(threads)))
    return fn(*args)


@functools.cache
def _remote(num_cpus: int):
    return _import_ray().remote(num_cpus=num_cpus)(_threads_then)


def ray_map(fn, shares: list[tuple], *, num_cpus: int = 1, address: str | None = None) -> list:
    """``[fn(*args) for args in shares]``, each call a Ray task on ``num_cpus`` CPUs (with as many
    torch threads), run in parallel; results in the order of ``shares``. ``ray.ObjectRef``
    entries of ``args`` arrive as their values. An exception raised by ``fn`` in a worker is
    raised here as the same exception type."""
    init_ray(address)
    remote = _remote(num_cpus)
    futures = [remote.remote(fn, num_cpus, *args) for args in shares]
    try:
        return _import_ray().get(futures)
    except _import_ray().exceptions.RayTaskError as err:
        raise err.as_instanceof_cause() from None


def _solve_share(solver, x0, u_init, targets, x_goal, x_init=None):
    extra = {} if x_init is None else {"x_init": x_init}  # FDDP's initial states, when given
    return solver.solve(x0, u_init=u_init, targets=targets, x_goal=x_goal, **extra)


class ShardedSolver(SolverWrapper):
    """Solve a batch with ``num_workers`` Ray workers, each a contiguous share (same results).

    ``solve`` takes what the wrapped solver's ``solve`` takes and returns the same
    TensorDict[B] (the shares' outputs concatenated in order), so a ``ShardedSolver`` stands in
    for a :class:`~torchrl_veronica.teacher.BoxDDP` anywhere (``ADMMTeacher``, the TO baseline,
    DAgger). ``horizon``, ``dtype``, ``device``, ``dynamics``, ``cost`` are the wrapped solver's;
    ``rho_x``/``rho_u`` read and write the wrapped solver's, and every solve ships the wrapped
    solver as it is then (one object-store copy shared by the workers).

    Args:
        solver: the solver to shard (a CPU ``BoxDDP``, or any object with the same ``solve``).
        num_workers: number of Ray tasks per solve (at most one per problem).
        address: Ray address used when no Ray session is running in this process (``None``: a
            new local Ray; ``"auto"``: the cluster this machine belongs to; ``"ray://host:10001"``:
            a remote cluster, whose nodes need ``torchrl_veronica`` and its dependencies).
        num_cpus_per_worker: CPUs Ray reserves for each task (its torch thread count).

    Examples:
        >>> import ray  # doctest: +SKIP
        >>> ray.init(num_cpus=2)  # doctest: +SKIP
        >>> sharded = ShardedSolver(ddp, num_workers=2)  # doctest: +SKIP
        >>> sol = sharded.solve(x0, x_goal=goals)  # same TensorDict as ddp.solve  # doctest: +SKIP
    """

    def __init__(
        self,
        solver,
        num_workers: int,
        address: str | None = None,
        *,
        num_cpus_per_worker: int = 1,
    ) -> None:
        if isinstance(solver, ShardedSolver):
            raise ValueError("solver is already a ShardedSolver; wrap the solver itself")
        if not callable(getattr(solver, "solve", None)):
            raise ValueError(f"solver must have a solve(...) method, got {type(solver).__name__}")
        for name, value in (
            ("num_workers", num_workers),
            ("num_cpus_per_worker", num_cpus_per_worker),
        ):
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(f"address must be None or a Ray address string, got {address!r}")
        device = getattr(solver, "device", torch.device("cpu"))
        if torch.device(device).type != "cpu":
            raise ValueError(
                f"ShardedSolver runs the shares on CPU Ray workers; the solver is on {device}"
            )
        self.solver = solver
        self.num_workers = int(num_workers)
        self.address = address
        self.num_cpus_per_worker = int(num_cpus_per_worker)

    def solve(
        self,
        x0: torch.Tensor,
        u_init: torch.Tensor | None = None,
        targets: TensorDict | None = None,
        x_goal: torch.Tensor | None = None,
        x_init: torch.Tensor | None = None,
    ) -> TensorDict:
        """The wrapped solver's ``solve`` on ``x0 [B, nx]``, in contiguous shares.

        ``u_init [B, T, nu]``, ``x_init [B, T+1, nx]`` (FDDP's initial states), ``targets``
        TensorDict[B] and a per-problem ``x_goal [B, nx]`` (or, when ``x_goal`` is not given,
        a per-problem ``cost.x_goal [B, nx]``) are split with the
        problems; a shared goal ``[nx]`` goes to every share. Shapes are checked by the wrapped
        solver, and its errors are raised here.
        """
        x0 = torch.as_tensor(x0)
        if x0.ndim != 2:
            raise ValueError(f"x0 must have shape [B, nx], got {tuple(x0.shape)}")
        n = x0.shape[0]
        if x_goal is None:
            goal = getattr(getattr(self.solver, "cost", None), "x_goal", None)
            if goal is not None and goal.ndim == 2:
                x_goal = goal  # per problem: split it (given explicitly, it overrides the cost's)
        if x_goal is not None:
            x_goal = torch.as_tensor(x_goal)
        per_problem = {
            "u_init": u_init,
            "x_init": x_init,
            "targets": targets,
            "x_goal": x_goal if x_goal is not None and x_goal.ndim == 2 else None,
        }
        for name, value in per_problem.items():
            if value is not None and value.shape[0] != n:
                raise ValueError(
                    f"{name} has {value.shape[0]} problems, x0 has {n} (shape {tuple(value.shape)})"
                )
        shares = contiguous_shares(n, self.num_workers)
        if n == 0 or len(shares) == 1:
            return _solve_share(self.solver, x0, u_init, targets, x_goal, x_init)

        def part(value, rows):
            return None if value is None else value[rows]

        goal_rows = per_problem["x_goal"] is not None
        solver_ref = init_ray(self.address).put(self.solver)  # one copy for every share
        args = [
            (
                solver_ref,
                x0[rows],
                part(u_init, rows),
                part(targets, rows),
                x_goal[rows] if goal_rows else x_goal,
                part(x_init, rows),
            )
            for rows in shares
        ]
        outs = ray_map(_solve_share, args, num_cpus=self.num_cpus_per_worker, address=self.address)
        return torch.cat(outs, 0)

    def __repr__(self) -> str:
        return (
            f"ShardedSolver({type(self.solver).__name__}, num_workers={self.num_workers}, "
            f"address={self.address!r})"
        )
