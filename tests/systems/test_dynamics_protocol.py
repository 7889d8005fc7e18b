import pytest
import torch

from torchrl_veronica.systems import Dynamics


class Pendulum(Dynamics):
    def __init__(self):
        super().__init__(
            state_dim=2,
            control_dim=1,
            dt=0.05,
            control_low=torch.tensor([-2.0]),
            control_high=torch.tensor([2.0]),
        )

    def step(self, x, u):
        q, qd = x[..., :1], x[..., 1:]
        qdd = -9.81 * torch.sin(q) + u
        qd_n = qd + self.dt * qdd
        return torch.cat([q + self.dt * qd_n, qd_n], -1)


def test_linearize_matches_central_differences_float64():
    dyn = Pendulum().double()
    x = torch.randn(5, 2, dtype=torch.float64)
    u = torch.randn(5, 1, dtype=torch.float64)
    fx, fu = dyn.linearize(x, u)
    h = 1e-6
    for j in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[j] = h
        fd = (dyn.step(x + e, u) - dyn.step(x - e, u)) / (2 * h)
        torch.testing.assert_close(fx[..., j], fd, rtol=1e-7, atol=1e-8)
    fd_u = (dyn.step(x, u + h) - dyn.step(x, u - h)) / (2 * h)
    torch.testing.assert_close(fu[..., 0], fd_u, rtol=1e-7, atol=1e-8)


def test_bad_shapes_and_limits_raise():
    dyn = Pendulum()
    with pytest.raises(ValueError, match="last dim 2"):
        dyn.linearize(torch.zeros(3, 3), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="dt"):
        Dynamics(state_dim=1, control_dim=1, dt=0.0, control_low=[-1.0], control_high=[1.0])
    with pytest.raises(ValueError, match="control_low"):
        Dynamics(state_dim=1, control_dim=1, dt=0.1, control_low=[1.0], control_high=[-1.0])
