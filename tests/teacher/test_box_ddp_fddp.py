"""BoxDDP(multiple_shooting=True), FDDP from an infeasible state trajectory: against closed-form
LQR on a linear system and against Crocoddyl's SolverBoxFDDP on kuka7 from the same guess."""

import numpy as np
import pytest
import torch
from teacher_linear_system import double_integrator
from test_box_ddp import _riccati_rollout

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost


def test_infeasible_start_on_a_linear_system_reaches_lqr():
    """On an LQ problem the first full FDDP step closes every gap and is the optimum."""
    T = 20
    dyn = double_integrator()
    Q, R, Qf = np.diag([1.0, 2.0, 0.1, 0.2]), np.diag([0.05, 0.02]), np.diag([10.0, 5, 1, 1])
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(3, 4, generator=g, dtype=torch.float64)
    x_init = torch.randn(3, T + 1, 4, generator=g, dtype=torch.float64)  # far from feasible
    u_init = torch.randn(3, T, 2, generator=g, dtype=torch.float64)
    ddp = BoxDDP(dyn, cost, T, multiple_shooting=True, mu_init=0.0)
    out = ddp.solve(x0, u_init=u_init, x_init=x_init)
    assert out["converged"].all() and (out["gap"] == 0).all()
    A, Bm = dyn.A.numpy(), dyn.B.numpy()
    for i in range(3):
        xs, us, _ = _riccati_rollout(A, Bm, Q, R, Qf, x0[i].numpy(), T)
        np.testing.assert_allclose(out["action"][i].numpy(), us, atol=1e-8)
        np.testing.assert_allclose(out["state"][i].numpy(), xs, atol=1e-8)
    # Without x_init it is a rollout start (zero gaps): same optimum.
    out2 = ddp.solve(x0, u_init=u_init)
    torch.testing.assert_close(out2["action"], out["action"], atol=1e-9, rtol=0)


def test_x_init_errors():
    dyn = double_integrator()
    cost = QuadraticCost(torch.eye(4), 0.1 * torch.eye(2), torch.eye(4))
    x0 = torch.zeros(2, 4, dtype=torch.float64)
    with pytest.raises(ValueError, match="multiple_shooting=True"):
        BoxDDP(dyn, cost, 5).solve(x0, x_init=torch.zeros(2, 6, 4))
    with pytest.raises(ValueError, match=r"x_init must have shape \(2, 6, 4\)"):
        BoxDDP(dyn, cost, 5, multiple_shooting=True).solve(x0, x_init=torch.zeros(2, 5, 4))
    with pytest.raises(ValueError, match="multiple_shooting must be a bool"):
        BoxDDP(dyn, cost, 5, multiple_shooting="yes")


@pytest.mark.crocoddyl
def test_kuka7_infeasible_guess_matches_crocoddyl_box_fddp():
    """Same infeasible guess for both: a straight line in state space from a shifted x0 to the
    goal, with gravity torques along it (the kind of guess a policy's X^PL is)."""
    crocoddyl = pytest.importorskip("crocoddyl")
    from test_box_ddp_crocoddyl import crocoddyl_problem

    T, n = 20, 2
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=T)
    dyn = task.dynamics.double()
    init = task.sample(n, generator=torch.Generator().manual_seed(1))
    x0, x_goal = init["state"].double(), task.goal_state(init["goal"].double())
    s = torch.linspace(0, 1, T + 1, dtype=torch.float64).view(1, -1, 1)
    x_init = (1 - s) * x0.unsqueeze(1) + s * x_goal.unsqueeze(1)
    x_init[:, 0] += 0.05
    u_init = dyn.model.gravity_torques(x_init[:, :-1, :7].reshape(-1, 7)).reshape(n, T, 7)
    u_init = u_init.clamp(-300.0, 300.0)
    cost = QuadraticCost(task.Q.double(), task.R.double(), task.Qf.double())
    # Crocoddyl's acceptance threshold (th_acceptstep 0.1) and its 10 step sizes.
    opts = dict(tolerance=1e-12, armijo=0.1, line_search=[0.5**i for i in range(10)])
    problems = [crocoddyl_problem(task, x0[i].numpy(), x_goal[i].numpy()) for i in range(n)]

    def crocoddyl_fddp(i, max_iterations):
        problems[i].nthreads = 1
        solver = crocoddyl.SolverBoxFDDP(problems[i])
        solver.th_stop = 1e-12
        xs, us = list(x_init[i].numpy()), list(u_init[i].numpy())
        return solver, solver.solve(xs, us, max_iterations, False)

    # Iterate by iterate: after 1 and 3 iterations the costs agree (the gap terms of the
    # backward pass, the gap-shifted line search and its acceptance rule are Crocoddyl's);
    # after one they differ from a single-shooting start from the same controls.
    for iters in (1, 3):
        ddp = BoxDDP(dyn, cost, T, max_iterations=iters, multiple_shooting=True, **opts)
        out = ddp.solve(x0, u_init=u_init, x_goal=x_goal, x_init=x_init)
        single = BoxDDP(dyn, cost, T, max_iterations=iters, **opts)
        rollout_start = single.solve(x0, u_init=u_init, x_goal=x_goal)
        for i in range(n):
            solver, _ = crocoddyl_fddp(i, iters)
            np.testing.assert_allclose(float(out["cost"][i]), solver.cost, rtol=1e-6)
            if iters == 1:
                assert abs(float(rollout_start["cost"][i]) / solver.cost - 1) > 1e-3
    # To convergence: same final cost (1e-6 relative), gaps closed, same trajectory.
    ddp = BoxDDP(dyn, cost, T, max_iterations=200, multiple_shooting=True, **opts)
    out = ddp.solve(x0, u_init=u_init, x_goal=x_goal, x_init=x_init)
    assert out["converged"].all() and (out["gap"] == 0).all()
    for i in range(n):
        solver, converged = crocoddyl_fddp(i, 200)
        assert converged
        np.testing.assert_allclose(float(out["cost"][i]), solver.cost, rtol=1e-6)
        np.testing.assert_allclose(out["state"][i].numpy(), np.array(solver.xs), atol=1e-4)
