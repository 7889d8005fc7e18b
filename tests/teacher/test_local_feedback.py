"""``local_feedback_gains`` against independent references: the finite-horizon Riccati gains of
a linear-quadratic problem (numpy), a clamped control's zero row, and central differences of
the optimal control of a nonlinear problem re-solved from perturbed starts."""

import numpy as np
import pytest
import torch
from teacher_linear_system import double_integrator
from test_box_ddp import _riccati_rollout, _weights

from torchrl_veronica.config import TeacherConfig
from torchrl_veronica.tasks import make_task
from torchrl_veronica.teacher import BoxDDP, QuadraticCost, local_feedback_gains, make_solver

T = 15


def _solver(low=None, high=None):
    Q, R, Qf = _weights()
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    return BoxDDP(double_integrator(low=low, high=high), cost, T, mu_init=0.0)


def test_gains_along_any_trajectory_equal_riccati_lqr():
    solver = _solver()
    gen = torch.Generator().manual_seed(0)
    X = torch.randn(3, T + 1, 4, generator=gen, dtype=torch.float64)  # LQR gains: any trajectory
    U = torch.randn(3, T, 2, generator=gen, dtype=torch.float64)
    K, ok = local_feedback_gains(solver, X, U)
    dyn = solver.dynamics
    _, _, gains = _riccati_rollout(dyn.A.numpy(), dyn.B.numpy(), *_weights(), np.zeros(4), T)
    assert bool(ok.all())
    for i in range(3):
        # μ = mu_min = 1e-9 (regularization "both") moves the gains by ~1e-8 relative
        np.testing.assert_allclose(K[i].numpy(), -gains, rtol=1e-7, atol=1e-10)


def test_states_without_the_final_one_are_completed_by_a_step():
    solver = _solver()
    x0 = torch.tensor([[1.0, -2.0, 0.5, 0.3]], dtype=torch.float64)
    sol = solver.solve(x0)
    full, _ = local_feedback_gains(solver, sol["state"], sol["action"])
    short, _ = local_feedback_gains(solver, sol["state"][:, :-1].float(), sol["action"].float())
    assert short.dtype == torch.float32
    torch.testing.assert_close(short.double(), full, rtol=1e-5, atol=1e-6)


def test_a_clamped_control_gets_no_feedback():
    solver = _solver(low=torch.tensor([-0.5, -10.0]), high=torch.tensor([0.5, 10.0]))
    x0 = torch.tensor([[3.0, -2.0, 0.5, 0.3]], dtype=torch.float64)  # first input saturates
    sol = solver.solve(x0)
    U = sol["action"][0]
    K, ok = local_feedback_gains(solver, sol["state"], sol["action"])
    clamped = (U[:, 0].abs() >= 0.5 - 1e-9).nonzero().squeeze(-1)
    free = (U[:, 1].abs() < 10.0 - 1e-9).nonzero().squeeze(-1)
    assert bool(ok.all()) and clamped.numel() > 0 and free.numel() > 0
    assert torch.all(K[0, clamped, 0] == 0)
    assert K[0, free, 1].abs().amax(-1).min() > 0  # the free input keeps its feedback


def test_gains_at_a_nonlinear_optimum_are_the_derivative_of_the_optimal_control():
    # K_0 = ∂u_0*/∂x_0: central differences of fully converged re-solves from perturbed starts
    task = make_task("kuka3_reach", horizon=8, torque_limits=[1e4, 1e4, 1e4])  # nothing clamps
    solver = make_solver(task, TeacherConfig(max_iterations=500, tolerance=1e-14))
    start = task.sample(1, generator=torch.Generator().manual_seed(3))
    x0, goal = start["state"], task.goal_state(start["goal"])
    sol = solver.solve(x0, x_goal=goal)
    K, ok = local_feedback_gains(solver, sol["state"], sol["action"], goal)
    h, nx = 1e-5, x0.shape[-1]
    E = h * torch.eye(nx, dtype=x0.dtype)
    pert = solver.solve(torch.cat([x0 + E, x0 - E]), x_goal=goal.expand(2 * nx, -1))
    assert bool(sol["converged"].all() and pert["converged"].all() and ok.all())
    u0 = pert["action"][:, 0]
    fd = ((u0[:nx] - u0[nx:]) / (2 * h)).T  # [nu, nx]
    err = (K[0, 0] - fd).abs().amax() / fd.abs().amax()
    # the backward pass is Gauss-Newton (iLQR): it omits the dynamics' curvature f_xx·V_x of the
    # exact sensitivity, 11 % of the largest gain here; a wrong sign or scale is far outside
    assert float(err) < 0.15, (K[0, 0], fd)
    assert torch.equal(torch.sign(K[0, 0][fd.abs() > 0.1 * fd.abs().amax()]),
                       torch.sign(fd[fd.abs() > 0.1 * fd.abs().amax()]))  # fmt: skip


def test_bad_shapes_name_the_shapes():
    solver = _solver()
    with pytest.raises(ValueError, match=r"states must have shape \[1, 15 or 16, nx\]"):
        local_feedback_gains(solver, torch.zeros(1, 3, 4), torch.zeros(1, T, 2))
