"""The pure maths of ``objectives.functional`` against independent references.

References: hand-computed projections, ``torch.optim.SGD`` / ``torch.optim.Adam`` (maximize=True)
driving δ as a parameter with an explicit projection, numpy SVD for a linear policy's Lipschitz
constant, and float64 central finite differences for Jacobians.
"""

import numpy as np
import pytest
import torch

from torchrl_veronica.objectives.functional import (
    discrepancy,
    follower_ascent,
    jacobian_frobenius_sq,
    lipschitz_ratio,
    project_l2_ball,
    sample_initial_delta,
)


def _net(d_in=5, d_out=3, width=16, dtype=torch.float64):
    torch.manual_seed(1)
    return torch.nn.Sequential(
        torch.nn.Linear(d_in, width),
        torch.nn.Tanh(),
        torch.nn.Linear(width, width),
        torch.nn.Tanh(),
        torch.nn.Linear(width, d_out),
    ).to(dtype)


def test_projection_hand_computed_values():
    d = torch.tensor([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]], dtype=torch.float64)
    p = project_l2_ball(d, 1.0)
    expected = torch.tensor([[0.6, 0.8], [0.3, 0.4], [0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(p, expected, rtol=0, atol=1e-15)


def test_projection_bounds_norm_keeps_direction_and_is_idempotent():
    d = torch.randn(200, 7, dtype=torch.float64) * torch.logspace(-3, 1, 200)[:, None]
    eps = 0.05
    p = project_l2_ball(d, eps)
    n = p.norm(dim=-1)
    assert bool((n <= eps * (1 + 1e-12)).all())
    inside = d.norm(dim=-1) <= eps
    torch.testing.assert_close(p[inside], d[inside], rtol=0, atol=0)
    cos = torch.nn.functional.cosine_similarity(p, d, dim=-1)
    torch.testing.assert_close(cos, torch.ones_like(cos))
    torch.testing.assert_close(project_l2_ball(p, eps), p)


def test_projection_epsilon_zero_is_exactly_zero_with_finite_gradient():
    d = torch.randn(10, 3, requires_grad=True)
    p = project_l2_ball(d, 0.0)
    assert bool((p == 0).all())
    p.sum().backward()
    assert bool(torch.isfinite(d.grad).all())
    z = torch.zeros(4, 3, requires_grad=True)
    project_l2_ball(z, 0.1).pow(2).sum().backward()
    assert bool(torch.isfinite(z.grad).all())


def test_sample_initial_delta_std_shape_and_generator():
    like = torch.zeros(20000, 3, dtype=torch.float64)
    g1 = torch.Generator().manual_seed(3)
    d = sample_initial_delta(like, 0.2, g1)
    assert d.shape == like.shape and d.dtype == like.dtype
    assert abs(d.std().item() - 0.2) < 0.005 and abs(d.mean().item()) < 0.005
    g2 = torch.Generator().manual_seed(3)
    torch.testing.assert_close(sample_initial_delta(like, 0.2, g2), d, rtol=0, atol=0)


def test_discrepancy_and_lipschitz_hand_values():
    pol = lambda o: 3.0 * o  # noqa: E731
    x = torch.zeros(2, 2)
    delta = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    r = discrepancy(pol, x, delta, pol(x))
    torch.testing.assert_close(r, torch.tensor([9.0, 0.0]))
    torch.testing.assert_close(lipschitz_ratio(r, delta), torch.tensor([3.0, 0.0]))


def _reference_ascent(net, x, delta0, eps, steps, lr, follower):
    """δ as an nn.Parameter driven by torch.optim (maximize=True) plus an explicit projection."""
    clean = net(x).detach()
    delta = torch.nn.Parameter(delta0.clone())
    with torch.no_grad():
        delta.mul_(torch.clamp(eps / delta.norm(dim=-1, keepdim=True), max=1.0))
    if follower == "sgd":
        opt = torch.optim.SGD([delta], lr=lr, maximize=True)
    else:
        opt = torch.optim.Adam([delta], lr=lr, maximize=True, eps=1e-8)
    for _ in range(steps):
        opt.zero_grad()
        (clean - net(x + delta)).pow(2).sum().backward()
        opt.step()
        with torch.no_grad():
            delta.mul_(torch.clamp(eps / delta.norm(dim=-1, keepdim=True), max=1.0))
    return delta.detach()


@pytest.mark.parametrize("follower", ["sgd", "adam"])
@pytest.mark.parametrize("differentiable", [False, True])
def test_follower_matches_torch_optim_reference(follower, differentiable):
    net = _net()
    x = torch.randn(64, 5, dtype=torch.float64)
    delta0 = 0.03 * torch.randn(64, 5, dtype=torch.float64)
    eps, steps, lr = 0.1, 4, 0.003 if follower == "adam" else 0.5
    ref = _reference_ascent(net, x, delta0, eps, steps, lr, follower)
    got = follower_ascent(
        net,
        x,
        delta0,
        net(x),
        epsilon=eps,
        num_steps=steps,
        step_size=lr,
        follower=follower,
        differentiable=differentiable,
    )
    assert got.requires_grad == differentiable
    torch.testing.assert_close(got.detach(), ref, rtol=1e-10, atol=1e-12)
    # the projection was active for some samples and not for others
    n = ref.norm(dim=-1)
    assert bool((n > eps * (1 - 1e-9)).any()) and bool((n < eps * 0.999).any())


@pytest.mark.parametrize("follower", ["sgd", "adam"])
def test_follower_increases_r_and_stays_in_ball(follower):
    net = _net()
    x = torch.randn(128, 5, dtype=torch.float64)
    delta0 = 1e-2 * torch.randn(128, 5, dtype=torch.float64)
    clean = net(x)
    eps = 1.0  # large: no projection, every sample's r must increase for a small step
    lr = 1e-3 if follower == "adam" else 0.05
    d1 = follower_ascent(
        net, x, delta0, clean, epsilon=eps, num_steps=1, step_size=lr, follower=follower
    )
    r0 = discrepancy(net, x, delta0, clean).detach()
    r1 = discrepancy(net, x, d1, clean).detach()
    assert bool((r1 > r0).all())
    for eps in (1e-3, 1e-2):  # with the projection active
        dk = follower_ascent(
            net, x, delta0, clean, epsilon=eps, num_steps=5, step_size=1.0, follower=follower
        )
        assert float(dk.norm(dim=-1).max()) <= eps * (1 + 1e-12)


def test_follower_on_linear_policy_finds_operator_norm():
    """Projected gradient ascent on ||Aδ||² is power iteration: ratio -> σ_max(A) (numpy SVD)."""
    torch.manual_seed(2)
    A = torch.randn(3, 6, dtype=torch.float64)
    sigma = np.linalg.svd(A.numpy(), compute_uv=False)[0]
    pol = lambda o: o @ A.T + 1.0  # noqa: E731
    x = torch.randn(16, 6, dtype=torch.float64)
    d0 = 1e-3 * torch.randn(16, 6, dtype=torch.float64)
    eps = 0.01
    dk = follower_ascent(pol, x, d0, pol(x), epsilon=eps, num_steps=200, step_size=1.0 / sigma**2)
    r = discrepancy(pol, x, dk, pol(x))
    np.testing.assert_allclose(lipschitz_ratio(r, dk).numpy(), sigma, rtol=1e-8)
    np.testing.assert_allclose(r.numpy(), (eps * sigma) ** 2, rtol=1e-8)


def test_follower_zero_steps_is_projected_delta0_and_bad_follower_raises():
    net = _net()
    x = torch.randn(8, 5, dtype=torch.float64)
    d0 = torch.randn(8, 5, dtype=torch.float64)
    out = follower_ascent(net, x, d0, net(x), epsilon=0.3, num_steps=0, step_size=1.0)
    torch.testing.assert_close(out, project_l2_ball(d0, 0.3))
    with pytest.raises(ValueError, match="follower"):
        follower_ascent(net, x, d0, net(x), epsilon=0.3, num_steps=1, step_size=1.0, follower="x")


def _fd_jacobian(f, x, h=1e-6):
    cols = []
    for j in range(x.shape[-1]):  # loop over input dims, batched over samples
        e = torch.zeros_like(x)
        e[..., j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return torch.stack(cols, dim=-1)  # [..., d_u, d_x]


def test_jacobian_frobenius_matches_finite_differences():
    net = _net()
    x = torch.randn(2, 7, 5, dtype=torch.float64)  # two leading batch dims
    got = jacobian_frobenius_sq(net, x)
    with torch.no_grad():
        ref = _fd_jacobian(net, x).pow(2).sum(dim=(-1, -2))
    assert got.shape == (2, 7)
    torch.testing.assert_close(got.detach(), ref, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("follower", ["sgd", "adam"])
@pytest.mark.parametrize("differentiable", [False, True])
def test_autograd_engine_equals_func_engine_values_and_parameter_gradients(
    follower, differentiable
):
    """``grad_engine="autograd"`` is the same δᴷ and, for SAR, the same gradient w.r.t. W."""
    net = _net()
    params = list(net.parameters())
    x = torch.randn(32, 5, dtype=torch.float64)
    delta0 = 0.03 * torch.randn(32, 5, dtype=torch.float64)
    kw = dict(epsilon=0.1, num_steps=3, step_size=0.003 if follower == "adam" else 0.5)
    got = {}
    for engine in ("func", "autograd"):
        clean = net(x)
        dk = follower_ascent(
            net, x, delta0, clean, follower=follower, differentiable=differentiable,
            grad_engine=engine, **kw,
        )  # fmt: skip
        assert dk.requires_grad == differentiable
        loss = discrepancy(net, x, dk, clean).mean()
        grads = torch.autograd.grad(loss, params)
        got[engine] = (dk.detach(), grads)
    torch.testing.assert_close(got["autograd"][0], got["func"][0], rtol=1e-12, atol=1e-14)
    for a, b in zip(got["autograd"][1], got["func"][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)
    with pytest.raises(ValueError, match="grad_engine"):
        follower_ascent(net, x, delta0, net(x), grad_engine="jax", **kw)


def test_autograd_engine_ar_leaves_no_graph_and_no_parameter_gradient():
    net = _net()
    x = torch.randn(8, 5, dtype=torch.float64)
    dk = follower_ascent(
        net, x, 0.01 * torch.randn_like(x), net(x), epsilon=0.1, num_steps=2, step_size=0.5,
        grad_engine="autograd",
    )  # fmt: skip
    assert not dk.requires_grad and dk.grad_fn is None
    assert all(p.grad is None for p in net.parameters())


@pytest.mark.parametrize("differentiable", [False, True])
def test_autograd_engine_policy_ignoring_its_input_gives_zero_steps(differentiable):
    """As torch.func.grad: ∇_δ r = 0 where π does not read δ (constant or input-free policy)."""
    w = torch.nn.Parameter(torch.ones(3, dtype=torch.float64))
    x = torch.randn(4, 5, dtype=torch.float64)
    d0 = 0.01 * torch.randn_like(x)
    for pol in (lambda o: w.expand(*o.shape[:-1], 3), lambda o: torch.ones(*o.shape[:-1], 3)):
        for engine in ("func", "autograd"):
            dk = follower_ascent(
                pol, x, d0, pol(x), epsilon=0.1, num_steps=2, step_size=1.0,
                differentiable=differentiable, grad_engine=engine,
            )  # fmt: skip
            torch.testing.assert_close(dk.detach(), project_l2_ball(d0, 0.1))
