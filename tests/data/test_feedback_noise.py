"""``FeedbackNoise`` against hand-computed values: the label is ``clamp(u + K δ)`` for the very
``δ`` the observation moved by, the clean rows stay as stored, flags are never perturbed, and
the pipeline's update trains on such minibatches."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica.data import DemonstrationBuffer, FeedbackNoise, perturbed_state_mask
from torchrl_veronica.tasks import make_task


def _batch(task, n, gen):
    nx, nu = task.state_dim, task.control_dim
    dt = task.dtype
    state = torch.randn(n, nx, generator=gen, dtype=dt)
    goal = torch.randn(n, task.goal_dim, generator=gen, dtype=dt)
    return TensorDict(
        {
            "state": state,
            "goal": goal,
            "observation": task.observation(state, goal),
            "action": torch.randn(n, nu, generator=gen, dtype=dt),
            "feedback_gain": torch.randn(n, nu, nx, generator=gen, dtype=dt),
        },
        [n],
    )


def test_label_is_the_local_feedback_of_the_perturbation_it_observes():
    task = make_task("kuka3_reach")
    gen = torch.Generator().manual_seed(0)
    td = _batch(task, 10, gen)
    std = torch.linspace(0.01, 0.06, task.state_dim, dtype=task.dtype)
    noise = FeedbackNoise(task, std, fraction=0.3)
    torch.manual_seed(1)
    out = noise(td.clone())
    m = 3  # ceil(0.3 * 10)
    obs = out["observation"]
    delta = obs[:m, : task.state_dim] - td["state"][:m]  # kuka: observation = [q, qd, goal]
    assert delta.abs().min() > 0
    torch.testing.assert_close(obs[:m, task.state_dim :], td["goal"][:m])
    want = td["action"][:m] + (td["feedback_gain"][:m] @ delta.unsqueeze(-1)).squeeze(-1)
    want = torch.clamp(want, task.control_low, task.control_high)
    torch.testing.assert_close(out["action"][:m], want, rtol=1e-5, atol=1e-5)  # float32 task
    torch.testing.assert_close(out["observation"][m:], td["observation"][m:], rtol=0, atol=0)
    torch.testing.assert_close(out["action"][m:], td["action"][m:], rtol=0, atol=0)
    # the draws are N(0, std²) per entry: 10000 of them
    big = _batch(task, 10000, gen)
    torch.manual_seed(2)
    d = FeedbackNoise(task, std, fraction=1.0)(big.clone())["observation"][:, : task.state_dim]
    torch.testing.assert_close((d - big["state"]).std(0), std, rtol=0.05, atol=0)


def test_labels_respect_the_torque_limits():
    task = make_task("kuka3_reach")
    td = _batch(task, 64, torch.Generator().manual_seed(3))
    td["feedback_gain"] = td["feedback_gain"] * 1e6
    out = FeedbackNoise(task, torch.full((6,), 0.1, dtype=task.dtype), fraction=1.0)(td.clone())
    assert bool(
        (out["action"] <= task.control_high).all() & (out["action"] >= task.control_low).all()
    )
    assert bool((out["action"].abs() == task.control_high).any())


def test_the_grasp_flag_is_never_perturbed():
    task = make_task("kuka_pick_place")
    mask = perturbed_state_mask(task)
    flag = task.bullet.flag_index
    assert not bool(mask[flag]) and int(mask.sum()) == task.state_dim - 1


def test_bad_settings_and_missing_gains_are_named():
    task = make_task("cartpole_swingup")
    with pytest.raises(ValueError, match="std must be 4 finite non-negative numbers"):
        FeedbackNoise(task, torch.full((3,), 0.1))
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\], got 0.0"):
        FeedbackNoise(task, torch.zeros(4), fraction=0.0)
    td = _batch(task, 4, torch.Generator().manual_seed(0)).exclude("feedback_gain")
    with pytest.raises(KeyError, match="feedback_gain"):
        FeedbackNoise(task, torch.zeros(4, dtype=task.dtype))(td)


def test_the_buffer_applies_it_to_every_minibatch_and_keeps_its_samples():
    task = make_task("cartpole_swingup")
    n = 40
    td = _batch(task, n, torch.Generator().manual_seed(4))
    td["trajectory_id"] = torch.arange(n)
    td["time_index"] = torch.zeros(n, dtype=torch.long)
    td["cost"] = torch.zeros(n, dtype=task.dtype)
    noise = FeedbackNoise(task, torch.full((4,), 0.5, dtype=task.dtype), fraction=0.5)
    buf = DemonstrationBuffer(batch_size=8, transform=noise)
    buf.extend(td)
    moved = 0
    for batch in buf.epoch(torch.Generator().manual_seed(0)):
        moved += int((batch["observation"] != batch["state"]).any(-1).sum())
    assert moved == 5 * 4  # ceil(0.5 * 8) rows of each of the 5 minibatches
    torch.testing.assert_close(buf.as_tensordict()["observation"], td["observation"])


def test_the_pipeline_names_demonstrations_whose_gains_failed(monkeypatch, capsys):
    """``with_feedback_noise`` stores the gains it got and logs how many backward passes failed
    (a stand-in gain function: one of three trajectories fails)."""
    import torchrl_veronica.teacher as teacher
    from torchrl_veronica.config import load_config
    from torchrl_veronica.run.builders import with_feedback_noise

    recipe = Path(__file__).resolve().parents[2] / "recipes" / "quick.yaml"
    cfg = load_config(recipe, ["learner.feedback_noise=0.1"])
    task = make_task(cfg.task.name, **cfg.task.options)
    n, T, nx, nu = 3, 4, task.state_dim, task.control_dim
    gen = torch.Generator().manual_seed(0)
    state = torch.randn(n, T, nx, generator=gen, dtype=task.dtype)
    goal = torch.randn(n, 1, task.goal_dim, generator=gen, dtype=task.dtype).expand(n, T, -1)
    demos = TensorDict(
        {"state": state, "goal": goal, "action": torch.zeros(n, T, nu, dtype=task.dtype)}, [n, T]
    )
    gains = torch.randn(n, T, nu, nx, generator=gen, dtype=task.dtype)
    gains[1] = 0.0
    ok = torch.tensor([True, False, True])
    monkeypatch.setattr(teacher, "local_feedback_gains", lambda *a, **k: (gains, ok))
    out, transform = with_feedback_noise(cfg, task, demos)
    assert torch.equal(out["feedback_gain"], gains) and isinstance(transform, FeedbackNoise)
    assert "the backward pass failed on 1 of 3 demonstrations" in capsys.readouterr().err
    ok[1] = True
    with_feedback_noise(cfg, task, demos)
    assert "failed" not in capsys.readouterr().err
