"""``torchrl_veronica.load_policy``: the policy the run evaluated, and errors naming the problem."""

import shutil

import pytest
import torch
from tensordict import TensorDict

import torchrl_veronica
from torchrl_veronica import load_policy
from torchrl_veronica.config import dump_config, load_config
from torchrl_veronica.pipeline import load_policies
from torchrl_veronica.run import run_task


def _act(policy, obs):
    with torch.no_grad():
        return policy(TensorDict(observation=obs, batch_size=[obs.shape[0]]))["action"]


def test_is_public():
    assert torchrl_veronica.load_policy is load_policy
    assert "load_policy" in torchrl_veronica.__all__


def test_loaded_policy_replays_the_evaluated_rollout(tiny_run):
    """The evaluation recorded the actions each policy took along its undisturbed PyBullet
    rollout from held-out start ``plot_index``: the loaded policy gives exactly those actions
    from the recorded states; and it acts as ``pipeline.load_policies``' module."""
    cfg = load_config(tiny_run / "config.yaml")
    task = run_task(cfg)
    ev = cfg.evaluation
    starts = task.sample(
        ev.num_initial_conditions, generator=torch.Generator().manual_seed(ev.seed)
    )
    goal = starts["goal"][ev.plot_index]
    traces = torch.load(tiny_run / "evaluation.pt", weights_only=True)["traces"]
    everything = load_policies(tiny_run)
    actions = {}
    for variant in ("none", "stackelberg"):
        policy = load_policy(tiny_run, variant)
        assert not policy.training
        x = traces[variant]["state"][:-1].to(task.dtype)
        obs = task.observation(x, goal.expand(x.shape[0], -1))
        actions[variant] = _act(policy, obs)
        torch.testing.assert_close(actions[variant], traces[variant]["action"], rtol=0, atol=0)
        torch.testing.assert_close(actions[variant], _act(everything[variant], obs))
    assert not torch.allclose(actions["none"], actions["stackelberg"])  # two different policies


def test_errors_name_the_problem(tiny_run, tmp_path):
    with pytest.raises(FileNotFoundError, match="no run folder"):
        load_policy(tmp_path / "missing", "none")
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        load_policy(tmp_path, "none")
    with pytest.raises(
        ValueError, match=r"unknown variant 'adversarial'.*\['none', 'stackelberg'\]"
    ):
        load_policy(tiny_run, "adversarial")
    with pytest.raises(ValueError, match=r"seed 3 was not trained.*\[0\]"):
        load_policy(tiny_run, "none", seed=3)
    unfinished = tmp_path / "unfinished"
    shutil.copytree(tiny_run, unfinished)
    (unfinished / "checkpoints" / "stackelberg" / "final.pt").unlink()
    with pytest.raises(
        FileNotFoundError, match=r"unfinished.*'stackelberg'.*finished variants: \['none'\]"
    ):
        load_policy(unfinished, "stackelberg")
    assert load_policy(unfinished, "none", seed=0) is not None  # the finished one still loads


def test_multi_seed_run_needs_a_seed(tiny_run, tmp_path):
    """A ``seeds: [0, 1]`` run folder: ``seed=`` picks ``RUN/seed<k>/``; without it, or with an
    untrained seed, the error lists the seeds; an unstarted seed is unfinished."""
    run = tmp_path / "seeds"
    shutil.copytree(tiny_run, run / "seed0")
    dump_config(load_config(tiny_run / "config.yaml", ["seeds=[0, 1]"]), run / "config.yaml")
    with pytest.raises(ValueError, match=r"multi-seed run: pass seed= one of \[0, 1\]"):
        load_policy(run, "none")
    with pytest.raises(ValueError, match=r"seed 2 was not trained.*\[0, 1\]"):
        load_policy(run, "none", seed=2)
    with pytest.raises(FileNotFoundError, match="seed 1 of this run is unfinished"):
        load_policy(run, "none", seed=1)
    obs = torch.randn(7, run_task(load_config(tiny_run / "config.yaml")).obs_dim)
    want = _act(load_policy(tiny_run, "none"), obs)
    torch.testing.assert_close(_act(load_policy(run, "none", seed=0), obs), want, rtol=0, atol=0)
