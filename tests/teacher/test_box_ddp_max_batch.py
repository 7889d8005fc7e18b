"""``BoxDDP(max_batch=)``: continuous batching. At most ``max_batch`` problems iterate at once,
a finished problem's place goes to the next waiting one, and every problem's solution is the
one it gets solved alone (the problems are independent); chunks of ``max_batch`` pay one
straggler tail each, the continuous batch one for the whole set."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from test_box_ddp import Pendulum

from torchrl_veronica.systems import Dynamics
from torchrl_veronica.teacher import BoxDDP, QuadraticCost

N, T = 9, 30
KEYS = ("state", "action", "feedback_gain", "cost", "task_cost", "iterations", "converged")


def _problems():
    g = torch.Generator().manual_seed(5)
    x0 = (torch.rand(N, 2, generator=g, dtype=torch.float64) - 0.5) * 2
    goal = torch.tensor([np.pi / 2, 0.0], dtype=torch.float64).expand(N, 2).clone()
    goal[::3, 0] = -np.pi / 2
    u_init = 0.3 * torch.randn(N, T, 1, generator=g, dtype=torch.float64)
    return x0, goal, u_init


def _solver(dyn, **kw):
    cost = QuadraticCost(torch.diag(torch.tensor([1.0, 0.1])) * 0.01, [0.01], [100.0, 10.0])
    return BoxDDP(dyn, cost, T, max_iterations=30, tolerance=1e-8, **kw)


def _counting(dyn):
    sizes = []
    dyn.linearize = lambda x, u: (sizes.append(x.shape[0]), Dynamics.linearize(dyn, x, u))[1]
    return sizes


@pytest.mark.parametrize("max_batch", [1, 4])
def test_each_problem_is_solved_as_alone_with_at_most_max_batch_iterating(max_batch):
    dyn = Pendulum()
    x0, goal, u_init = _problems()
    sizes = _counting(dyn)
    streamed = _solver(dyn, max_batch=max_batch).solve(x0, u_init=u_init, x_goal=goal)
    its = streamed["iterations"]
    assert (
        its.unique().numel() > 2 and int(its.max()) > 5 and bool(streamed["converged"].all())
    )  # problems stop at different times
    assert max(sizes) == max_batch  # never more than max_batch problems at once ...
    assert sum(sizes) == int(its.sum())  # ... and the work is the sum of their iterations
    # every iteration but the tail's is full: finished problems hand their place on
    assert all(s == max_batch for s in sizes[: (int(its.sum()) - int(its.max())) // max_batch])
    del dyn.linearize
    plain = _solver(dyn)
    for i in range(N):
        alone = plain.solve(x0[i : i + 1], u_init=u_init[i : i + 1], x_goal=goal[i : i + 1])
        for key in KEYS:
            torch.testing.assert_close(alone[key][0], streamed[key][i], atol=1e-9, rtol=0)


def test_continuous_batch_has_one_tail_chunks_have_one_each():
    """Batched calls (linearizations) of the continuous batch of 3 against 3 chunks of 3: the
    same sum of problem-iterations, fewer calls (one straggler tail instead of three)."""
    dyn = Pendulum()
    x0, goal, u_init = _problems()
    sizes = _counting(dyn)
    streamed = _solver(dyn, max_batch=3).solve(x0, u_init=u_init, x_goal=goal)
    calls_streamed = len(sizes)
    sizes.clear()
    plain = _solver(dyn)
    chunks = [plain.solve(x0[i : i + 3], u_init=u_init[i : i + 3], x_goal=goal[i : i + 3])
              for i in range(0, N, 3)]  # fmt: skip
    assert sum(sizes) == int(streamed["iterations"].sum())
    assert calls_streamed < len(sizes)
    assert len(sizes) == sum(int(c["iterations"].max()) for c in chunks)


def test_max_batch_with_admm_targets_and_multiple_shooting():
    """The ADMM residual terms and FDDP's infeasible start (per-problem references, gaps)
    follow each problem to its place in the batch."""
    dyn = Pendulum()
    x0, goal, u_init = _problems()
    g = torch.Generator().manual_seed(7)
    x_ref = 0.1 * torch.randn(N, T + 1, 2, generator=g, dtype=torch.float64)
    targets = TensorDict(
        {
            "state_pl": x_ref,
            "action_pl": 0.1 * torch.randn(N, T, 1, generator=g, dtype=torch.float64),
            "dual_state": torch.zeros(N, T + 1, 2, dtype=torch.float64),
            "dual_action": torch.zeros(N, T, 1, dtype=torch.float64),
        },
        [N],
    )
    kw = dict(rho_x=1.0, rho_u=0.5, multiple_shooting=True)
    streamed = _solver(dyn, max_batch=2, **kw).solve(
        x0, u_init=u_init, targets=targets, x_goal=goal, x_init=x_ref
    )
    plain = _solver(dyn, **kw).solve(x0, u_init=u_init, targets=targets, x_goal=goal, x_init=x_ref)
    for key in (*KEYS, "gap"):
        torch.testing.assert_close(plain[key], streamed[key], atol=1e-9, rtol=0)


@pytest.mark.parametrize("bad", [0, -2, 2.5, True, "4"])
def test_bad_max_batch_is_refused(bad):
    with pytest.raises(ValueError, match=f"max_batch must be an int >= 1 or None, got {bad!r}"):
        _solver(Pendulum(), max_batch=bad)
