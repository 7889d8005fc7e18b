"""PPO baseline: episode-end semantics against the task's cost, the deterministic policy against
TorchRL's TanhNormal mode, learning on an easy task, resume, and the pipeline's PPO column."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tiny_recipe import tiny_overrides, train_in_process
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_veronica.config import load_config
from torchrl_veronica.envs import TorchTaskEnv
from torchrl_veronica.tasks import make_task
from torchrl_veronica.training import KILL_AFTER_BATCHES_ENV
from torchrl_veronica.training.ppo import PPOTrainer, TerminalCostReward, make_ppo_policy

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "quick.yaml"


def _task(horizon=15):
    return make_task("kuka3_reach", horizon=horizon, position_weight=100.0)


def test_episode_return_is_minus_the_cumulative_cost_and_ends_terminated():
    """γ = 1: the summed rewards of one episode equal −(Σ_t ℓ(x_t, u_t) + ℓ_f(x_T)) computed
    here from the visited states with the cost's closed form x̂ᵀQx̂ + uᵀRu, x̂ᵀQf x̂."""
    task = _task(horizon=7)
    env = TransformedEnv(
        TorchTaskEnv(task, 5, seed=3),
        TerminalCostReward(task, terminal_cost=True, divergence_cost=1e7, bound=1e3),
    )
    gen = torch.Generator().manual_seed(0)
    actions = 20.0 * torch.randn(5, 7, 3, generator=gen)
    t = {"i": 0}

    def policy(td):
        td.set("action", actions[:, t["i"]])
        t["i"] += 1
        return td

    traj = env.rollout(7, policy, break_when_any_done=False)
    states = torch.cat([traj["state"][:, :1], traj["next", "state"]], 1).double()
    goal = task.goal_state(traj["goal"][:, 0]).double().unsqueeze(1)
    dx = states - goal
    Q, R, Qf = task.Q.double(), task.R.double(), task.Qf.double()
    u = actions.double()
    stage = torch.einsum("bti,ij,btj->b", dx[:, :-1], Q, dx[:, :-1])
    stage = stage + torch.einsum("bti,ij,btj->b", u, R, u)
    final = torch.einsum("bi,ij,bj->b", dx[:, -1], Qf, dx[:, -1])
    ret = traj["next", "reward"].double().sum((1, 2))
    torch.testing.assert_close(ret, -(stage + final), rtol=1e-4, atol=1e-3)
    terminated = traj["next", "terminated"].squeeze(-1)
    assert terminated[:, -1].all() and not terminated[:, :-1].any()


def test_a_diverging_step_terminates_with_the_divergence_cost_and_no_nan():
    task = _task()
    env = TransformedEnv(
        TorchTaskEnv(task, 3, seed=0),
        TerminalCostReward(task, terminal_cost=True, divergence_cost=123.0, bound=10.0),
    )
    td = env.reset()
    state = td["state"].clone()
    state[1, 3:] = 50.0  # joint speeds beyond the bound after one step
    td.set("state", state)
    td.set("action", torch.zeros(3, 3))
    out = env.step(td)["next"]
    assert out["terminated"].squeeze(-1).tolist() == [False, True, False]
    assert out["done"].squeeze(-1).tolist() == [False, True, False]
    assert out["reward"][1].item() == -123.0 and out["reward"][0].item() > -123.0
    assert torch.isfinite(out["observation"]).all() and (out["state"][1] == 0).all()


def test_deterministic_policy_is_the_actor_mode_in_the_control_box():
    """The evaluation policy equals TorchRL's deterministic TanhNormal sample, c + h·tanh(μ)."""
    task = _task()
    trainer = PPOTrainer(task, frames=16 * 15, num_envs=16, minibatch_size=240, seed=0)
    with torch.no_grad():
        for p in trainer.policy.parameters():  # move away from the ~0 initial mean
            p.add_(0.2 * torch.randn_like(p))
    obs = 2.0 * torch.randn(64, task.obs_dim)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        a = trainer.actor(TensorDict(observation=obs, batch_size=[64]))["action"]
        b = trainer.policy(TensorDict(observation=obs, batch_size=[64]))["action"]
        loc = trainer.policy.module[0](obs)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(b, 300.0 * torch.tanh(loc))
    assert 30.0 < b.abs().max() <= 300.0
    # the saved state_dict rebuilds the same policy
    again = make_ppo_policy(task)
    again.load_state_dict(trainer.policy.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(again(TensorDict(observation=obs, batch_size=[64]))["action"], b)


def _deterministic_cost(task, policy, n=32):
    init = task.sample(n, generator=torch.Generator().manual_seed(1234))
    env = TorchTaskEnv(task, n)
    with torch.no_grad():
        td = env.rollout(
            task.horizon,
            policy,
            tensordict=env.reset(init.clone()),
            auto_reset=False,
            break_when_any_done=False,
        )
    final = td["next", "state"][:, -1]
    return float(
        (-td["next", "reward"].sum((1, 2)) + task.terminal_cost(final, init["goal"])).mean()
    )


def _one_batch(trainer):
    from torchrl.collectors import Collector

    collector = Collector(
        trainer._make_env(),
        trainer.actor,
        frames_per_batch=trainer.frames_per_batch,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    batch = collector.rollout()
    collector.shutdown()
    return batch


def test_one_update_follows_the_advantages_computed_by_hand():
    """GAE by hand (δ_t = r_t + γ V(s_{t+1})(1 − terminated_t) − V(s_t), A_t = δ_t +
    γλ(1 − done_t) A_{t+1}: no bootstrap past the horizon) equals the trainer's advantages;
    one PPO update then raises log π(a|s) where A > 0, lowers it where A < 0, and raises the
    clipped surrogate objective."""
    task = _task(horizon=20)
    trainer = PPOTrainer(
        task,
        frames=640,
        num_envs=32,
        epochs=8,
        minibatch_size=160,
        lr=1e-3,
        seed=2,
        normalize_observations=False,  # else the statistics update moves the policy too
    )
    torch.manual_seed(0)
    batch = _one_batch(trainer)
    old_logp = batch["action_log_prob"].clone()
    trainer._update(batch, 0)  # scales the rewards and computes the advantages in place
    gamma, lmbda = 0.99, 0.95  # the trainer's defaults
    r = batch["next", "reward"].squeeze(-1).double()
    assert batch["next", "terminated"][:, -1].all() and batch["next", "done"][:, -1].all()
    v, v_next = batch["state_value"].squeeze(-1).double(), batch["next", "state_value"]
    v_next = v_next.squeeze(-1).double()
    term = batch["next", "terminated"].squeeze(-1).double()
    done = batch["next", "done"].squeeze(-1).double()
    adv = torch.zeros_like(r)
    a_next = torch.zeros_like(r[:, 0])
    for t in range(r.shape[1] - 1, -1, -1):
        delta = r[:, t] + gamma * v_next[:, t] * (1 - term[:, t]) - v[:, t]
        a_next = delta + gamma * lmbda * (1 - done[:, t]) * a_next
        adv[:, t] = a_next
    torch.testing.assert_close(batch["advantage"].squeeze(-1).double(), adv, rtol=1e-4, atol=1e-4)
    with torch.no_grad():
        new_logp = trainer.actor.get_dist(batch.clone()).log_prob(batch["action"])
    moved = (new_logp - old_logp).double()
    a = adv.reshape(moved.shape)
    assert moved[a > 0].mean() > 0 > moved[a < 0].mean()
    # the clipped surrogate (by hand, ε = 0.2, normalized advantages) rose from its value 0 at
    # the collecting policy
    ratio, an = moved.exp(), (a - a.mean()) / a.std()
    surrogate = torch.minimum(ratio * an, ratio.clamp(0.8, 1.2) * an).mean()
    assert surrogate > 0.005 and moved.abs().mean() > 1e-3, (surrogate, moved.abs().mean())


@pytest.mark.slow  # 7-10 s: CI (VERONICA_SLOW=1); the README suite stays under 2 min
def test_ppo_lowers_the_cost_of_its_deterministic_policy_on_short_kuka3_reaching():
    """10 batches of 64 × 20 frames: the mean cost of the deterministic policy over 32 fixed
    starts (torch model) drops by more than a quarter. Measured (seed 0): 3.75e4 → 2.35e4
    (seeds 1, 2: 0.78 and 0.57 of the start; 20 batches: 0.47, 0.65, 0.44), 4 s on a loaded
    2-core CPU."""
    task = _task(horizon=20)
    trainer = PPOTrainer(
        task, frames=10 * 64 * 20, num_envs=64, seed=0, lr=1e-3, epochs=10, minibatch_size=128
    )
    before = _deterministic_cost(task, trainer.policy)
    out = trainer.fit()
    after = _deterministic_cost(task, trainer.policy)
    assert out["env_steps"] == 10 * 64 * 20 and len(out["history"]) == 10
    assert after < 0.75 * before, (before, after)


def test_resumed_training_equals_uninterrupted(tmp_path):
    task = _task(horizon=10)
    kw = {"num_envs": 8, "minibatch_size": 40, "epochs": 2, "seed": 5}
    full = PPOTrainer(task, frames=4 * 80, **kw).fit()
    ckpt = tmp_path / "ppo.pt"
    PPOTrainer(task, frames=2 * 80, checkpoint_path=ckpt, **kw).fit()  # "killed" after 2 batches
    assert torch.load(ckpt, weights_only=False)["batches_done"] == 2
    resumed = PPOTrainer(task, frames=4 * 80, checkpoint_path=ckpt, **kw).fit()
    assert resumed["history"] == full["history"]
    for k, v in full["policy"].items():
        assert torch.equal(v, resumed["policy"][k]), k


def test_settings_errors_name_the_key():
    task = _task()
    with pytest.raises(ValueError, match=r"ppo.frames_per_batch must be a multiple of .* 240"):
        PPOTrainer(task, frames=10_000, num_envs=16, frames_per_batch=250)
    with pytest.raises(ValueError, match=r"ppo.frames must be >= frames_per_batch = 240"):
        PPOTrainer(task, frames=100, num_envs=16)
    with pytest.raises(ValueError, match=r"ppo.minibatch_size must be in \[1, frames_per_batch"):
        PPOTrainer(task, frames=240, num_envs=16, minibatch_size=512)
    with pytest.raises(ValueError, match=r"ppo\.clip_epsilon"):
        load_config({"ppo": {"clip_epsilon": 1.5}})
    with pytest.raises(ValueError, match=r"unknown key .ppo\.frame."):
        load_config({"ppo": {"frame": 10}})
    with pytest.raises(ValueError, match=r"loss\.variants\[0\] must be one of .*'ppo'"):
        load_config({"loss": {"variants": ["ppo2"]}})


# ------------------------------------------------------------------ through the pipeline
# 4 problems x 15 steps; 'none' takes 32 optimisation steps (see test_pipeline.py); PPO: 10
# batches of 16 envs x 15 steps = 2400 frames, 2 epochs x 4 minibatches = 8 steps per batch.
TINY = tiny_overrides(
    {"loss.variants": "[none, ppo]", "evaluation.conditions": "[undisturbed, model_mismatch]"},
    extra=["ppo.frames=2400", "ppo.num_envs=16", "ppo.minibatch_size=60", "ppo.epochs=2"],
)


def _train(run_dir, *extra, env=None):
    cmd = [sys.executable, "-m", "torchrl_veronica.cli", "train", str(RECIPE)]
    cmd += ["--run-dir", str(run_dir), *TINY, *extra]
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if not env:
        full_env.pop(KILL_AFTER_BATCHES_ENV, None)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=full_env, cwd=ROOT)


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """`veronica train` of :data:`TINY`, in this process (the slow kill/resume test below checks
    its own processes' run against this one, bit for bit)."""
    run_dir = tmp_path_factory.mktemp("runs") / "ppo"
    train_in_process(run_dir, RECIPE, TINY)
    return run_dir


def test_pipeline_reports_ppo_beside_the_admm_variant(ppo_run):
    d = ppo_run
    report = json.loads((d / "report.json").read_text())
    assert report["variants"] == ["none", "ppo"]
    ev = torch.load(d / "evaluation.pt", weights_only=False)
    for cond in ("undisturbed", "model_mismatch"):
        got = report["results"][cond]["ppo"]
        want = ev["rollouts"][cond]["ppo"]["task_error"]
        assert got["task_error"]["mean"] == pytest.approx(want.mean().item())
        assert got["num_rollouts"] == 4
    assert report["training"]["ppo"] == {"env_steps": 2400, "model_steps": 2400}
    assert report["training"]["none"]["model_steps"] > 0
    assert report["training"]["teacher"]["model_steps"] >= 4 * 15 * 2  # >= 1 rollout/iteration
    md = (d / "report.md").read_text()
    assert "| | No perturbation | PPO |" in md
    ppo_row = next(line for line in md.splitlines() if line.startswith("| PPO |"))
    assert [c.strip() for c in ppo_row.strip("|").split("|")][1:] == ["2,400", "2,400"]
    cost_md = (d / "training_cost.md").read_text()
    ppo_row = next(line for line in cost_md.splitlines() if line.startswith("| PPO |"))
    cells = [c.strip() for c in ppo_row.strip("|").split("|")]
    assert cells[2:] == ["2,400", "2,400"] and float(cells[1]) > 0
    lines = [json.loads(x) for x in (d / "metrics.jsonl").read_text().splitlines()]
    ppo = [r for r in lines if r["variant"] == "ppo"]
    assert [r["batch"] for r in ppo] == list(range(1, 11))
    assert [r["frames"] for r in ppo] == [240 * k for k in range(1, 11)]
    assert "ppo" not in report["admm"]  # no ADMM, no Q_BC
    pngs = sorted(p.name for p in (d / "plots").glob("*.png"))
    assert pngs == ["controls.png", "cost_percentiles.png", "ppo_training.png", "q_bc.png"]
    # the evaluated policy is the saved one: its first undisturbed action replays
    from torchrl_veronica.pipeline import load_policies

    cfg = load_config(d / "config.yaml")
    task = _task(horizon=15)
    init = task.sample(4, generator=torch.Generator().manual_seed(cfg.evaluation.seed))
    trace = ev["traces"]["ppo"]
    obs = task.observation(trace["state"][:1].to(task.dtype), init["goal"][:1])
    with torch.no_grad():
        a = load_policies(d)["ppo"](TensorDict(observation=obs, batch_size=[1]))["action"]
    torch.testing.assert_close(a[0], trace["action"][0].to(a))


@pytest.mark.slow
def test_pipeline_killed_in_ppo_resumes_to_the_same_policy_and_report(ppo_run, tmp_path):
    run = tmp_path / "killed"
    # 'none' takes 32 steps; PPO 8 per batch: die in batch 4 (steps 57-64)
    out = _train(run, env={KILL_AFTER_BATCHES_ENV: str(32 + 3 * 8 + 4)})
    assert out.returncode == -signal.SIGKILL, out.stderr[-3000:]
    ckpt = torch.load(run / "checkpoints" / "ppo" / "trainer.pt", weights_only=False)
    assert ckpt["batches_done"] == 3
    out = _train(run, "--resume")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "none: ADMM iteration" not in out.stderr
    a = torch.load(ppo_run / "checkpoints" / "ppo" / "final.pt", weights_only=False)
    b = torch.load(run / "checkpoints" / "ppo" / "final.pt", weights_only=False)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    assert a["history"] == b["history"]
    assert (run / "metrics.jsonl").read_text() == (ppo_run / "metrics.jsonl").read_text()
    assert (run / "report.json").read_text() == (ppo_run / "report.json").read_text()
