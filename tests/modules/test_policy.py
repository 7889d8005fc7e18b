"""Policy networks against hand-written numpy forward passes of the same weights."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.modules import MLP, ResidualMLP, TanhSquash, make_policy


def _linears(module):
    return [
        (m.weight.detach().double().numpy(), m.bias.detach().double().numpy())
        for m in module.modules()
        if isinstance(m, torch.nn.Linear)
    ]


def test_mlp_matches_numpy_forward():
    net = MLP(9, 3, hidden=(64, 64), activation="tanh").double()
    layers = _linears(net)
    assert [w.shape for w, _ in layers] == [(64, 9), (64, 64), (3, 64)]
    x = np.random.default_rng(0).standard_normal((7, 9))
    h = x
    for w, b in layers[:-1]:
        h = np.tanh(h @ w.T + b)
    ref = h @ layers[-1][0].T + layers[-1][1]
    np.testing.assert_allclose(net(torch.from_numpy(x)).detach().numpy(), ref, rtol=1e-12)


def test_residual_mlp_matches_paper_figure():
    """3 hidden layers of 256, skip from hidden-layer-1 output to hidden-layer-3 output."""
    net = ResidualMLP(21, 7).double()
    layers = _linears(net)
    assert [w.shape for w, _ in layers] == [(256, 21), (256, 256), (256, 256), (7, 256)]
    x = np.random.default_rng(1).standard_normal((5, 21))
    h1 = np.tanh(x @ layers[0][0].T + layers[0][1])
    h2 = np.tanh(h1 @ layers[1][0].T + layers[1][1])
    h3 = np.tanh(h2 @ layers[2][0].T + layers[2][1]) + h1
    ref = h3 @ layers[3][0].T + layers[3][1]
    np.testing.assert_allclose(net(torch.from_numpy(x)).detach().numpy(), ref, rtol=1e-11)


def test_activation_choice_is_used():
    net = MLP(np.int64(2), 1, hidden=(4,), activation="relu")
    assert any(isinstance(m, torch.nn.ReLU) for m in net.modules())
    assert not any(isinstance(m, torch.nn.Tanh) for m in net.modules())
    lin = MLP(2, 1, hidden=())
    assert len(_linears(lin)) == 1


def test_make_policy_tensordict_interface_and_defaults():
    pi = make_policy("mlp", 9, 3)
    assert isinstance(pi, TensorDictModule)
    assert pi.in_keys == ["observation"] and pi.out_keys == ["action"]
    assert [w.shape for w, _ in _linears(pi)] == [(64, 9), (64, 64), (3, 64)]
    td = pi(TensorDict(observation=torch.randn(4, 2, 9), batch_size=[4, 2]))
    assert td["action"].shape == (4, 2, 3)
    res = make_policy("residual_mlp", 21, 7)
    assert [w.shape[0] for w, _ in _linears(res)] == [256, 256, 256, 7]
    assert isinstance(res.module, ResidualMLP)


def test_make_policy_action_bounds_are_a_smooth_tanh_squash():
    low, high = torch.tensor([-1.0, 0.0, -5.0]), torch.tensor([1.0, 2.0, 5.0])
    pi = make_policy("mlp", 4, 3, hidden=(8,), action_low=low, action_high=high)
    x = 10 * torch.randn(100, 4)
    u = pi(TensorDict(observation=x, batch_size=[100]))["action"]
    raw = pi.module[0](x)
    torch.testing.assert_close(u, (high + low) / 2 + (high - low) / 2 * torch.tanh(raw))
    assert bool((u > low).all()) and bool((u < high).all())
    scalar = make_policy("mlp", 4, 2, hidden=(8,), action_low=-2.0, action_high=2.0)
    assert isinstance(scalar.module[1], TanhSquash)
    assert (
        scalar.double()(TensorDict(observation=torch.randn(3, 4).double(), batch_size=[3]))[
            "action"
        ].dtype
        == torch.float64
    )


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(kind="cnn", in_dim=3, out_dim=1), "kind"),
        (dict(kind="mlp", in_dim=0, out_dim=1), "in_dim"),
        (dict(kind="mlp", in_dim=3, out_dim=-1), "out_dim"),
        (dict(kind="mlp", in_dim=3.0, out_dim=1), "in_dim"),
        (dict(kind="mlp", in_dim=3, out_dim=1, hidden=(8, 0)), "hidden"),
        (dict(kind="mlp", in_dim=3, out_dim=1, hidden=5), "hidden"),
        (dict(kind="mlp", in_dim=3, out_dim=1, activation="swish2"), "activation"),
        (dict(kind="residual_mlp", in_dim=3, out_dim=1, hidden=(8,)), "hidden"),
        (dict(kind="residual_mlp", in_dim=3, out_dim=1, hidden=(8, 4)), "hidden"),
        (dict(kind="mlp", in_dim=3, out_dim=2, action_low=-1.0), "action_high"),
        (dict(kind="mlp", in_dim=3, out_dim=2, action_low=1.0, action_high=-1.0), "action_low"),
        (dict(kind="mlp", in_dim=3, out_dim=2, action_low=[0, 0, 0], action_high=1.0), "shape"),
        (
            dict(kind="mlp", in_dim=3, out_dim=2, action_low=-float("inf"), action_high=1.0),
            "finite",
        ),
    ],
)
def test_make_policy_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_policy(**kwargs)
