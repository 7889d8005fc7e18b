"""QuadraticCost values (hand-computed) and analytic derivatives (float64 finite differences)."""

import pytest
import torch

from torchrl_veronica.teacher import QuadraticCost


def _fd_grad(f, x, eps=1e-6):
    g = torch.zeros_like(x)
    for i in range(x.numel()):
        e = torch.zeros_like(x).view(-1)
        e[i] = eps
        e = e.view_as(x)
        g.view(-1)[i] = (f(x + e) - f(x - e)) / (2 * eps)
    return g


def test_values_hand_computed():
    c = QuadraticCost(torch.diag(torch.tensor([1.0, 2.0])), [3.0], [4.0, 5.0], x_goal=[1.0, 0.0])
    x = torch.tensor([[[2.0, 1.0]]])
    u = torch.tensor([[[0.5]]])
    # (2-1)²·1 + 1²·2 + 0.5²·3 = 3.75 ; + ρx/2·|x − x_ref|² = 0.5·2·(1+4) ; + ρu/2·(0.5−1)² = 0.25
    x_ref = torch.tensor([[[1.0, 3.0]]])
    u_ref = torch.tensor([[[1.0]]])
    assert float(c.stage(x, u)) == 3.75
    assert float(c.stage(x, u, x_ref=x_ref, u_ref=u_ref, rho_x=2.0, rho_u=2.0)) == 3.75 + 5 + 0.25
    # terminal: 1·4 + 1·5 = 9
    assert float(c.terminal(x[:, 0])) == 9.0


def test_derivatives_match_finite_differences():
    g = torch.Generator().manual_seed(0)
    nx, nu, B, T = 3, 2, 2, 4
    A = torch.randn(nx, nx, generator=g, dtype=torch.float64)
    Q, Qf = A @ A.T, A.T @ A + torch.eye(nx, dtype=torch.float64)
    M = torch.randn(nu, nu, generator=g, dtype=torch.float64)
    R = M @ M.T + 0.1 * torch.eye(nu, dtype=torch.float64)
    goal = torch.randn(B, nx, generator=g, dtype=torch.float64)
    c = QuadraticCost(Q, R, Qf)
    x = torch.randn(B, T, nx, generator=g, dtype=torch.float64)
    u = torch.randn(B, T, nu, generator=g, dtype=torch.float64)
    xr = torch.randn(B, T, nx, generator=g, dtype=torch.float64)
    ur = torch.randn(B, T, nu, generator=g, dtype=torch.float64)
    kw = {"x_goal": goal, "x_ref": xr, "u_ref": ur, "rho_x": 1.5, "rho_u": 0.7}
    l_x, l_u, l_xx, l_uu, l_ux = c.stage_derivatives(x, u, **kw)
    torch.testing.assert_close(l_x, _fd_grad(lambda z: c.stage(z, u, **kw).sum(), x))
    torch.testing.assert_close(l_u, _fd_grad(lambda z: c.stage(x, z, **kw).sum(), u))
    hx = _fd_grad(lambda z: c.stage_derivatives(z, u, **kw)[0][0, 0, 0], x)[0, 0]
    torch.testing.assert_close(l_xx[0], hx)
    hu = _fd_grad(lambda z: c.stage_derivatives(x, z, **kw)[1][0, 0, 1], u)[0, 0]
    torch.testing.assert_close(l_uu[1], hu)
    assert torch.equal(l_ux, torch.zeros(nu, nx, dtype=torch.float64))
    xT = x[:, -1]
    t_x, t_xx = c.terminal_derivatives(xT, goal, xr[:, -1], 1.5)
    torch.testing.assert_close(
        t_x, _fd_grad(lambda z: c.terminal(z, goal, xr[:, -1], 1.5).sum(), xT)
    )
    torch.testing.assert_close(t_xx, 2 * Qf + 1.5 * torch.eye(nx, dtype=torch.float64))


def test_bad_weights():
    with pytest.raises(ValueError, match="Qf must be 2x2"):
        QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(3))
    with pytest.raises(ValueError, match="x_goal"):
        QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(2), x_goal=torch.zeros(3))


def test_periodic_residual_is_wrapped_and_keeps_the_derivatives():
    """A wrapped angle: hand-computed values, 2π-periodic, derivatives = float64 FD away from π."""
    import math

    Q, R, Qf = torch.diag(torch.tensor([1.0, 10.0])), [0.5], [100.0, 1000.0]
    c = QuadraticCost(Q, R, Qf, periodic=(1,))
    x = torch.tensor([[[0.5, 2 * math.pi - 0.25]]], dtype=torch.float64)
    u = torch.tensor([[[2.0]]], dtype=torch.float64)
    # 0.5²·1 + (−0.25)²·10 + 2²·0.5 = 0.25 + 0.625 + 2
    torch.testing.assert_close(float(c.stage(x, u)), 2.875)
    torch.testing.assert_close(float(c.terminal(x[:, 0])), 0.25 * 100 + 0.0625 * 1000)
    # the raw cost would see θ − 0 = 2π − 0.25
    raw = QuadraticCost(Q, R, Qf)
    torch.testing.assert_close(float(raw.stage(x, u)), 0.25 + 10 * (2 * math.pi - 0.25) ** 2 + 2)
    g = torch.Generator().manual_seed(1)
    B, T = 3, 4
    x = torch.rand(B, T, 2, generator=g, dtype=torch.float64) * 12 - 6
    goal = torch.rand(B, 2, generator=g, dtype=torch.float64)
    # keep every angle residual 0.2 rad away from the wrap point (θ − θ_goal = π mod 2π)
    r = torch.remainder(x[..., 1] - goal[:, None, 1] + math.pi, 2 * math.pi)
    x[..., 1] += torch.where(r < 0.2, 0.2, 0.0) - torch.where(r > 2 * math.pi - 0.2, 0.2, 0.0)
    u = torch.randn(B, T, 1, generator=g, dtype=torch.float64)
    shift = torch.zeros(2, dtype=torch.float64)
    shift[1] = 2 * math.pi
    torch.testing.assert_close(c.stage(x + 3 * shift, u, goal), c.stage(x, u, goal))
    torch.testing.assert_close(c.terminal(x[:, -1] - shift, goal), c.terminal(x[:, -1], goal))
    l_x, l_u, l_xx, *_ = c.stage_derivatives(x, u, goal)
    torch.testing.assert_close(l_x, _fd_grad(lambda z: c.stage(z, u, goal).sum(), x))
    torch.testing.assert_close(l_u, _fd_grad(lambda z: c.stage(x, z, goal).sum(), u))
    torch.testing.assert_close(l_xx, 2 * Q.double())
    t_x, _ = c.terminal_derivatives(x[:, -1], goal)
    torch.testing.assert_close(t_x, _fd_grad(lambda z: c.terminal(z, goal).sum(), x[:, -1]))


def test_periodic_indices_are_checked():
    with pytest.raises(ValueError, match=r"periodic state index 2 must be an integer in \[0, 2\)"):
        QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(2), periodic=(2,))
    with pytest.raises(ValueError, match="distinct"):
        QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(2), periodic=(1, 1))
