"""BoxDDP takes any batched differentiable dynamics object (step, state_dim, control_dim, control
limits), not only ``systems.Dynamics`` subclasses: a plain linear system against closed-form
finite-horizon LQR (numpy Riccati), and errors that name what is missing."""

import numpy as np
import pytest
import torch
from test_box_ddp import _riccati_rollout

from torchrl_veronica.teacher import BoxDDP, QuadraticCost
from torchrl_veronica.teacher.dynamics_contract import linearize

T = 15


class PlainLinear:
    """``x' = A x + B u``: no Dynamics base class, no linearize (Jacobians come from autograd)."""

    def __init__(self, A, B, limits=True):
        self.A = torch.as_tensor(A, dtype=torch.float64)
        self.B = torch.as_tensor(B, dtype=torch.float64)
        self.state_dim, self.control_dim = self.B.shape
        if limits:
            self.control_low = torch.full((self.control_dim,), -torch.inf, dtype=torch.float64)
            self.control_high = torch.full((self.control_dim,), torch.inf, dtype=torch.float64)

    def step(self, x, u):
        return x @ self.A.T + u @ self.B.T


def _system():
    rng = np.random.default_rng(3)
    A = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B = 0.1 * rng.standard_normal((3, 2))
    return A, B


def test_plain_linear_system_equals_riccati_lqr():
    A, B = _system()
    Q, R, Qf = np.diag([1.0, 0.5, 2.0]), np.diag([0.1, 0.3]), np.diag([5.0, 5.0, 5.0])
    cost = QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))
    dyn = PlainLinear(A, B)
    ddp = BoxDDP(dyn, cost, T, mu_init=0.0)  # no Levenberg-Marquardt term: exact LQR
    assert ddp.dtype == torch.float64
    x0 = np.array([[1.0, -2.0, 0.5], [0.3, 0.7, -1.0], [0.0, 0.0, 2.0]])
    out = ddp.solve(torch.tensor(x0))
    assert out["converged"].all()
    for i in range(3):
        xs, us, _ = _riccati_rollout(A, B, Q, R, Qf, x0[i], T)
        np.testing.assert_allclose(out["action"][i].numpy(), us, atol=1e-9)
        np.testing.assert_allclose(out["state"][i].numpy(), xs, atol=1e-9)


def test_limits_given_to_the_solver_and_autograd_jacobians():
    A, B = _system()
    dyn = PlainLinear(A, B, limits=False)
    cost = QuadraticCost(torch.eye(3, dtype=torch.float64), 0.1 * torch.eye(2), torch.eye(3))
    ddp = BoxDDP(dyn, cost, T, control_low=torch.tensor([-0.2, -0.2], dtype=torch.float64),
                 control_high=torch.tensor([0.2, 0.2], dtype=torch.float64))  # fmt: skip
    out = ddp.solve(torch.tensor([[3.0, -3.0, 2.0]], dtype=torch.float64))
    assert out["action"].abs().max() <= 0.2 + 1e-12
    assert (out["action"].abs() > 0.2 - 1e-9).any()  # the limits bind
    x = torch.randn(4, 5, 3, dtype=torch.float64)
    fx, fu = linearize(dyn, x, torch.randn(4, 5, 2, dtype=torch.float64))
    assert fx.shape == (4, 5, 3, 3) and fu.shape == (4, 5, 3, 2)
    torch.testing.assert_close(fx, torch.as_tensor(A).expand(4, 5, 3, 3))
    torch.testing.assert_close(fu, torch.as_tensor(B).expand(4, 5, 3, 2))


def test_errors_name_what_is_missing():
    A, B = _system()
    cost = QuadraticCost(torch.eye(3), torch.eye(2), torch.eye(3))
    with pytest.raises(ValueError, match="control_low"):
        BoxDDP(PlainLinear(A, B, limits=False), cost, T)

    class NoStep:
        state_dim, control_dim = 3, 2

    with pytest.raises(ValueError, match="NoStep lacks step"):
        BoxDDP(NoStep(), cost, T, control_low=[-1, -1], control_high=[1, 1])

    class NoDims:
        def step(self, x, u):
            return x

    with pytest.raises(ValueError, match="lacks state_dim, control_dim"):
        BoxDDP(NoDims(), cost, T)

    class WrongOutput(PlainLinear):
        def step(self, x, u):
            return u

    with pytest.raises(ValueError, match=r"must return x_next \[2, 3\].*got \(2, 2\)"):
        BoxDDP(WrongOutput(A, B), cost, T)

    class Unbatched(PlainLinear):
        def step(self, x, u):
            return self.A @ x + self.B @ u  # [nx] vectors only

    with pytest.raises(ValueError, match="must take batched states and controls"):
        BoxDDP(Unbatched(A, B), cost, T)

    bad = PlainLinear(A, B)
    bad.state_dim = 3.5
    with pytest.raises(ValueError, match="state_dim must be a positive int"):
        BoxDDP(bad, cost, T)
