"""SensorNoise / TransitionNoise: bounded by ζ, uniform, seeded, only on measured entries, and
transition noise really moves the simulator (checked through PyBullet's own joint states)."""

from __future__ import annotations

import pybullet as p
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_veronica.envs import BulletTaskEnv, SensorNoise, TorchTaskEnv, TransitionNoise
from torchrl_veronica.tasks import make_task


@pytest.fixture(scope="module")
def pick_place():
    task = make_task("kuka_pick_place")
    task.dynamics.double()
    return task


def _rollout(env, steps, g):
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = torch.rand(td["state"].shape[0], 3, generator=g, dtype=torch.float64) - 0.5
        td = env.step(td)
        out.append(td.clone())
        td = step_mdp(td)
    return torch.stack(out, 1)


def test_sensor_noise_bounded_uniform_measured_only_and_seeded(pick_place):
    task, zeta = pick_place, 0.05

    def run(seed):
        env = TransformedEnv(TorchTaskEnv(task, 64, seed=0), SensorNoise(zeta, seed=seed))
        return _rollout(env, 5, torch.Generator().manual_seed(0))

    a, b, c = run(1), run(1), run(2)
    for roll in (a["next"],):
        clean = task.observation(roll["state"], roll["goal"])
        delta = roll["observation"] - clean
        assert float(delta[..., :6].abs().max()) <= zeta
        assert float(delta[..., 6:].abs().max()) == 0.0  # goal and grasp flag untouched
        # uniform on [-ζ, ζ]: E|δ| = ζ/2, E δ = 0, and the whole ball is used
        assert float(delta[..., :6].abs().mean()) == pytest.approx(zeta / 2, rel=0.05)
        assert abs(float(delta[..., :6].mean())) < 0.02 * zeta
        assert float(delta[..., :6].abs().max()) > 0.99 * zeta
    torch.testing.assert_close(a["observation"], b["observation"], rtol=0, atol=0)
    assert not torch.equal(a["observation"], c["observation"])
    # the true state evolves as without noise (only what the policy sees is disturbed)
    clean_env = TorchTaskEnv(task, 64, seed=0)
    ref = _rollout(clean_env, 5, torch.Generator().manual_seed(0))
    torch.testing.assert_close(a["next", "state"], ref["next", "state"], rtol=0, atol=0)
    # the reset observation is noisy too
    reset_delta = a["observation"][:, 0] - task.observation(a["state"][:, 0], a["goal"][:, 0])
    assert 0 < float(reset_delta[:, :6].abs().max()) <= zeta


def test_transition_noise_bounded_flags_untouched_and_seeded(pick_place):
    task, zeta = pick_place, 0.01

    def run(seed):
        env = TransformedEnv(TorchTaskEnv(task, 32, seed=0), TransitionNoise(zeta, seed=seed))
        return _rollout(env, 4, torch.Generator().manual_seed(0))

    a, b, c = run(3), run(3), run(4)
    pred = task.dynamics.step(a["state"], a["action"])  # noiseless transition from x_t
    delta = a["next", "state"] - pred
    assert float(delta[..., :6].abs().max()) <= zeta + 1e-12
    assert float(delta[..., :6].abs().max()) > 0.9 * zeta
    assert float(delta[..., :6].abs().mean()) == pytest.approx(zeta / 2, rel=0.1)
    assert float(delta[..., 6].abs().max()) == 0.0
    # the perturbed state is what the next step starts from
    torch.testing.assert_close(a["next", "state"][:, :-1], a["state"][:, 1:], rtol=0, atol=0)
    torch.testing.assert_close(
        a["next", "observation"], task.observation(a["next", "state"], a["next", "goal"])
    )
    torch.testing.assert_close(a["next", "state"], b["next", "state"], rtol=0, atol=0)
    assert not torch.equal(a["next", "state"], c["next", "state"])


def test_transition_noise_moves_the_pybullet_state():
    task = make_task("kuka3_reach")
    task.dynamics.double()
    base = BulletTaskEnv(task, 2, seed=0)
    env = TransformedEnv(base, TransitionNoise(0.02, seed=0))
    td = env.reset()
    z = torch.zeros(2, 3, dtype=torch.float64)
    for _ in range(3):
        x = td["state"]
        td["action"] = task.dynamics.model.inverse_dynamics(x[:, :3], z, z)
        td = env.step(td)
        nxt = td["next", "state"]
        # PyBullet's own joint states are the perturbed state ...
        for k, body in enumerate(base._bodies):
            js = p.getJointStates(
                body, list(task.bullet.joint_indices), physicsClientId=base._client
            )
            sim = torch.tensor([s[0] for s in js] + [s[1] for s in js], dtype=torch.float64)
            torch.testing.assert_close(sim, nxt[k], rtol=0, atol=1e-12)
        # ... which differs from the noiseless transition by at most ζ, and not by nothing
        delta = nxt - task.dynamics.step(x, td["action"])
        assert 1e-4 < float(delta.abs().max()) <= 0.02 + 1e-9
        td = step_mdp(td)
    base.close()


@pytest.mark.parametrize("order", ["sensor_first", "transition_first"])
def test_both_noises_compose_in_any_order(pick_place, order):
    task = pick_place
    ts = [SensorNoise(0.05, seed=0), TransitionNoise(0.01, seed=1)]
    if order == "transition_first":
        ts = ts[::-1]
    env = TransformedEnv(TorchTaskEnv(task, 8, seed=0), Compose(*ts))
    check_env_specs(env, seed=0)
    roll = _rollout(env, 3, torch.Generator().manual_seed(0))["next"]
    delta = roll["observation"] - task.observation(roll["state"], roll["goal"])
    assert 0 < float(delta[..., :6].abs().max()) <= 0.05 + 1e-9
    assert float(delta[..., 6:].abs().max()) == 0.0


def test_noise_bad_input():
    with pytest.raises(ValueError, match="zeta"):
        SensorNoise(-0.1)
    with pytest.raises(ValueError, match="zeta"):
        TransitionNoise(-1e-3)
    with pytest.raises(ValueError, match="zeta"):
        SensorNoise(float("nan"))
    with pytest.raises(ValueError, match="TorchTaskEnv or BulletTaskEnv"):
        SensorNoise(0.1).mask  # noqa: B018 - not attached to an env
    noise = SensorNoise(0.1, mask=torch.tensor([True, False]))
    out = noise._apply_transform(torch.zeros(3, 2))
    assert float(out[:, 1].abs().max()) == 0.0 and float(out[:, 0].abs().max()) > 0
    with pytest.raises(ValueError, match="mask has 2 entries"):
        noise._apply_transform(torch.zeros(3, 4))
    env = TransformedEnv(TorchTaskEnv(make_task("cartpole_swingup"), 2), SensorNoise(0.0))
    td = env.reset()
    torch.testing.assert_close(td["observation"], td["state"])  # ζ = 0: no noise


@pytest.mark.parametrize("seeded", [True, False])
def test_a_share_of_the_batch_gets_the_whole_batchs_noise_rows(pick_place, seeded):
    """Envs over rows [2, 5) and [5, 8) of 8 rollouts (``share``) see the noise that rows
    2..7 see in one env of 8, with a private seed or torch's global RNG."""
    task = pick_place
    init = task.sample(8, generator=torch.Generator().manual_seed(1)).apply(lambda t: t.double())
    actions = torch.rand(8, 4, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)

    def run(rows, share):
        ts = [
            SensorNoise(0.05, seed=0 if seeded else None, share=share),
            TransitionNoise(0.01, seed=1 if seeded else None, share=share),
        ]
        env = TransformedEnv(TorchTaskEnv(task, rows.stop - rows.start), Compose(*ts))
        torch.manual_seed(5)
        td = env.reset(init[rows].clone())
        out = []
        for t in range(actions.shape[1]):
            td["action"] = actions[rows, t]
            td = env.step(td)
            out.append(td.clone())
            td = step_mdp(td)
        return torch.stack(out, 1)

    whole = run(slice(0, 8), None)
    parts = [run(slice(2, 5), (2, 5, 8)), run(slice(5, 8), (5, 8, 8))]
    for key in ("observation", "state"):
        got = torch.cat([p["next", key] for p in parts], 0)
        # the draws are the same; the batched float64 dynamics round differently per batch size
        # (~1e-15), far below the 1e-2 noise a wrong row would leave
        torch.testing.assert_close(got, whole["next", key][2:], rtol=0, atol=1e-12)
    noisy = whole["next", "observation"] - task.observation(
        whole["next", "state"], whole["next", "goal"]
    )
    assert float(noisy.abs().max()) > 0  # the sensor noise is there to be compared
    with pytest.raises(ValueError, match=r"share must be None or \(start, stop, total\)"):
        SensorNoise(0.1, share=(3, 2, 8))
    with pytest.raises(ValueError, match=r"share .* has 3 rows"):
        run(slice(0, 2), (2, 5, 8))
