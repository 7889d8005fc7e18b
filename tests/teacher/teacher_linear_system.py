"""A tiny linear system (double integrators) used as an independent-reference test case."""

import torch

from torchrl_veronica.systems import Dynamics


class LinearDynamics(Dynamics):
    """``x' = A x + B u`` with fixed matrices."""

    def __init__(self, A, B, low=None, high=None):
        A = torch.as_tensor(A, dtype=torch.float64)
        B = torch.as_tensor(B, dtype=torch.float64)
        nu = B.shape[1]
        low = torch.full((nu,), -torch.inf) if low is None else torch.as_tensor(low)
        high = torch.full((nu,), torch.inf) if high is None else torch.as_tensor(high)
        super().__init__(
            state_dim=A.shape[0], control_dim=nu, dt=0.1, control_low=low, control_high=high
        )
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.double()

    def step(self, x, u):
        return x @ self.A.T + u @ self.B.T


def double_integrator(dt=0.1, low=None, high=None):
    """Two decoupled 1-D double integrators: x = [p1, p2, v1, v2], u = [a1, a2]."""
    A = torch.eye(4, dtype=torch.float64)
    A[0, 2] = A[1, 3] = dt
    B = torch.zeros(4, 2, dtype=torch.float64)
    B[0, 0] = B[1, 1] = 0.5 * dt * dt
    B[2, 0] = B[3, 1] = dt
    return LinearDynamics(A, B, low, high)
