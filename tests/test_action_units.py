"""``loss.action_units``: the recipe key reaches every loss and the primal PL update.

With ``standardized`` the losses carry the normalized policy's output scale ``s`` (its
``Destandardize``) and the ADMM teacher weighs the PL update's BC term by ``1/s²``; with
``raw`` neither does. Checked on a kuka3 policy built as the pipeline builds it."""

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica.config import load_config
from torchrl_veronica.pipeline import (
    action_scale,
    bc_rmse_per_action,
    build_policy,
    make_loss,
    normalization_stats,
)
from torchrl_veronica.tasks import make_task


def _setup(units):
    cfg = load_config(
        {"task": {"name": "kuka3_reach", "options": {"horizon": 20}}},
        [f"loss.action_units={units}", "policy.hidden=[8]", "policy.normalize=true"],
    )
    task = make_task("kuka3_reach", horizon=20)
    g = torch.Generator().manual_seed(0)
    demos = TensorDict(
        observation=torch.randn(4, 20, task.obs_dim, generator=g),
        action=torch.tensor([80.0, 10.0, 1.0]) * torch.randn(4, 20, 3, generator=g),
        batch_size=[4, 20],
    )
    policy = build_policy(cfg, task, normalization_stats(demos))
    return cfg, task, demos, policy


@pytest.mark.parametrize("variant", ["none", "gaussian", "adversarial", "stackelberg"])
def test_standardized_units_reach_every_loss(variant):
    cfg, _, demos, policy = _setup("standardized")
    s = action_scale(policy)
    assert s is not None and float(s.max() / s.min()) > 20  # the demonstrations' spread
    loss = make_loss(cfg, policy, variant)
    torch.testing.assert_close(loss.action_scale, s)
    batch = demos.reshape(-1)
    with torch.no_grad():
        pred = policy(batch.select("observation").clone())["action"]
        want = ((pred - batch["action"]) / s).square().sum(-1).mean()
        torch.testing.assert_close(loss(batch)["loss_bc"], want, rtol=1e-5, atol=0)
    raw = make_loss(load_config(cfg, ["loss.action_units=raw"]), policy, variant)
    assert raw.action_scale is None


def test_bc_rmse_per_action_is_hand_computed():
    _, _, demos, policy = _setup("raw")
    flat = demos.reshape(-1)
    with torch.no_grad():
        pred = policy(flat.select("observation").clone())["action"]
    want = (pred - flat["action"]).square().mean(0).sqrt()
    assert bc_rmse_per_action(policy, demos, chunk=7) == pytest.approx(want.tolist(), rel=1e-5)


def test_standardized_units_need_a_normalized_policy():
    with pytest.raises(ValueError, match=r"loss\.action_units 'standardized' needs policy\.normal"):
        load_config(
            {"task": {"name": "kuka3_reach"}},
            ["loss.action_units=standardized", "policy.normalize=false"],
        )
    with pytest.raises(ValueError, match=r"loss\.action_units"):
        load_config({"task": {"name": "kuka3_reach"}}, ["loss.action_units=newton_metres"])


def test_the_chain_teacher_weighs_the_pl_bc_term_by_one_over_s_squared():
    from torchrl_veronica.pipeline import variant_teacher

    cfg, task, _, policy = _setup("standardized")
    s = action_scale(policy).double()
    torch.testing.assert_close(variant_teacher(cfg, task, policy).action_weight, 1 / (s * s))
    raw = load_config(cfg, ["loss.action_units=raw"])
    assert variant_teacher(raw, task, policy).action_weight is None
