"""ADMMTeacher: residuals shrink under a fixed policy, the dual update is eq. dual_updates
(hand-computed numbers), the PL update (eq. xr_update_main, paper Q_BC scaling 1/N) matches
its closed form for constant and linear policies and is a stationary point for an MLP,
argument validation, resume round-trips."""

import functools

import numpy as np
import pytest
import torch
from teacher_linear_system import double_integrator
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.data import validate_demonstrations
from torchrl_veronica.teacher import ADMMTeacher, BoxDDP, QuadraticCost

T = 15


class ReachTask:
    """Minimal duck-typed task: double integrator, goal = target positions [2]."""

    horizon = T
    goal_dim = 2

    def __init__(self):
        self.dynamics = double_integrator(
            low=torch.tensor([-2.0, -2.0]), high=torch.tensor([2.0, 2.0])
        )
        self.Q = torch.diag(torch.tensor([1.0, 1.0, 0.1, 0.1], dtype=torch.float64))
        self.R = 0.05 * torch.eye(2, dtype=torch.float64)
        self.Qf = 10 * self.Q

    def goal_state(self, goal):
        return torch.cat([goal, torch.zeros_like(goal)], -1)

    def observation(self, state, goal):
        return torch.cat([state, goal.to(state).expand(*state.shape[:-1], 2)], -1)


def _teacher(**kw):
    task = ReachTask()
    solver = BoxDDP(task.dynamics, QuadraticCost(task.Q, task.R, task.Qf), T, tolerance=1e-10)
    teacher = ADMMTeacher(
        task, solver, **{"rho_x": 1.0, "rho_u": 1.0, "pl_steps": 200, "pl_lr": 0.05, **kw}
    )
    g = torch.Generator().manual_seed(0)
    initial = TensorDict(
        {"state": torch.randn(6, 4, generator=g), "goal": torch.randn(6, 2, generator=g)}, [6]
    )
    teacher.reset(initial)
    return task, teacher


def _linear_policy(obs_dim=6, nu=2, seed=1):
    g = torch.Generator().manual_seed(seed)
    lin = torch.nn.Linear(obs_dim, nu)
    with torch.no_grad():
        lin.weight.copy_(0.3 * torch.randn(nu, obs_dim, generator=g))
        lin.bias.zero_()
    return TensorDictModule(lin, in_keys=["observation"], out_keys=["action"])


def test_fixed_policy_admm_shrinks_residuals():
    _, teacher = _teacher()
    policy = _linear_policy()
    before = [p.clone() for p in policy.parameters()]
    teacher.primal_to_update()
    primal, dual = [], []
    for _ in range(8):
        teacher.primal_pl_update(policy)
        teacher.dual_update()
        r = teacher.residuals()
        primal.append(r["primal"])
        dual.append(r["dual"])
        teacher.primal_to_update()
    assert primal[0] > 1e-2  # the policy really disagrees with the TO solution at first
    assert primal[-1] < 0.2 * primal[0]
    assert dual[-1] < 0.2 * dual[0]
    # The policy's parameters are not touched by the PL update.
    for a, b in zip(before, policy.parameters(), strict=True):
        assert torch.equal(a, b) and b.grad is None


def test_dual_update_follows_paper_formula_hand_computed():
    _, teacher = _teacher()
    teacher.primal_to_update()
    v = teacher.variables
    v["state_to"].fill_(1.0)
    v["state_pl"].fill_(0.25)
    v["dual_state"].fill_(0.5)
    v["action_to"].fill_(-2.0)
    v["action_pl"].fill_(1.0)
    v["dual_action"].fill_(0.125)
    teacher.dual_update()
    # λx' = 0.5 + 1 − 0.25 = 1.25 ; λu' = 0.125 − 2 − 1 = −2.875
    assert torch.all(v["dual_state"] == 1.25)
    assert torch.all(v["dual_action"] == -2.875)
    # primal residual: rms_i ||0.75·1|| over 16x4 entries + rms_i ||3·1|| over 15x2 entries
    r = teacher.residuals()
    expected = 0.75 * (16 * 4) ** 0.5 + 3.0 * (15 * 2) ** 0.5
    assert abs(r["primal"] - expected) < 1e-9


@pytest.mark.parametrize("method", ["gauss_newton", "newton"])
@pytest.mark.parametrize(("bc_scale", "w"), [("mean_trajectories", 1 / 6), ("sum", 1.0)])
def test_pl_update_matches_closed_form_for_constant_policy(bc_scale, w, method):
    _, teacher = _teacher(rho_x=2.0, rho_u=3.0, bc_scale=bc_scale, pl_method=method)
    c = torch.tensor([0.4, -0.7])

    class Const(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.c = torch.nn.Parameter(c.clone())

        def forward(self, obs):
            return self.c.expand(*obs.shape[:-1], 2) + 0 * obs[..., :2]

    policy = TensorDictModule(Const(), in_keys=["observation"], out_keys=["action"])
    teacher.variables = v = _first_to_variables().clone()
    v["dual_state"].normal_()
    v["dual_action"].normal_()
    x_to, u_to = v["state_to"].clone(), v["action_to"].clone()
    lx, lu = v["dual_state"].clone(), v["dual_action"].clone()
    out = teacher.primal_pl_update(policy)
    # argmin_U w||c − U||² + ρu/2 ||U_TO − U + λu||²  =  (2wc + ρu (U_TO + λu)) / (2w + ρu)
    u_ref = (2 * w * c.double() + 3.0 * (u_to + lu)) / (2 * w + 3.0)
    torch.testing.assert_close(v["action_pl"], u_ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(v["state_pl"], x_to + lx, atol=1e-12, rtol=0)
    assert out["converged"] and out["iterations"] == 0 and out["max_grad_norm"] < 1e-12
    q_bc = float((c.double() - u_ref).square().sum()) / 6
    assert out["q_bc"] == pytest.approx(q_bc, rel=1e-12)
    r = teacher.residuals()
    assert r["dual"] > 0


@functools.cache
def _first_to_variables() -> TensorDict:
    """The ADMM variables after the first TO update (independent of ρ), solved once."""
    _, teacher = _teacher()
    teacher.primal_to_update()
    return teacher.variables.clone()


def _with_duals(teacher, seed=3):
    """The first TO update's variables with nonzero duals and a moved X^PL."""
    teacher.variables = v = _first_to_variables().clone()
    g = torch.Generator().manual_seed(seed)
    for key in ("dual_state", "dual_action"):
        v[key] = 0.5 * torch.randn(v[key].shape, generator=g, dtype=v[key].dtype)
    v["state_pl"] = v["state_pl"] + 0.1 * torch.randn(v["state_pl"].shape, generator=g).double()
    return v.clone()


def _objective(policy, task, goal, X, U, b, a, w, rho_x, rho_u):
    """Full objective of eq. xr_update_main with BC weight ``w`` (torch, differentiable)."""
    n, T = U.shape[:2]
    obs = task.observation(X[:, :T], goal.unsqueeze(1).expand(n, T, -1))
    pi = policy(TensorDict({"observation": obs}, [n, T]))["action"]
    bc = (pi - U).square().sum()
    return w * bc + rho_x / 2 * (X - b).square().sum() + rho_u / 2 * (U - a).square().sum(), bc


@pytest.mark.parametrize(
    ("method", "weight"),
    [("gauss_newton", None), ("newton", None), ("auto", None), ("auto", [4.0, 0.25])],
)
@pytest.mark.parametrize("chunk_size", [None, 4])
@pytest.mark.parametrize(("bc_scale", "w"), [("mean_trajectories", 1 / 6), ("sum", 1.0)])
def test_pl_update_matches_normal_equations_for_linear_policy(
    bc_scale, w, chunk_size, method, weight
):
    """Per-action weights c (``action_weight``, e.g. 1/s² of standardized actions) weight the
    BC rows by √(w c_k) in the reference."""
    rho_x, rho_u = 2.0, 3.0
    _, teacher = _teacher(
        rho_x=rho_x,
        rho_u=rho_u,
        bc_scale=bc_scale,
        chunk_size=chunk_size,
        pl_method=method,
        action_weight=weight,
    )
    g = torch.Generator().manual_seed(5)
    lin = torch.nn.Linear(6, 2).double()
    with torch.no_grad():
        lin.weight.copy_(torch.randn(2, 6, generator=g, dtype=torch.float64))
        lin.bias.copy_(torch.randn(2, generator=g, dtype=torch.float64))
    policy = TensorDictModule(lin, in_keys=["observation"], out_keys=["action"])
    v0 = _with_duals(teacher)
    out = teacher.primal_pl_update(policy)

    # numpy reference: per sample z = (x, u), residuals √w(Kx x + Kg goal + k − u),
    # √(ρx/2)(x − b), √(ρu/2)(u − a); normal equations AᵀA z = Aᵀd for all samples at once.
    K, k = lin.weight.detach().numpy(), lin.bias.detach().numpy()
    Kx, Kg = K[:, :4], K[:, 4:]
    b = (v0["state_to"] + v0["dual_state"]).numpy()
    a = (v0["action_to"] + v0["dual_action"]).numpy()
    goal = teacher.initial["goal"].numpy()
    n, T = a.shape[:2]
    c = np.ones(2) if weight is None else np.asarray(weight)
    sw, sx, su = np.sqrt(w * c)[:, None], np.sqrt(rho_x / 2), np.sqrt(rho_u / 2)
    A = np.block(
        [
            [sw * Kx, -sw * np.eye(2)],
            [sx * np.eye(4), np.zeros((4, 2))],
            [np.zeros((2, 4)), su * np.eye(2)],
        ]
    )
    d = np.concatenate(
        [
            np.broadcast_to(-sw[:, 0] * (goal @ Kg.T + k)[:, None], (n, T, 2)),
            sx * b[:, :T],
            su * a,
        ],
        -1,
    ).reshape(-1, 8)
    z = np.linalg.solve(A.T @ A, (d @ A).T).T.reshape(n, T, 6)
    v = teacher.variables
    np.testing.assert_allclose(v["state_pl"][:, :T].numpy(), z[..., :4], rtol=0, atol=1e-8)
    np.testing.assert_allclose(v["action_pl"].numpy(), z[..., 4:], rtol=0, atol=1e-8)
    np.testing.assert_allclose(v["state_pl"][:, T].numpy(), b[:, T], rtol=0, atol=1e-12)
    # (Gauss–)Newton on a quadratic (the policy's curvature is 0): one step, then the gradient
    # test passes.
    assert out["converged"] and out["iterations"] == 1 and out["max_grad_norm"] < 1e-8
    pi = (np.concatenate([z[..., :4], np.broadcast_to(goal[:, None], (n, T, 2))], -1) @ K.T) + k
    bc = float(np.square(pi - z[..., 4:]).sum())
    obj = w * (c * np.square(pi - z[..., 4:])).sum()
    obj += rho_x / 2 * np.square(z[..., :4] - b[:, :T]).sum()
    obj += rho_u / 2 * np.square(z[..., 4:] - a).sum()
    assert out["q_bc"] == pytest.approx(bc / n, rel=1e-9)
    assert out["objective"] == pytest.approx(obj, rel=1e-9)


def _tanh_mlp(seed=7, dtype=torch.float64):
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 16), torch.nn.Tanh()
    )
    net.append(torch.nn.Linear(16, 2))
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)  # strongly nonlinear in the state over the trajectories' range
    return TensorDictModule(net.to(dtype), in_keys=["observation"], out_keys=["action"])


@pytest.mark.parametrize(
    ("method", "rho_x", "bc_scale", "w"),
    # exact Newton at a small ρx (where the BC residuals' curvature matters); Gauss–Newton at
    # the recipes' ρx = 10 with the paper's w = 1/N
    [
        ("newton", 1.0, "mean_trajectories", 1 / 6),
        ("newton", 1.0, "sum", 1.0),
        ("gauss_newton", 10.0, "mean_trajectories", 1 / 6),
        ("auto", 1.0, "sum", 1.0),  # where Gauss–Newton alone is slow (test below)
        ("auto", 10.0, "mean_trajectories", 1 / 6),
    ],
)
def test_pl_update_is_stationary_point_for_tanh_mlp(bc_scale, w, method, rho_x):
    rho_u = 1.0
    task, teacher = _teacher(rho_x=rho_x, rho_u=rho_u, bc_scale=bc_scale, pl_method=method)
    policy = _tanh_mlp()
    policy.train()
    v0 = _with_duals(teacher)
    out = teacher.primal_pl_update(policy)
    assert policy.training and all(p.grad is None for p in policy.parameters())
    assert out["converged"] and 1 <= out["iterations"] < teacher.pl_max_iterations
    v = teacher.variables
    goal = teacher.initial["goal"]
    b, a = v0["state_to"] + v0["dual_state"], v0["action_to"] + v0["dual_action"]

    def F(X, U):
        return _objective(policy, task, goal, X, U, b, a, w, rho_x, rho_u)

    X = v["state_pl"].clone().requires_grad_(True)
    U = v["action_pl"].clone().requires_grad_(True)
    total, bc = F(X, U)
    gX, gU = torch.autograd.grad(total, [X, U])
    # The stated rule, per sample: ||∇_x|| <= tol (1 + ||∇g(b)||) with ∇g(b) the gradient at
    # x = b, u = its closed form (the envelope of the u-minimization).
    n, T = a.shape[:2]
    Xb = b.clone().requires_grad_(True)
    with torch.no_grad():
        obs = task.observation(b[:, :T], goal.unsqueeze(1).expand(n, T, -1))
        pib = policy(TensorDict({"observation": obs}, [n, T]))["action"]
    Ub = (w * pib + rho_u / 2 * a) / (w + rho_u / 2)
    (gb,) = torch.autograd.grad(F(Xb, Ub)[0], [Xb])
    bound = teacher.pl_tolerance * (1 + gb[:, :T].norm(dim=-1))
    assert bool((gX[:, :T].norm(dim=-1) <= 1.01 * bound).all())
    assert gX[:, T].abs().max() < 1e-12 and gU.abs().max() < 1e-10
    assert float(gX.norm(dim=-1).max()) == pytest.approx(out["max_grad_norm"], abs=1e-8)
    assert gb.norm(dim=-1).max() > 1.0  # the start really was far from stationary
    assert out["objective"] == pytest.approx(total.item(), rel=1e-12)
    assert out["q_bc"] == pytest.approx(bc.item() / n, rel=1e-12)
    # Lower than at the start (the previous X^PL, U^PL; the TO target) and than nearby points.
    with torch.no_grad():
        assert float(total) < float(F(v0["state_pl"], v0["action_pl"])[0])
        assert float(total) < float(F(b, Ub)[0])
        g = torch.Generator().manual_seed(11)
        for scale in (1e-4, 1e-2, 1e-1):
            dX = scale * torch.randn(X.shape, generator=g, dtype=X.dtype)
            dU = scale * torch.randn(U.shape, generator=g, dtype=U.dtype)
            assert float(total) < float(F(X + dX, U + dU)[0])


def test_gauss_newton_pl_update_equals_exact_newton_on_a_nonlinear_policy():
    """At ρx = 10 both solves reach ‖∇g‖ ≤ 1e-8(1 + ‖∇g(b)‖); since ∇²g ⪰ ρx I − (curvature)
    near the solution, their X^PL then agree to about 2·tol·(1 + ‖∇g(b)‖)/ρx: bound 1e-7,
    against a PL step of order 1. Gauss–Newton needs more (cheaper) iterations."""
    out, x = {}, {}
    for method in ("gauss_newton", "newton", "auto"):
        _, teacher = _teacher(rho_x=10.0, pl_method=method)  # the paper's w = 1/N
        v0 = _with_duals(teacher)
        out[method] = teacher.primal_pl_update(_tanh_mlp())
        x[method] = teacher.variables.select("state_pl", "action_pl").clone()
    assert out["gauss_newton"]["converged"] and out["newton"]["converged"]
    assert out["newton"]["iterations"] < out["gauss_newton"]["iterations"] < 50
    step = (x["newton"]["state_pl"] - v0["state_pl"]).abs().max()
    assert step > 0.5
    for key in ("state_pl", "action_pl"):
        torch.testing.assert_close(x["gauss_newton"][key], x["newton"][key], atol=1e-7, rtol=0)
        torch.testing.assert_close(x["auto"][key], x["newton"][key], atol=1e-7, rtol=0)
    assert out["gauss_newton"]["objective"] == pytest.approx(out["newton"]["objective"], rel=1e-12)


def test_gauss_newton_is_slow_where_the_bc_curvature_dominates():
    """The documented regime of ``pl_method="newton"``: at ρx = 1 (or w = 1) with large BC
    residuals Gauss–Newton converges only linearly and misses 1e-8 in 50 iterations; Newton
    does not."""
    res = {}
    for method in ("gauss_newton", "newton"):
        _, teacher = _teacher(rho_x=1.0, bc_scale="sum", pl_method=method)
        _with_duals(teacher)
        res[method] = teacher.primal_pl_update(_tanh_mlp())
    assert not res["gauss_newton"]["converged"] and res["gauss_newton"]["iterations"] == 50
    assert res["newton"]["converged"] and res["newton"]["iterations"] < 50
    assert res["gauss_newton"]["objective"] > res["newton"]["objective"]
    # auto: Gauss–Newton for 10 iterations, then Newton for the samples it left: converged too
    _, teacher = _teacher(rho_x=1.0, bc_scale="sum", pl_method="auto")
    _with_duals(teacher)
    auto = teacher.primal_pl_update(_tanh_mlp())
    assert auto["converged"] and 10 < auto["iterations"] < 50
    # a stationary point to the tolerance, below where Gauss–Newton alone stopped (g is not
    # convex here: from the Gauss–Newton iterate Newton may end in another local minimum)
    assert auto["objective"] < res["gauss_newton"]["objective"]
    assert auto["max_grad_norm"] < 1e-6


def test_pl_update_float32_policy_reaches_float32_precision():
    """A float32 policy: the solve stops at the policy's precision, close to the float64 one."""
    _, teacher = _teacher(bc_scale="sum", pl_method="newton")
    v0 = _with_duals(teacher)
    out32 = teacher.primal_pl_update(_tanh_mlp(dtype=torch.float32))
    x32 = teacher.variables["state_pl"].clone()
    teacher.variables = v0
    out64 = teacher.primal_pl_update(_tanh_mlp(dtype=torch.float64))
    assert out64["converged"]
    assert out32["iterations"] < teacher.pl_max_iterations and out32["max_grad_norm"] < 1e-4
    torch.testing.assert_close(x32, teacher.variables["state_pl"], atol=1e-5, rtol=0)


def test_arguments_and_policy_are_validated():
    with pytest.raises(ValueError, match=r"bc_scale.*'mean_trajectories'.*'sum'.*'mean'"):
        _teacher(bc_scale="mean")
    with pytest.raises(ValueError, match="pl_tolerance"):
        _teacher(pl_tolerance=-1e-3)
    for bad in (-1, 2.5):
        with pytest.raises(ValueError, match="pl_max_iterations"):
            _teacher(pl_max_iterations=bad)
    with pytest.raises(ValueError, match=r"pl_method must be one of \['auto', 'gauss_newton', "):
        _teacher(pl_method="sgd")
    for bad in ([1.0, 0.0], [[1.0, 2.0]], [1.0, float("nan")]):
        with pytest.raises(ValueError, match="action_weight must be None or a vector"):
            _teacher(action_weight=bad)
    _, teacher = _teacher(action_weight=[1.0, 2.0, 3.0])
    _with_duals(teacher)
    with pytest.raises(ValueError, match="action_weight has 3 entries but the actions have 2"):
        teacher.primal_pl_update(_linear_policy())
    _, teacher = _teacher()  # deprecated pl_steps / pl_lr are still accepted (and ignored)
    _with_duals(teacher)

    class NoParams(torch.nn.Module):
        def forward(self, obs):
            return 2 * obs[..., :2]

    with pytest.raises(ValueError, match="has none"):
        teacher.primal_pl_update(TensorDictModule(NoParams(), ["observation"], ["action"]))

    class NoGrad(torch.nn.Linear):
        def forward(self, obs):
            with torch.no_grad():
                return super().forward(obs)

    with pytest.raises(ValueError, match="differentiable"):
        teacher.primal_pl_update(TensorDictModule(NoGrad(6, 2), ["observation"], ["action"]))
    wrong = TensorDictModule(torch.nn.Linear(6, 3), ["observation"], ["action"])
    with pytest.raises(ValueError, match="shape"):
        teacher.primal_pl_update(wrong)


def test_demonstrations_and_resume():
    _, teacher = _teacher()
    out = teacher.primal_to_update()
    assert out["converged"].all()
    demos = teacher.demonstrations()
    assert demos.batch_size == torch.Size([6, T])
    validate_demonstrations(demos, obs_dim=6, action_dim=2, goal_dim=2)
    # First iteration: X_PL = X_TO, so observations are the TO states ⊕ goal.
    torch.testing.assert_close(
        demos["observation"][2, 3, :4], out["state"][2, 3].float(), rtol=0, atol=1e-6
    )
    torch.testing.assert_close(demos["action"], out["action"].float())
    assert demos["trajectory_id"][4].eq(4).all() and demos["time_index"][:, 7].eq(7).all()
    teacher.primal_pl_update(_linear_policy())
    teacher.dual_update()
    state = teacher.state_dict()
    _, other = _teacher()
    other.load_state_dict(state)
    for key in teacher.variables.keys():
        assert torch.equal(teacher.variables[key], other.variables[key])
    assert other.residuals() == teacher.residuals()
    a, b = teacher.primal_to_update(), other.primal_to_update()
    assert torch.equal(a["action"], b["action"])


def test_dual_residual_value_hand_computed():
    """dual = ρx·rms_i‖X^PL,new_i − X^PL,old_i‖ + ρu·rms_i‖U^PL,new_i − U^PL,old_i‖ (module
    docstring) with ρx = 2, ρu = 3, for a constant policy, whose PL update has the closed form
    X^PL = X^TO + λx, U^PL = (2wc + ρu(U^TO + λu)) / (2w + ρu); 0 before the first PL update;
    kept by the dual update and by a state_dict round trip."""
    rho_x, rho_u, w = 2.0, 3.0, 1 / 6
    _, teacher = _teacher(rho_x=rho_x, rho_u=rho_u)
    teacher.primal_to_update()
    assert teacher.residuals()["dual"] == 0.0
    v0 = _with_duals(teacher)
    g = torch.Generator().manual_seed(8)
    # per-trajectory scales make the RMS over trajectories differ from their mean
    scale = torch.arange(1.0, 7.0, dtype=torch.float64).view(6, 1, 1)
    v0["action_pl"] = v0["action_pl"] + scale * torch.randn(
        v0["action_pl"].shape, generator=g, dtype=torch.float64
    )
    teacher.variables = v0.clone()
    c = np.array([0.4, -0.7])

    class Const(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.c = torch.nn.Parameter(torch.tensor(c))

        def forward(self, obs):
            return self.c.expand(*obs.shape[:-1], 2) + 0 * obs[..., :2]

    teacher.primal_pl_update(TensorDictModule(Const(), ["observation"], ["action"]))
    x_to, lx = v0["state_to"].numpy(), v0["dual_state"].numpy()
    u_to, lu = v0["action_to"].numpy(), v0["dual_action"].numpy()
    x_new = x_to + lx
    u_new = (2 * w * c + rho_u * (u_to + lu)) / (2 * w + rho_u)
    dx = np.sqrt(np.mean([np.sum((x_new[i] - v0["state_pl"][i].numpy()) ** 2) for i in range(6)]))
    du = np.sqrt(np.mean([np.sum((u_new[i] - v0["action_pl"][i].numpy()) ** 2) for i in range(6)]))
    mean_du = np.mean([np.linalg.norm(u_new[i] - v0["action_pl"][i].numpy()) for i in range(6)])
    assert abs(du - mean_du) > 0.05 * du  # RMS and mean differ: the test tells them apart
    want = rho_x * dx + rho_u * du
    assert teacher.residuals()["dual"] == pytest.approx(want, rel=1e-10)
    teacher.dual_update()  # duals change, X^PL does not: the dual residual stays
    assert teacher.residuals()["dual"] == pytest.approx(want, rel=1e-10)
    _, other = _teacher(rho_x=rho_x, rho_u=rho_u)
    other.load_state_dict(teacher.state_dict())
    assert other.residuals()["dual"] == pytest.approx(want, rel=1e-10)


def test_multiple_shooting_teacher_starts_the_to_update_from_x_pl():
    """teacher.multiple_shooting: the recipe key reaches BoxDDP through make_solver, and the
    primal TO update passes X^PL as FDDP's initial state trajectory; on this convex problem
    (linear dynamics, box limits) it reaches the single-shooting optimum."""
    from torchrl_veronica.config import load_config
    from torchrl_veronica.teacher import make_solver

    cfg = load_config(None, ["teacher.multiple_shooting=true", "teacher.tolerance=1e-10"])
    task = ReachTask()
    task.control_low, task.control_high = task.dynamics.control_low, task.dynamics.control_high
    solver = make_solver(task, cfg.teacher)
    assert (
        solver.multiple_shooting
        and not make_solver(task, load_config(None).teacher).multiple_shooting
    )
    with pytest.raises(ValueError, match=r"teacher\.multiple_shooting"):
        load_config(None, ["teacher.multiple_shooting=3"])
    _, single = _teacher()
    _, fddp = _teacher()
    fddp.solver = solver
    solver.rho_x, solver.rho_u = fddp.rho_x, fddp.rho_u
    seen = []
    solve = solver.solve
    solver.solve = lambda *a, **kw: (seen.append(kw.get("x_init")), solve(*a, **kw))[1]
    policy = _linear_policy()
    for teacher in (single, fddp):
        teacher.primal_to_update()
        teacher.primal_pl_update(policy)
        teacher.dual_update()
    x_pl = fddp.variables.get("state_pl").clone()
    out_s, out_m = single.primal_to_update(), fddp.primal_to_update()
    assert seen[0] is None  # the first TO solve has no X^PL yet
    torch.testing.assert_close(seen[1], x_pl)
    gaps = x_pl[:, 1:] - task.dynamics.step(x_pl[:, :-1], out_s["action"])
    assert gaps.abs().max() > 1e-3  # X^PL is not a rollout: FDDP really starts gapped
    assert out_m["converged"].all() and (out_m["gap"] == 0).all()
    torch.testing.assert_close(out_m["cost"], out_s["cost"], rtol=1e-8, atol=0)
    torch.testing.assert_close(out_m["action"], out_s["action"], rtol=0, atol=1e-5)
