"""ADMMTeacher: residuals shrink under a fixed policy, the dual update is eq. dual_updates
(hand-computed numbers), the PL update matches its closed form, resume round-trips."""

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


def test_pl_update_matches_closed_form_for_constant_policy():
    _, teacher = _teacher(rho_x=2.0, rho_u=3.0, pl_steps=600, pl_lr=0.05)
    c = torch.tensor([0.4, -0.7])

    class Const(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.c = torch.nn.Parameter(c.clone())

        def forward(self, obs):
            return self.c.expand(*obs.shape[:-1], 2) + 0 * obs[..., :2]

    policy = TensorDictModule(Const(), in_keys=["observation"], out_keys=["action"])
    teacher.primal_to_update()
    v = teacher.variables
    v["dual_state"].normal_()
    v["dual_action"].normal_()
    x_to, u_to = v["state_to"].clone(), v["action_to"].clone()
    lx, lu = v["dual_state"].clone(), v["dual_action"].clone()
    teacher.primal_pl_update(policy)
    # argmin_U ||c − U||² + ρu/2 ||U_TO − U + λu||²  =  (2c + ρu (U_TO + λu)) / (2 + ρu)
    u_ref = (2 * c.double() + 3.0 * (u_to + lu)) / 5.0
    torch.testing.assert_close(v["action_pl"], u_ref, atol=2e-3, rtol=0)
    torch.testing.assert_close(v["state_pl"], x_to + lx, atol=2e-3, rtol=0)
    r = teacher.residuals()
    assert r["dual"] > 0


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
