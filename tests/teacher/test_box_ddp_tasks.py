"""BoxDDP solves the registered tasks: cart-pole swing-up ends upright, kuka3_reach ends at the
goal (end-effector distance from the model's forward kinematics)."""

import pytest
import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def _solve(task, n, seed, **kw):
    init = task.sample(n, generator=torch.Generator().manual_seed(seed))
    ddp = BoxDDP(task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), task.horizon, **kw)
    out = ddp.solve(init["state"], x_goal=task.goal_state(init["goal"]))
    return init, out


@pytest.mark.slow
def test_cartpole_swingup_ends_upright():
    task = make_task("cartpole_swingup")
    init, out = _solve(task, 64, 0, max_iterations=300, tolerance=1e-6)
    final = out["state"][:, -1]
    tip_error = task.task_error(final, init["goal"])  # pole tip to its upright position (m)
    upright = (torch.cos(final[:, 1]) > 0.98) & (tip_error < 0.1)
    assert upright.float().mean() >= 0.95, tip_error
    assert (out["action"].abs() <= task.control_high + 1e-6).all()


@pytest.mark.slow
def test_kuka3_reach_ends_within_1cm():
    task = make_task("kuka3_reach")
    init, out = _solve(task, 8, 0, max_iterations=100, tolerance=1e-6)
    err = task.task_error(out["state"][:, -1], init["goal"])
    assert (err < 0.01).all(), err
    assert (out["action"].abs() <= task.control_high + 1e-6).all()


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
def test_cartpole_heuristic_warm_start():
    """The task's swing-up heuristic stays in the force limits and brings the pole up on the
    model; DDP warm-started from it and the ``"control"`` LM schedule ends upright."""
    task = make_task("cartpole_swingup")
    init = task.sample(16, generator=torch.Generator().manual_seed(1))
    u = task.initial_actions(init["state"])
    assert u.shape == (16, task.horizon, 1)
    assert (u.abs() <= task.control_high + 1e-6).all()
    x = init["state"]
    for t in range(task.horizon):
        x = task.dynamics.step(x, u[:, t])
    assert (torch.cos(x[:, 1]) > 0.9).float().mean() >= 0.9, x
    # two of the starts whose rollout of the heuristic alone ends 13 and 57 cm from upright
    # (DDP: 11 and 60 iterations; the first start takes 119, the 64 of the slow test above more)
    init4 = init[2:4]
    warm = task.initial_actions(init4["state"])
    x = init4["state"]
    for t in range(task.horizon):
        x = task.dynamics.step(x, warm[:, t])
    assert (task.task_error(x, init4["goal"]) > 0.1).all()  # the heuristic alone is not enough
    ddp = BoxDDP(
        task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), task.horizon,
        max_iterations=100, tolerance=1e-5, mu_init=1e-2, regularization="control",
        warm_start=task.initial_actions,
    )  # fmt: skip
    out = ddp.solve(init4["state"], x_goal=task.goal_state(init4["goal"]))
    final = out["state"][:, -1]
    assert (torch.cos(final[:, 1]) > 0.98).all()
    assert (task.task_error(final, init4["goal"]) < 0.1).all()
    with pytest.raises(ValueError, match="state"):
        task.initial_actions(torch.zeros(4))


def test_cartpole_wrapped_angle_cost_lets_each_start_swing_up_either_way_round():
    """``wrap_angle=True``: the cost is symmetric under the mirror ``(x, θ, ẋ, θ̇, u) ->
    (-x, 2π - θ, -ẋ, -θ̇, -u)`` as the dynamics are, so the DDP's solves from mirrored starts
    are mirror images of equal cost (with the raw cost they are not); the start left of hanging
    ends upright at θ = 2π, which the raw cost would charge 1000·4π² at T."""
    import math

    from torchrl_veronica.teacher import make_solver

    task = make_task("cartpole_swingup", wrap_angle=True)
    raw = make_task("cartpole_swingup")
    s = torch.tensor([[0.2, math.pi - 0.4, 0.1, -0.3]], dtype=torch.float64)
    mirror = torch.tensor([-1.0, -1.0, -1.0, -1.0], dtype=torch.float64)
    x0 = torch.cat([s, s * mirror + torch.tensor([0.0, 2 * math.pi, 0.0, 0.0])])
    goal = torch.zeros(2, 0, dtype=torch.float64)

    class Settings:  # the cart-pole recipe's teacher, without the neighbour warm start
        max_iterations, tolerance, mu_init = 100, 1e-8, 1e-2
        regularization, box_gains, warm_start = "control", "always", True

    out = make_solver(task, Settings()).solve(x0, x_goal=task.goal_state(goal))
    assert out["converged"].all()
    X, U = out["state"], out["action"]
    torch.testing.assert_close(out["cost"][1], out["cost"][0], rtol=1e-6, atol=0.0)
    torch.testing.assert_close(U[1], -U[0], rtol=0.0, atol=1e-4)
    torch.testing.assert_close(X[1, :, 1], 2 * math.pi - X[0, :, 1], rtol=0.0, atol=1e-5)
    assert abs(float(X[0, -1, 1]) - 2 * math.pi) < 0.1 and abs(float(X[1, -1, 1])) < 0.1
    # the evaluation's cost (Task.stage_cost / terminal_cost) is the solver's task cost
    stage = task.stage_cost(X[:, :-1], U, goal[:, None].expand(2, task.horizon, 0))
    total = stage.sum(-1) + task.terminal_cost(X[:, -1], goal)
    torch.testing.assert_close(total, out["task_cost"], rtol=1e-10, atol=0.0)
    assert float(raw.terminal_cost(X[:1, -1], goal[:1])) > 1000 * (2 * math.pi - 0.1) ** 2
    with pytest.raises(ValueError, match="wrap_angle must be true or false, got 'yes'"):
        make_task("cartpole_swingup", wrap_angle="yes")
