"""ShardedSolver: Ray workers solving contiguous shares give the in-process box-DDP solution
(warm starts, ADMM targets and per-problem goals split with the problems), inside ADMMTeacher
and from the solver factory too; bad arguments and worker errors are reported."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica import keys
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import (
    ADMMTeacher,
    BoxDDP,
    QuadraticCost,
    ShardedSolver,
    make_solver,
)
from torchrl_veronica.teacher.sharded_solver import contiguous_shares

N = 7  # 3 workers: shares of 3, 2, 2 problems


def _settings(**kw):
    base = dict(
        max_iterations=30, tolerance=1e-6, mu_init=1e-9, regularization="both",
        box_gains="after_full_step", warm_start=True,
    )  # fmt: skip
    return SimpleNamespace(**{**base, **kw})


@pytest.fixture(scope="module")
def kuka3():
    task = make_task("kuka3_reach", horizon=25)
    task.dynamics.double()
    initial = task.sample(N, generator=torch.Generator().manual_seed(3))
    return task, initial.apply(lambda t: t.double())


#: What the README claims of a sharded float64 solve against the in-process one (the batched
#: kernels round differently for other batch sizes): states and controls within 1e-10 (relative,
#: absolute below 1; controls reach 300 N m), costs within 1e-13 relative; the gains (entries up
#: to 3e3) as the states. Measured here: 3.2e-11 relative at most, costs 9e-16.
CLAIMED = {
    "cost": dict(rtol=1e-13, atol=0),
    "task_cost": dict(rtol=1e-13, atol=0),
}


def _assert_same(out: TensorDict, ref: TensorDict) -> None:
    """Equal up to the README's round-off (``CLAIMED``), and the same iteration counts and
    convergence flags exactly."""
    assert set(out.keys()) == set(ref.keys()) and out.batch_size == ref.batch_size
    for key in ref.keys():
        a, b = out.get(key), ref.get(key)
        assert a.dtype == b.dtype and a.shape == b.shape, key
        if a.is_floating_point():
            assert a.dtype == torch.float64, key
            tol = CLAIMED.get(key, dict(rtol=1e-10, atol=1e-10))
            torch.testing.assert_close(a, b, **tol, msg=key)
        else:
            assert torch.equal(a, b), key


def _assert_equal_to_shares(out: TensorDict, solve, n: int, num_workers: int) -> None:
    """Bit for bit the in-process solves of the same contiguous shares (the same batch sizes
    as the workers': nothing is left to round differently)."""
    parts = [solve(share) for share in contiguous_shares(n, num_workers)]
    ref = torch.cat(parts)
    assert set(out.keys()) == set(ref.keys()) and len(parts) == min(n, num_workers)
    for key in ref.keys():
        assert torch.equal(out.get(key), ref.get(key)), key


def test_contiguous_shares_cover_the_batch_in_order():
    assert contiguous_shares(7, 3) == [slice(0, 3), slice(3, 5), slice(5, 7)]
    assert contiguous_shares(2, 5) == [slice(0, 1), slice(1, 2)]
    assert contiguous_shares(4, 1) == [slice(0, 4)]


@pytest.mark.slow  # starts Ray workers (14 s): CI (VERONICA_SLOW=1)
def test_sharded_solve_equals_in_process_solve(kuka3, ray_session):
    task, initial = kuka3
    ddp = make_solver(task, _settings())
    x0, goal = initial["state"], task.goal_state(initial["goal"])
    ref = ddp.solve(x0, x_goal=goal)
    assert int(ref["iterations"].max()) > 1  # a real optimization, not the warm start
    out = ShardedSolver(ddp, num_workers=3).solve(x0, x_goal=goal)
    _assert_same(out, ref)
    _assert_equal_to_shares(out, lambda s: ddp.solve(x0[s], x_goal=goal[s]), N, 3)


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
def test_warm_starts_and_admm_targets_travel_with_their_problems(kuka3, ray_session):
    task, initial = kuka3
    ddp = make_solver(task, _settings(warm_start=False))
    ddp.rho_x, ddp.rho_u = 1.0, 1.0
    x0, goal = initial["state"], task.goal_state(initial["goal"])
    first = ddp.solve(x0, x_goal=goal)
    g = torch.Generator().manual_seed(0)
    X, U = first["state"], first["action"]
    targets = TensorDict(
        {
            keys.STATE_PL: X + 0.01 * torch.randn(X.shape, generator=g, dtype=X.dtype),
            keys.ACTION_PL: U + 0.1 * torch.randn(U.shape, generator=g, dtype=U.dtype),
            keys.DUAL_STATE: 0.01 * torch.randn(X.shape, generator=g, dtype=X.dtype),
            keys.DUAL_ACTION: 0.01 * torch.randn(U.shape, generator=g, dtype=U.dtype),
        },
        batch_size=[N],
    )
    u_init = U + 0.5 * torch.randn(U.shape, generator=g, dtype=U.dtype)
    ref = ddp.solve(x0, u_init=u_init, targets=targets, x_goal=goal)
    out = ShardedSolver(ddp, num_workers=3).solve(x0, u_init=u_init, targets=targets, x_goal=goal)
    _assert_same(out, ref)
    _assert_equal_to_shares(
        out, lambda s: ddp.solve(x0[s], u_init=u_init[s], targets=targets[s], x_goal=goal[s]), N, 3
    )
    # the residual terms were really there: the objective differs from the task cost
    assert bool((ref["cost"] > ref["task_cost"]).all())


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
def test_per_problem_cost_goal_and_shared_goal(kuka3, ray_session):
    task, initial = kuka3
    goals = task.goal_state(initial["goal"])
    per_problem = BoxDDP(
        task.dynamics, QuadraticCost(task.Q, task.R, task.Qf, x_goal=goals), task.horizon,
        max_iterations=30,
    )  # fmt: skip
    x0 = initial["state"]
    _assert_same(ShardedSolver(per_problem, 3).solve(x0), per_problem.solve(x0))
    shared = make_solver(task, _settings())
    _assert_same(
        ShardedSolver(shared, 2).solve(x0, x_goal=goals[0]), shared.solve(x0, x_goal=goals[0])
    )


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
def test_admm_teacher_with_a_sharded_solver(kuka3, ray_session):
    task, initial = kuka3
    plain = ADMMTeacher(task, make_solver(task, _settings()), rho_x=2.0, rho_u=1.0)
    sharded_solver = make_solver(task, _settings(backend="ray", num_workers=2, ray_address=None))
    assert isinstance(sharded_solver, ShardedSolver) and sharded_solver.num_workers == 2
    sharded = ADMMTeacher(task, sharded_solver, rho_x=2.0, rho_u=1.0)
    assert sharded_solver.solver.rho_x == 2.0  # ADMMTeacher's ρ reached the wrapped solver
    for teacher in (plain, sharded):
        teacher.reset(initial)
        teacher.primal_to_update()
        # a second TO update with the ADMM targets and warm starts of the first
        teacher.variables.set(keys.DUAL_STATE, teacher.variables.get(keys.DUAL_STATE) + 0.01)
        teacher.primal_to_update()
    _assert_same(sharded.solution, plain.solution)


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
def test_bad_arguments_and_worker_errors(kuka3, ray_session):
    task, initial = kuka3
    ddp = make_solver(task, _settings())
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match=rf"num_workers must be an integer >= 1, got {bad}"):
            ShardedSolver(ddp, num_workers=bad)
    with pytest.raises(ValueError, match="must have a solve"):
        ShardedSolver(object(), 2)
    with pytest.raises(ValueError, match="already a ShardedSolver"):
        ShardedSolver(ShardedSolver(ddp, 2), 2)
    sharded = ShardedSolver(ddp, num_workers=2)
    x0 = initial["state"]
    with pytest.raises(ValueError, match="u_init has 3 problems, x0 has 7"):
        sharded.solve(x0, u_init=torch.zeros(3, task.horizon, task.control_dim))
    # a shape only the wrapped solver checks: raised in the workers (shares of 4 and 3
    # problems, whichever fails first), re-raised here as the ValueError it is
    with pytest.raises(ValueError, match=r"u_init must have shape \([34], 25, 3\)"):
        sharded.solve(x0, u_init=torch.zeros(N, task.horizon + 1, task.control_dim))


@pytest.mark.slow  # starts Ray workers: CI (VERONICA_SLOW=1)
def test_fddp_initial_states_travel_with_their_problems(kuka3, ray_session):
    """BoxDDP(multiple_shooting=True): x_init (ADMM's X^PL) is split with the problems, and the
    sharded solver says it is multiple shooting (so ADMMTeacher passes X^PL)."""
    task, initial = kuka3
    ddp = make_solver(task, _settings(warm_start=False, multiple_shooting=True))
    x0, goal = initial["state"], task.goal_state(initial["goal"])
    first = ddp.solve(x0, x_goal=goal)
    g = torch.Generator().manual_seed(1)
    X = first["state"]
    x_init = X + 0.02 * torch.randn(X.shape, generator=g, dtype=X.dtype)  # gapped
    ref = ddp.solve(x0, u_init=first["action"], x_goal=goal, x_init=x_init)
    assert int(ref["iterations"].max()) > 1
    sharded = ShardedSolver(ddp, num_workers=3)
    assert sharded.multiple_shooting
    out = sharded.solve(x0, u_init=first["action"], x_goal=goal, x_init=x_init)
    _assert_same(out, ref)
    U = first["action"]
    _assert_equal_to_shares(
        out, lambda s: ddp.solve(x0[s], u_init=U[s], x_goal=goal[s], x_init=x_init[s]), N, 3
    )


def test_one_share_passes_x_init_through_without_ray(kuka3):
    task, initial = kuka3
    ddp = make_solver(task, _settings(warm_start=False, multiple_shooting=True))
    x0, goal = initial["state"][:2], task.goal_state(initial["goal"][:2])
    first = ddp.solve(x0, x_goal=goal)
    x_init = first["state"] + 0.02
    ref = ddp.solve(x0, u_init=first["action"], x_goal=goal, x_init=x_init)
    out = ShardedSolver(ddp, num_workers=1).solve(
        x0, u_init=first["action"], x_goal=goal, x_init=x_init
    )
    _assert_same(out, ref)
    assert not ShardedSolver(make_solver(task, _settings()), num_workers=1).multiple_shooting
