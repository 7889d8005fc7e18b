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


def solve_crocoddyl(task, x0, x_goal, tolerance, max_iterations=200, u_init=None):
    """Crocoddyl's BoxFDDP from the rollout of ``u_init [T, nu]`` (default: zero torques)."""
    problem = crocoddyl_problem(task, x0, x_goal)
    problem.nthreads = 1
    solver = crocoddyl.SolverBoxFDDP(problem)
    solver.th_stop = tolerance
    if u_init is None:
        us = [np.zeros(problem.runningModels[0].nu)] * task.horizon
    else:
        us = list(u_init)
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
        # measured: the final costs agree to 1e-10 and 2.5e-11 (relative)
        np.testing.assert_allclose(float(out["cost"][i]), ref.cost, rtol=1e-6)
        # Same dynamics: our controls rolled out by Crocoddyl give our states.
        xs = np.array(problem.rollout(list(out["action"][i].numpy())))
        np.testing.assert_allclose(xs, out["state"][i].numpy(), atol=1e-9)


def test_kuka7_hard_start_matches_crocoddyl():
    """T = 100 from gravity-holding torques at a moving start: the arm drifts far (initial cost
    ~1e6). With box-QP gains from the first iteration and state-space μ this stalled at tiny
    steps (final costs ~3e5); box-QP gains with Crocoddyl's μ end in other local minima (142
    and 141 against 40 and 207). Crocoddyl's rules (unconstrained gains until the first full
    step, μ on Q_uu and V_xx) reach Crocoddyl's costs."""
    task = make_task("kuka7_reach", joint_damping=0.0, horizon=100)
    dyn = task.dynamics.double()
    init = task.sample(8, generator=torch.Generator().manual_seed(0))
    idx = [4, 6]  # the two problems of this sample that stalled before
    x0 = init["state"].double()[idx]
    x_goal = task.goal_state(init["goal"].double()[idx])
    u0 = dyn.model.gravity_torques(x0[:, :7]).clamp(-300.0, 300.0)
    u0 = u0.unsqueeze(1).expand(-1, 100, -1).contiguous()
    cost = QuadraticCost(task.Q.double(), task.R.double(), task.Qf.double())
    out = BoxDDP(dyn, cost, 100, tolerance=1e-6).solve(x0, u_init=u0, x_goal=x_goal)
    for i in range(2):
        solver, _ = solve_crocoddyl(
            task, x0[i].numpy(), x_goal[i].numpy(), 1e-6, 100, u_init=u0[i].numpy()
        )
        assert float(out["cost"][i]) < 1e3
        np.testing.assert_allclose(float(out["cost"][i]), solver.cost, rtol=1e-3)
