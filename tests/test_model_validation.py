"""``admm.select: validation``: the closed-loop summary against a hand rollout and the starts'
own seed (the chain's choice: ``tests/test_pipeline_admm_stop.py``)."""

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_veronica.collectors import (
    model_rollout_summary,
    rollout_summary,
    validation_starts,
)
from torchrl_veronica.tasks import make_task
from torchrl_veronica.training import derive_seed


def _linear_policy(task, scale: float) -> TensorDictModule:
    lin = torch.nn.Linear(task.obs_dim, task.control_dim).to(task.dtype)
    with torch.no_grad():
        lin.weight.copy_(scale * torch.linspace(-1, 1, lin.weight.numel()).view_as(lin.weight))
        lin.bias.fill_(0.1)
    return TensorDictModule(lin, ["observation"], ["action"])


def _goal_state(name: str, task, goal: torch.Tensor) -> torch.Tensor:
    """The state the cost tracks, by the tasks' documented definitions (not their code): the
    arm at its goal joint angles at rest; the hopper standing at rest at its target x*."""
    if name == "hopper_hop":
        return torch.cat([goal, task.rest_state.to(goal).expand(goal.shape[0], 10)[:, 1:]], -1)
    return torch.cat([goal, torch.zeros_like(goal)], -1)  # kuka3: q = q_goal, q̇ = 0


def test_summary_equals_a_hand_rollout_in_the_model():
    """Σ_t x̂ᵀQx̂ + uᵀRu + x̂_Tᵀ Q_f x̂_T (x̂ = x − x_goal, the paper's eq. TO written out here
    from the task's weights), with u = clip(π(o_t)) and x_{t+1} = dynamics.step, by hand in a
    Python loop over time, against the batched TorchTaskEnv summary; also the hopper's
    upright / reached shares by their definitions (pitch within ±0.5 rad, base above 0.5 m;
    and within 5 cm of x*) on the hand final states."""
    for name, options in (("kuka3_reach", {"horizon": 12}), ("hopper_hop", {"horizon": 6})):
        task = make_task(name, **options)
        starts = validation_starts(task, 5, seed=3)
        policy = _linear_policy(task, 0.3)
        x, g = starts.get("state"), starts.get("goal")
        xg = _goal_state(name, task, g)
        Q, R, Qf = (w.to(x) for w in (task.Q, task.R, task.Qf))
        cost = torch.zeros(x.shape[0], dtype=torch.float64)
        with torch.no_grad():
            for _ in range(task.horizon):
                u = policy.module(torch.cat([x, g], -1))  # the observation: state ⊕ goal
                u = torch.minimum(torch.maximum(u, task.control_low), task.control_high)
                e = x - xg
                cost += (
                    torch.einsum("bi,ij,bj->b", e, Q, e) + torch.einsum("bi,ij,bj->b", u, R, u)
                ).double()
                x = task.dynamics.step(x, u)
            cost += torch.einsum("bi,ij,bj->b", x - xg, Qf, x - xg).double()
        assert float(cost.std()) > 1e-3 * float(cost.mean())  # the starts differ
        got = model_rollout_summary(task, policy, starts)
        assert got["cost_mean"] == pytest.approx(float(cost.mean()), rel=1e-5)
        assert got["cost_median"] == pytest.approx(float(cost.median()), rel=1e-5)
        assert got["task_error_mean"] == pytest.approx(
            float(task.task_error(x, g).mean()), rel=1e-5, abs=1e-9
        )
        if name == "hopper_hop":
            upright = (x[:, 2].abs() < 0.5) & (x[:, 1] > 0.5)
            reached = upright & ((x[:, 0] - g[:, 0]).abs() <= 0.05)
            assert got["upright_percent"] == pytest.approx(100 * float(upright.double().mean()))
            assert got["reached_percent"] == pytest.approx(100 * float(reached.double().mean()))
        else:
            assert "upright_percent" not in got


def test_validation_starts_are_their_own_draw():
    task = make_task("kuka3_reach")
    a, b = validation_starts(task, 8, seed=0), validation_starts(task, 8, seed=0)
    assert torch.equal(a.get("state"), b.get("state"))
    c = validation_starts(task, 8, seed=1)
    assert not torch.equal(a.get("state"), c.get("state"))
    train = task.sample(
        8,
        generator=torch.Generator().manual_seed(derive_seed(0, "train_initial_conditions")),
    )
    assert not torch.equal(a.get("state"), train.get("state"))
    with pytest.raises(ValueError, match=r"admm.validation_starts must be >= 1, got 0"):
        validation_starts(task, 0, seed=0)


def test_pybullet_summary_agrees_with_the_model_on_the_arm():
    """``where="pybullet"`` rolls out in PyBullet: on kuka3 (no contacts, the torch model
    verified against PyBullet's dynamics) its summary agrees with the model's to the
    model-vs-PyBullet tolerance, and it is not the model's own number (another simulator)."""
    task = make_task("kuka3_reach", horizon=20)
    starts = validation_starts(task, 4, seed=5)
    policy = _linear_policy(task, 0.3)
    model = rollout_summary(task, policy, starts, where="model")
    bullet = rollout_summary(task, policy, starts, where="pybullet")
    assert bullet["cost_mean"] == pytest.approx(model["cost_mean"], rel=1e-5)
    assert bullet["task_error_mean"] == pytest.approx(model["task_error_mean"], rel=1e-4, abs=1e-6)
    assert bullet["cost_mean"] != model["cost_mean"]


def test_unknown_validation_env_is_refused():
    task = make_task("kuka3_reach", horizon=4)
    starts = validation_starts(task, 2, seed=0)
    with pytest.raises(ValueError, match=r"admm.validation_env must be one of .*got 'mujoco'"):
        rollout_summary(task, _linear_policy(task, 0.1), starts, where="mujoco")
