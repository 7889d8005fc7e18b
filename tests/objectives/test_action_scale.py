"""``action_scale``: Q_BC and every regularizer's output distance in units of π / c.

References: the raw BC loss with per-dimension weights 1/c² (hand-computed), and each
regularizer evaluated on an actor whose output is divided by c (the same δ draws)."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import (
    AdversarialSmoothness,
    BehaviorCloningLoss,
    GaussianSmoothness,
    JacobianSmoothness,
    StackelbergSmoothness,
    VeronicaLoss,
)

C = torch.tensor([80.0, 2.0, 0.5], dtype=torch.float64)


def _batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(16, 5, generator=g, dtype=torch.float64)
    act = 10 * torch.randn(16, 3, generator=g, dtype=torch.float64)
    return TensorDict(observation=obs, action=act, batch_size=[16])


def _actor():
    torch.manual_seed(3)
    return make_policy("mlp", 5, 3, hidden=[8]).double()


class _Divided(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, obs):
        return self.net(obs) / C


def test_bc_equals_raw_loss_with_weights_one_over_c_squared():
    td, actor = _batch(), _actor()
    with torch.no_grad():
        pred = actor(td.select("observation").clone())["action"]
    hand = ((pred - td["action"]).square() / C.square()).sum(-1).mean()
    raw = (pred - td["action"]).square().sum(-1).mean()
    got = BehaviorCloningLoss(actor, action_scale=C)(td)["loss_bc"]
    torch.testing.assert_close(got, hand, rtol=1e-12, atol=0)
    assert float(BehaviorCloningLoss(actor)(td)["loss_bc"].detach()) == pytest.approx(float(raw))
    fused = VeronicaLoss(actor, regularizer="none", action_scale=C)(td)["loss_bc"]
    torch.testing.assert_close(fused, hand, rtol=1e-12, atol=0)


@pytest.mark.parametrize(
    ("cls", "kw"),
    [
        (GaussianSmoothness, {"init_std": 0.1}),
        (AdversarialSmoothness, {"epsilon": 0.2, "step_size": 0.1, "init_std": 0.05}),
        (StackelbergSmoothness, {"epsilon": 0.2, "step_size": 0.1, "init_std": 0.05}),
        (JacobianSmoothness, {}),
    ],
)
def test_regularizer_equals_the_regularizer_of_the_divided_actor(cls, kw):
    td, actor = _batch(), _actor()
    divided = TensorDictModule(_Divided(actor.module), ["observation"], ["action"])
    scale = torch.tensor([1.0, 2.0, 0.5, 3.0, 1.5], dtype=torch.float64)
    torch.manual_seed(7)
    got = cls(actor, action_scale=C, observation_scale=scale, **kw)(td)
    torch.manual_seed(7)
    want = cls(divided, observation_scale=scale, **kw)(td)
    for key in got.keys():
        torch.testing.assert_close(got[key], want[key], rtol=1e-10, atol=1e-14)
    torch.manual_seed(7)
    raw = cls(actor, observation_scale=scale, **kw)(td)["loss_smooth"]
    assert not torch.allclose(raw, got["loss_smooth"])  # the scale changes the loss
    # gradients w.r.t. the weights flow the same way
    torch.manual_seed(7)
    a = VeronicaLoss(actor, regularizer=_name(cls), action_scale=C, **kw)
    out = a(td)
    (out["loss_bc"] + out["loss_smooth"]).backward()
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in a.parameters())


def _name(cls):
    return {
        GaussianSmoothness: "gaussian",
        AdversarialSmoothness: "adversarial",
        StackelbergSmoothness: "stackelberg",
        JacobianSmoothness: "jacobian",
    }[cls]


@pytest.mark.parametrize("bad", [[1.0, 0.0, 1.0], [[1.0, 1.0, 1.0]], [1.0, float("inf"), 1.0]])
def test_bad_action_scale_is_refused(bad):
    with pytest.raises(ValueError, match="action_scale must be"):
        BehaviorCloningLoss(_actor(), action_scale=bad)
    with pytest.raises(ValueError, match="action_scale must be"):
        VeronicaLoss(_actor(), regularizer="adversarial", action_scale=bad)
    with pytest.raises(ValueError, match="action_scale has 2 entries but the action has 3"):
        BehaviorCloningLoss(_actor(), action_scale=[1.0, 2.0])(_batch())
