"""BoxDDP against closed-form LQR (numpy Riccati), scipy bounded optimization, and itself per
problem (batched == one by one)."""

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from teacher_linear_system import double_integrator

from torchrl_veronica.systems import Dynamics
from torchrl_veronica.teacher import BoxDDP, QuadraticCost

T = 20


def _weights():
    Q = np.diag([1.0, 2.0, 0.1, 0.2])
    R = np.diag([0.05, 0.02])
    Qf = np.diag([10.0, 5.0, 1.0, 1.0])
    return Q, R, Qf


def _riccati_rollout(A, B, Q, R, Qf, x0, horizon):
    """Finite-horizon discrete LQR for sum x'Qx + u'Ru + x_T'Qf x_T (numpy)."""
    P = Qf
    gains = []
    for _ in range(horizon):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
        gains.append(K)
    gains = gains[::-1]
    xs, us = [x0], []
    for K in gains:
        us.append(-K @ xs[-1])
        xs.append(A @ xs[-1] + B @ us[-1])
    return np.array(xs), np.array(us), np.array(gains)


def test_one_iteration_equals_riccati_lqr():
    dyn = double_integrator()
    Q, R, Qf = _weights()
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    ddp = BoxDDP(dyn, cost, T, max_iterations=1)
    x0 = np.array([[1.0, -2.0, 0.5, 0.3], [-0.3, 0.7, -1.0, 0.0]])
    out = ddp.solve(torch.tensor(x0))
    A, B = dyn.A.numpy(), dyn.B.numpy()
    for i in range(2):
        xs, us, gains = _riccati_rollout(A, B, Q, R, Qf, x0[i], T)
        np.testing.assert_allclose(out["state"][i].numpy(), xs, atol=1e-8)
        np.testing.assert_allclose(out["action"][i].numpy(), us, atol=1e-8)
        np.testing.assert_allclose(out["feedback_gain"][i].numpy(), -gains, atol=1e-8)
    assert out["state"].dtype == torch.float64
    # A second iteration finds nothing left to improve: converged.
    out2 = BoxDDP(dyn, cost, T).solve(torch.tensor(x0))
    assert out2["converged"].all() and (out2["iterations"] <= 2).all()


def _condensed(A, B, x0, horizon):
    nx, nu = B.shape
    Sx = np.zeros((horizon + 1, nx, nx))
    Su = np.zeros((horizon + 1, nx, horizon * nu))
    Sx[0] = np.eye(nx)
    for t in range(horizon):
        Sx[t + 1] = A @ Sx[t]
        Su[t + 1] = A @ Su[t]
        Su[t + 1][:, t * nu : (t + 1) * nu] = B
    return Sx @ x0, Su


def _scipy_constrained(
    A, B, Q, R, Qf, x0, goal, horizon, lo, hi, x_ref=None, u_ref=None, rx=0, ru=0
):
    nu = B.shape[1]
    c, Su = _condensed(A, B, x0, horizon)

    def f(Uf):
        U = Uf.reshape(horizon, nu)
        X = c + Su @ Uf
        Xh = X - goal
        J = np.einsum("ti,ij,tj->", Xh[:-1], Q, Xh[:-1]) + np.einsum("ti,ij,tj->", U, R, U)
        J += Xh[-1] @ Qf @ Xh[-1]
        gX = np.concatenate([2 * Xh[:-1] @ Q, (2 * Xh[-1] @ Qf)[None]])
        gU = 2 * U @ R
        if x_ref is not None:
            J += 0.5 * rx * np.sum((X - x_ref) ** 2) + 0.5 * ru * np.sum((U - u_ref) ** 2)
            gX = gX + rx * (X - x_ref)
            gU = gU + ru * (U - u_ref)
        grad = np.einsum("ti,tij->j", gX, Su) + gU.reshape(-1)
        return J, grad

    res = minimize(
        f, np.zeros(horizon * nu), jac=True, method="L-BFGS-B",
        bounds=[(lo[j % nu], hi[j % nu]) for j in range(horizon * nu)],
        options={"ftol": 1e-16, "gtol": 1e-11, "maxiter": 20000, "maxfun": 50000},
    )  # fmt: skip
    return res.x.reshape(horizon, nu), res.fun


@pytest.mark.parametrize("with_targets", [False, True])
def test_tight_control_limits_match_scipy(with_targets):
    lo, hi = np.array([-0.75, -0.5]), np.array([0.625, 0.5])
    dyn = double_integrator(low=torch.tensor(lo), high=torch.tensor(hi))
    Q, R, Qf = _weights()
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    rng = np.random.default_rng(0)
    x0 = np.array([[2.0, -1.5, 0.0, 0.5], [-1.0, 1.0, 1.0, -0.5]])
    goal = np.array([[0.5, 0.2, 0.0, 0.0], [0.0, -0.3, 0.0, 0.0]])
    targets, x_ref, u_ref = None, [None, None], [None, None]
    rx, ru = 3.0, 0.7
    if with_targets:
        from tensordict import TensorDict

        xpl = rng.normal(size=(2, T + 1, 4))
        upl = rng.normal(size=(2, T, 2)) * 0.3
        lx = rng.normal(size=(2, T + 1, 4)) * 0.1
        lu = rng.normal(size=(2, T, 2)) * 0.1
        targets = TensorDict(
            {"state_pl": xpl, "action_pl": upl, "dual_state": lx, "dual_action": lu}, [2]
        )
        x_ref, u_ref = xpl - lx, upl - lu
    ddp = BoxDDP(dyn, cost, T, tolerance=1e-12, rho_x=rx, rho_u=ru)
    out = ddp.solve(torch.tensor(x0), targets=targets, x_goal=torch.tensor(goal))
    U = out["action"].numpy()
    assert (U >= lo - 1e-12).all() and (U <= hi + 1e-12).all()
    active = 0
    for i in range(2):
        ref_u, ref_j = _scipy_constrained(
            dyn.A.numpy(), dyn.B.numpy(), Q, R, Qf, x0[i], goal[i], T, lo, hi,
            x_ref[i], u_ref[i], rx, ru,
        )  # fmt: skip
        np.testing.assert_allclose(U[i], ref_u, atol=1e-5)
        # DDP's cost excludes the constant x_0 residual the condensed scipy cost includes.
        np.testing.assert_allclose(float(out["cost"][i]), ref_j, rtol=1e-8)
        active += int(np.isclose(ref_u, lo).sum() + np.isclose(ref_u, hi).sum())
    assert active >= 4  # limits are really active
    assert out["converged"].all()
    # Clamped controls have zero feedback rows.
    K = out["feedback_gain"].numpy()
    at_lim = np.isclose(U, lo, atol=1e-9) | np.isclose(U, hi, atol=1e-9)
    assert np.abs(K[at_lim]).max() < 1e-12


class Pendulum(Dynamics):
    """Torque-limited pendulum, semi-implicit Euler (nonlinear test system)."""

    def __init__(self):
        super().__init__(
            state_dim=2, control_dim=1, dt=0.05,
            control_low=torch.tensor([-6.0]), control_high=torch.tensor([6.0]),
        )  # fmt: skip
        self.double()

    def step(self, x, u):
        w = x[..., 1:] + self.dt * (-9.81 * torch.sin(x[..., :1]) - 0.1 * x[..., 1:] + u)
        return torch.cat([x[..., :1] + self.dt * w, w], -1)


def test_batched_with_compaction_equals_one_by_one_nonlinear():
    dyn = Pendulum()
    cost = QuadraticCost(torch.diag(torch.tensor([1.0, 0.1])) * 0.01, [0.01], [100.0, 10.0])
    ddp = BoxDDP(dyn, cost, 60, max_iterations=80, tolerance=1e-10)
    g = torch.Generator().manual_seed(3)
    x0 = (torch.rand(4, 2, generator=g, dtype=torch.float64) - 0.5) * 2
    goal = torch.tensor([np.pi, 0.0], dtype=torch.float64).expand(4, 2).clone()
    goal[3, 0] = -np.pi
    u_init = torch.zeros(4, 60, 1, dtype=torch.float64)
    u_init[1] = 0.5
    # Count the problems linearized per iteration: converged problems leave the active batch,
    # so the batch costs the sum of its problems' iterations, not B × the slowest.
    linearized = []
    dyn.linearize = lambda x, u: (linearized.append(x.shape[0]), Dynamics.linearize(dyn, x, u))[1]
    together = ddp.solve(x0, u_init=u_init, x_goal=goal)
    del dyn.linearize
    assert together["iterations"].max() > 3  # really nonlinear / iterative
    assert together["iterations"].unique().numel() > 1  # problems stop at different iterations
    assert sum(linearized) == int(together["iterations"].sum())
    assert len(linearized) == int(together["iterations"].max())
    assert (together["action"].abs() <= 6.0 + 1e-12).all()
    for i in range(4):
        alone = ddp.solve(x0[i : i + 1], u_init=u_init[i : i + 1], x_goal=goal[i : i + 1])
        for key in ("state", "action", "cost", "iterations", "converged"):
            torch.testing.assert_close(alone[key][0], together[key][i], atol=1e-9, rtol=0)
    # Swing-up from near the bottom succeeds despite the torque limit.
    assert (torch.cos(together["state"][:, -1, 0]) < -0.99).all()


def test_bad_arguments():
    dyn = double_integrator()
    Q, R, Qf = _weights()
    cost = QuadraticCost(Q, R, Qf)
    with pytest.raises(ValueError, match="horizon"):
        BoxDDP(dyn, cost, 0)
    with pytest.raises(ValueError, match="cost dims"):
        BoxDDP(dyn, QuadraticCost([1.0], [1.0], [1.0]), 5)
    ddp = BoxDDP(dyn, cost, 5)
    with pytest.raises(ValueError, match="x0"):
        ddp.solve(torch.zeros(3))
    with pytest.raises(ValueError, match="u_init"):
        ddp.solve(torch.zeros(2, 4), u_init=torch.zeros(2, 4, 2))
    from tensordict import TensorDict

    with pytest.raises(KeyError, match="state_pl"):
        ddp.solve(torch.zeros(2, 4), targets=TensorDict({}, [2]))


def test_warm_start_seeds_the_solve():
    """A warm start returning the numpy Riccati optimum leaves nothing to improve: the solver
    stops at its first iteration on that trajectory; a non-callable warm start is refused."""
    dyn = double_integrator()
    Q, R, Qf = _weights()
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    x0 = np.array([[1.0, -2.0, 0.5, 0.3], [-0.3, 0.7, -1.0, 0.0]])
    A, B = dyn.A.numpy(), dyn.B.numpy()
    ref = [_riccati_rollout(A, B, Q, R, Qf, x, T) for x in x0]
    calls = []

    def warm(x, goal):
        assert goal is None
        calls.append(x.shape)
        return torch.tensor(np.stack([r[1] for r in ref]))

    out = BoxDDP(dyn, cost, T, warm_start=warm).solve(torch.tensor(x0))
    assert calls == [(2, 4)]
    assert out["converged"].all() and (out["iterations"] == 1).all()
    np.testing.assert_allclose(out["state"].numpy(), np.stack([r[0] for r in ref]), atol=1e-8)
    # an explicit u_init takes precedence over the warm start
    BoxDDP(dyn, cost, T, warm_start=warm).solve(torch.tensor(x0), u_init=torch.zeros(2, T, 2))
    assert len(calls) == 1
    with pytest.raises(ValueError, match="warm_start"):
        BoxDDP(dyn, cost, T, warm_start=3.0)


def test_control_regularization_swings_pendulum_up():
    """``regularization="control"`` with ``mu_init > 0`` still swings the pendulum up."""
    dyn = Pendulum()
    cost = QuadraticCost(torch.diag(torch.tensor([1.0, 0.1])) * 0.01, [0.01], [100.0, 10.0])
    ddp = BoxDDP(dyn, cost, 60, max_iterations=200, regularization="control", mu_init=1e-2)
    x0 = torch.tensor([[0.1, 0.0], [-0.2, 0.3]], dtype=torch.float64)
    out = ddp.solve(x0, x_goal=torch.tensor([np.pi, 0.0], dtype=torch.float64))
    assert out["converged"].all()
    assert (out["action"].abs() <= 6.0 + 1e-12).all()
    assert (torch.cos(out["state"][:, -1, 0]) < -0.99).all()
