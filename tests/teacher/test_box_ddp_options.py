"""BoxDDP's non-default options against independent references: ``regularization="state"``
(Tassa et al. 2012, eq. 10, one backward pass in numpy; converged = numpy Riccati LQR) and
``box_gains="always"`` (Tassa et al. 2014: clamped controls get no feedback from the first
iteration on; converged = scipy's bounded optimum, as the default settings)."""

import numpy as np
import pytest
import torch
from teacher_linear_system import double_integrator
from test_box_ddp import _riccati_rollout, _scipy_constrained, _weights

from torchrl_veronica.teacher import BoxDDP, QuadraticCost

T = 20
X0 = np.array([[1.0, -2.0, 0.5, 0.3], [-0.3, 0.7, -1.0, 0.0]])
SETTINGS = [
    ("both", "after_full_step"),  # the defaults
    ("both", "always"),
    ("state", "after_full_step"),
    ("state", "always"),
    ("control", "always"),
]


def _cost():
    Q, R, Qf = _weights()
    return QuadraticCost(torch.tensor(Q), torch.tensor(R), torch.tensor(Qf))


def _state_regularized_backward(A, B, Q, R, Qf, x0, horizon, mu):
    """One backward pass from ``U = 0`` (numpy), Tassa et al. 2012 eq. 10: the gains use
    ``V'_xx + μI`` (``Q̃_uu = l_uu + f_uᵀ(V'_xx + μI)f_u``, ``Q̃_ux = f_uᵀ(V'_xx + μI)f_x``),
    the value function propagates the unregularized ``Q`` (``V_x = Q_x + KᵀQ_u``,
    ``V_xx = Q_xx + Q_uxᵀK``). The cost is ``x̂ᵀQx̂ + uᵀRu``: ``l_xx = 2Q``, ``l_uu = 2R``."""
    xs = [x0]
    for _ in range(horizon):
        xs.append(A @ xs[-1])
    Vx, Vxx = 2 * Qf @ xs[-1], 2 * Qf
    ks, Ks = [], []
    for t in range(horizon - 1, -1, -1):
        Qx = 2 * Q @ xs[t] + A.T @ Vx
        Qu = B.T @ Vx
        Qxx = 2 * Q + A.T @ Vxx @ A
        Qux = B.T @ Vxx @ A
        Quu = 2 * R + B.T @ Vxx @ B
        Vreg = Vxx + mu * np.eye(len(x0))
        H = 2 * R + B.T @ Vreg @ B
        k = -np.linalg.solve(H, Qu)
        K = -np.linalg.solve(H, B.T @ Vreg @ A)
        assert np.allclose(Quu + mu * B.T @ B, H)
        Vx = Qx + K.T @ Qu
        Vxx = Qxx + Qux.T @ K
        Vxx = 0.5 * (Vxx + Vxx.T)
        ks.append(k)
        Ks.append(K)
    return np.array(ks[::-1]), np.array(Ks[::-1])


def test_state_regularization_one_backward_pass_is_tassa_eq10():
    """μ = 0.5 really changes the gains (by ~10 %); they are eq. 10's, not those of μI on
    Q_uu (``"control"``) or of the unregularized Riccati recursion."""
    dyn = double_integrator()
    A, B = dyn.A.numpy(), dyn.B.numpy()
    Q, R, Qf = _weights()
    mu = 0.5
    out = BoxDDP(dyn, _cost(), T, max_iterations=1, regularization="state", mu_init=mu).solve(
        torch.tensor(X0)
    )
    control = BoxDDP(dyn, _cost(), T, max_iterations=1, regularization="control", mu_init=mu).solve(
        torch.tensor(X0)
    )
    for i in range(2):
        k, K = _state_regularized_backward(A, B, Q, R, Qf, X0[i], T, mu)
        np.testing.assert_allclose(out["feedforward"][i].numpy(), k, rtol=1e-6)
        np.testing.assert_allclose(out["feedback_gain"][i].numpy(), K, rtol=1e-6)
        _, _, riccati = _riccati_rollout(A, B, Q, R, Qf, X0[i], T)
        assert np.abs(K + riccati).max() > 0.05 * np.abs(riccati).max()
        assert np.abs(control["feedback_gain"][i].numpy() - K).max() > 1e-3


@pytest.mark.parametrize(("regularization", "box_gains"), SETTINGS)
def test_every_setting_converges_to_the_riccati_lqr_optimum(regularization, box_gains):
    """From a strong initial μ = 1 (which the schedule must take back down): states, controls
    and feedback gains of the numpy Riccati solution."""
    dyn = double_integrator()
    A, B = dyn.A.numpy(), dyn.B.numpy()
    Q, R, Qf = _weights()
    ddp = BoxDDP(
        dyn, _cost(), T, tolerance=1e-14, mu_init=1.0,
        regularization=regularization, box_gains=box_gains,
    )  # fmt: skip
    out = ddp.solve(torch.tensor(X0))
    assert out["converged"].all() and (out["iterations"] > 2).all()
    for i in range(2):
        xs, us, gains = _riccati_rollout(A, B, Q, R, Qf, X0[i], T)
        np.testing.assert_allclose(out["action"][i].numpy(), us, atol=1e-7)
        np.testing.assert_allclose(out["state"][i].numpy(), xs, atol=1e-7)
        # the gains are the last backward pass's, whose μ (1e-6 here, not yet back to 0: the
        # tolerance is met first) shifts them by ~1e-5 relative, as in Crocoddyl; μ = 1 would
        # shift them by ~10 %
        gain_err = np.abs(out["feedback_gain"][i].numpy() + gains).max()
        assert gain_err < 1e-4 * np.abs(gains).max()


@pytest.mark.parametrize(("regularization", "box_gains"), SETTINGS)
def test_every_setting_reaches_the_bounded_optimum_of_scipy(regularization, box_gains):
    lo, hi = np.array([-0.75, -0.5]), np.array([0.625, 0.5])
    dyn = double_integrator(low=torch.tensor(lo), high=torch.tensor(hi))
    Q, R, Qf = _weights()
    x0 = np.array([[2.0, -1.5, 0.0, 0.5], [-1.0, 1.0, 1.0, -0.5]])
    goal = np.array([[0.5, 0.2, 0.0, 0.0], [0.0, -0.3, 0.0, 0.0]])
    ddp = BoxDDP(
        dyn, _cost(), T, tolerance=1e-12, regularization=regularization, box_gains=box_gains
    )
    out = ddp.solve(torch.tensor(x0), x_goal=torch.tensor(goal))
    assert out["converged"].all()
    U = out["action"].numpy()
    for i in range(2):
        ref_u, ref_j = _scipy_constrained(
            dyn.A.numpy(), dyn.B.numpy(), Q, R, Qf, x0[i], goal[i], T, lo, hi
        )
        np.testing.assert_allclose(U[i], ref_u, atol=1e-5)
        np.testing.assert_allclose(float(out["cost"][i]), ref_j, rtol=1e-8)


def test_always_box_gains_give_clamped_controls_no_feedback_from_the_first_iteration():
    """From ``U = 0`` the first step saturates controls: with ``"always"`` their feedback rows
    are zero already in iteration 1 (box-QP gains); the default uses the unconstrained gains
    until the first full step, so the same rows are not zero."""
    lo, hi = np.array([-0.75, -0.5]), np.array([0.625, 0.5])
    dyn = double_integrator(low=torch.tensor(lo), high=torch.tensor(hi))
    x0 = torch.tensor([[2.0, -1.5, 0.0, 0.5], [-1.0, 1.0, 1.0, -0.5]])
    rows = {}
    for box_gains in ("always", "after_full_step"):
        out = BoxDDP(dyn, _cost(), T, max_iterations=1, box_gains=box_gains).solve(x0)
        k, K = out["feedforward"].numpy(), out["feedback_gain"].numpy()
        # δu = k is clamped at the bounds of δu = u − 0: k at lo or hi
        at_bound = np.isclose(k, lo, atol=1e-12) | np.isclose(k, hi, atol=1e-12)
        rows[box_gains] = (at_bound, np.abs(K).max(-1))
    at_bound, norms = rows["always"]
    assert at_bound.sum() >= 4
    assert norms[at_bound].max() == 0.0 and norms[~at_bound].min() > 0
    # unconstrained gains: k is not clamped and every feedback row is nonzero
    free_at_bound, free_norms = rows["after_full_step"]
    assert not free_at_bound.any() and free_norms[at_bound].min() > 0
