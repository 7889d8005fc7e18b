"""BoxDDP(backward_dtype=torch.float32): the linearization and backward pass in float32 on
float64 dynamics reach the float64 solver's final costs (1e-6 relative) on kuka7_reach."""

import pytest
import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def test_float32_backward_pass_reaches_float64_costs_on_kuka7():
    T, n = 20, 3
    task = make_task("kuka7_reach", horizon=T)
    dyn = task.dynamics.double()
    init = task.sample(n, generator=torch.Generator().manual_seed(2))
    x0, x_goal = init["state"].double(), task.goal_state(init["goal"].double())
    u_init = task.initial_actions(x0, x_goal).double()
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    ref = BoxDDP(dyn, cost, T).solve(x0, u_init=u_init, x_goal=x_goal)
    mixed = BoxDDP(dyn, cost, T, backward_dtype=torch.float32)
    assert mixed._linearization_dynamics().control_low.dtype == torch.float32
    out = mixed.solve(x0, u_init=u_init, x_goal=x_goal)
    assert ref["converged"].all() and out["converged"].all()
    assert out["state"].dtype == out["feedback_gain"].dtype == torch.float64
    torch.testing.assert_close(out["cost"], ref["cost"], rtol=1e-6, atol=0)
    # the returned trajectory is the float64 rollout of the returned controls (to round-off)
    torch.testing.assert_close(out["state"], mixed.rollout(x0, out["action"]), rtol=0, atol=1e-12)
    assert dyn.control_low.dtype == torch.float64  # the dynamics itself is left as it was


def test_backward_dtype_is_validated():
    task = make_task("kuka3_reach", horizon=5)
    cost = QuadraticCost(task.Q, task.R, task.Qf)
    with pytest.raises(ValueError, match=r"backward_dtype must be a floating torch\.dtype"):
        BoxDDP(task.dynamics, cost, 5, backward_dtype=torch.int32)

    class Plain:
        state_dim, control_dim = 6, 3
        control_low, control_high = -torch.ones(3), torch.ones(3)

        def step(self, x, u):
            return x + torch.cat([u, u], -1)

    with pytest.raises(ValueError, match=r"needs a dynamics with \.to\(dtype\).*Plain"):
        BoxDDP(Plain(), cost, 5, backward_dtype=torch.float32)
