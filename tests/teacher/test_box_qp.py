"""Batched projected-Newton box QP against scipy's bounded L-BFGS-B."""

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from torchrl_veronica.teacher import box_qp
from torchrl_veronica.teacher.box_qp import free_subspace_solve


def _scipy_qp(H, g, lo, hi):
    res = minimize(
        lambda x: 0.5 * x @ H @ x + g @ x,
        np.zeros_like(g),
        jac=lambda x: H @ x + g,
        bounds=list(zip(lo, hi, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000},
    )
    return res.x


def test_box_qp_matches_scipy_on_random_problems():
    rng = np.random.default_rng(0)
    M, n = 40, 4
    A = rng.normal(size=(M, n, n))
    H = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(n)
    g = rng.normal(size=(M, n)) * 3
    lo = -rng.uniform(0.1, 1.0, size=(M, n))
    hi = rng.uniform(0.1, 1.0, size=(M, n))
    lo[0] = -np.inf  # one problem with one-sided / infinite bounds
    hi[1] = np.inf
    x0 = rng.normal(size=(M, n))
    r = box_qp(*(torch.tensor(a) for a in (H, g, lo, hi, x0)))
    x = r.solution.numpy()
    assert r.ok.all()
    assert (x >= lo - 1e-12).all() and (x <= hi + 1e-12).all()
    n_clamped = 0
    for i in range(M):
        ref = _scipy_qp(H[i], g[i], lo[i], hi[i])
        np.testing.assert_allclose(x[i], ref, atol=1e-6)
        at_bound = np.isclose(ref, lo[i], atol=1e-7) | np.isclose(ref, hi[i], atol=1e-7)
        grad = H[i] @ ref + g[i]
        # Strictly active bounds (non-zero multiplier) must be reported clamped.
        strictly = at_bound & (np.abs(grad) > 1e-5)
        assert not r.free[i].numpy()[strictly].any()
        n_clamped += int(strictly.sum())
    assert n_clamped > 10  # the test really exercises clamping


def test_free_subspace_factor_inverts_free_block():
    rng = np.random.default_rng(1)
    n = 3
    A = rng.normal(size=(n, n))
    H = A @ A.T + np.eye(n)
    g = np.array([-100.0, 0.1, 0.2])  # first coordinate hits its upper bound
    r = box_qp(torch.tensor(H)[None], torch.tensor(g)[None], -torch.ones(1, n), torch.ones(1, n))
    free = r.free[0].numpy()
    assert not free[0] and free[1:].all()
    rhs = rng.normal(size=(n, 2))
    out = free_subspace_solve(r.cholesky, r.free, torch.tensor(rhs)[None])[0].numpy()
    expected = np.zeros((n, 2))
    expected[1:] = np.linalg.solve(H[1:, 1:], rhs[1:])
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_box_qp_bad_input():
    with pytest.raises(ValueError, match="lower"):
        box_qp(torch.eye(2)[None], torch.zeros(1, 2), torch.ones(1, 2), -torch.ones(1, 2))
    with pytest.raises(ValueError, match="g must"):
        box_qp(torch.eye(2)[None], torch.zeros(2), -torch.ones(1, 2), torch.ones(1, 2))


@pytest.mark.parametrize("clamp", [False, True])
def test_inverse_is_free_block_inverse_embedded(clamp):
    """``inverse`` = H_ff⁻¹ on the free rows/columns and 0 elsewhere (numpy reference)."""
    rng = np.random.default_rng(2)
    M, n = 6, 4
    A = rng.normal(size=(M, n, n))
    H = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(n)
    g = rng.normal(size=(M, n)) * (30.0 if clamp else 0.01)
    r = box_qp(torch.tensor(H), torch.tensor(g), -torch.ones(M, n, dtype=torch.float64),
               torch.ones(M, n, dtype=torch.float64))  # fmt: skip
    if not clamp:  # no bound active: ``cholesky`` is the factor of H itself
        torch.testing.assert_close(r.cholesky @ r.cholesky.mT, torch.tensor(H))
    free = r.free.numpy()
    assert clamp == (not free.all())
    for i in range(M):
        f = free[i]
        ref = np.zeros((n, n))
        ref[np.ix_(f, f)] = np.linalg.inv(H[i][np.ix_(f, f)])
        np.testing.assert_allclose(r.inverse[i].numpy(), ref, atol=1e-12)


def test_indefinite_problem_is_flagged_not_raised():
    """A singular H among clamped problems (its failed factor has a zero pivot, which once made
    the inverse raise): ``ok`` False for it, the others solved."""
    H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
    H[1] = torch.diag(torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64))
    g = torch.tensor([[-5.0, 0.1, 0.2], [-5.0, 0.1, 0.2], [0.1, 0.2, 5.0]], dtype=torch.float64)
    one = torch.ones(3, 3, dtype=torch.float64)
    r = box_qp(H, g, -one, one)
    assert r.ok.tolist() == [True, False, True]
    torch.testing.assert_close(r.solution[0], torch.tensor([1.0, -0.1, -0.2], dtype=torch.float64))
    torch.testing.assert_close(r.solution[2], torch.tensor([-0.1, -0.2, -1.0], dtype=torch.float64))
    assert torch.isfinite(r.inverse[[0, 2]]).all()
