"""BoxDDP on kuka7_reach against Crocoddyl's SolverBoxFDDP on the identical problem (same URDF
through Pinocchio, same quadratic cost, T, dt, semi-implicit Euler, torque limits)."""

import numpy as np
import pytest
import torch

from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost

crocoddyl = pytest.importorskip("crocoddyl")
pinocchio = pytest.importorskip("pinocchio")

pytestmark = pytest.mark.crocoddyl


def crocoddyl_problem(task, x0, x_goal):
    """Crocoddyl twin of ``task`` (damping must be zero: Crocoddyl's free dynamics has none).

    Crocoddyl's Euler model scales running costs by ``dt`` and its weighted-quadratic activation
    is ``½ rᵀWr``, so the weights are ``2·diag(Q)/dt``, ``2·diag(R)/dt`` and ``2·diag(Qf)``.
    """
    model = pinocchio.buildModelFromUrdf(task.dynamics.urdf_path)
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    dt, nu = task.dt, state.nv
    diag = [np.diag(m.double().numpy()) for m in (task.Q, task.R, task.Qf)]

    def costs(q_w, r_w, scale):
        c = crocoddyl.CostModelSum(state, nu)
        act = crocoddyl.ActivationModelWeightedQuad(2 * q_w / scale)
        c.addCost(
            "x",
            crocoddyl.CostModelResidual(
                state, act, crocoddyl.ResidualModelState(state, x_goal, nu)
            ),
            1.0,
        )
        if r_w is not None:
            act = crocoddyl.ActivationModelWeightedQuad(2 * r_w / scale)
            res = crocoddyl.ResidualModelControl(state, nu)
            c.addCost("u", crocoddyl.CostModelResidual(state, act, res), 1.0)
        return c

    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(
        state, actuation, costs(diag[0], diag[1], dt)
    )
    running = crocoddyl.IntegratedActionModelEuler(dam, dt)
    running.u_lb = task.control_low.double().numpy()
    running.u_ub = task.control_high.double().numpy()
    dam_t = crocoddyl.DifferentialActionModelFreeFwdDynamics(
        state, actuation, costs(diag[2], None, 1.0)
    )
    terminal = crocoddyl.IntegratedActionModelEuler(dam_t, 0.0)
    return crocoddyl.ShootingProblem(x0, [running] * task.horizon, terminal)


def solve_crocoddyl(task, x0, x_goal, tolerance, max_iterations=200):
    problem = crocoddyl_problem(task, x0, x_goal)
    problem.nthreads = 1
    solver = crocoddyl.SolverBoxFDDP(problem)
    solver.th_stop = tolerance
    us = [np.zeros(problem.runningModels[0].nu)] * task.horizon
    solver.solve(problem.rollout(us), us, max_iterations, False)
    return solver, problem


def test_kuka7_final_cost_matches_crocoddyl_box_fddp():
    T = 10
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=T)
    dyn = task.dynamics.double()
    init = task.sample(2, generator=torch.Generator().manual_seed(0))
    x0 = init["state"].double()
    # Goals a fifth of the way to the sampled ones keep the test short (few iterations).
    goal = x0[:, :7] + 0.2 * (init["goal"].double() - x0[:, :7])
    x_goal = task.goal_state(goal)
    cost = QuadraticCost(task.Q.double(), task.R.double(), task.Qf.double())
    ddp = BoxDDP(dyn, cost, T, max_iterations=100, tolerance=1e-10)
    out = ddp.solve(x0, x_goal=x_goal)
    assert out["converged"].all()
    for i in range(2):
        ref, problem = solve_crocoddyl(task, x0[i].numpy(), x_goal[i].numpy(), 1e-10)
        assert ref.isFeasible
        np.testing.assert_allclose(float(out["cost"][i]), ref.cost, rtol=1e-2)
        # Same dynamics: our controls rolled out by Crocoddyl give our states.
        xs = np.array(problem.rollout(list(out["action"][i].numpy())))
        np.testing.assert_allclose(xs, out["state"][i].numpy(), atol=1e-9)
