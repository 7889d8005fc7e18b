"""Policy normalization: round trip against numpy, self-contained state_dict, ε in input units."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.modules import (
    Destandardize,
    Standardize,
    make_policy,
    standardization_stats,
)
from torchrl_veronica.objectives import AdversarialSmoothness


def test_standardize_round_trip_matches_numpy():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((50, 3)) * [1.0, 10.0, 0.01] + [2.0, -5.0, 0.3]
    loc, scale = standardization_stats(torch.from_numpy(x))
    np.testing.assert_allclose(loc.numpy(), x.mean(0), rtol=1e-12)
    np.testing.assert_allclose(scale.numpy(), x.std(0, ddof=1), rtol=1e-12)
    z = Standardize(3, loc=loc, scale=scale).double()(torch.from_numpy(x))
    np.testing.assert_allclose(z.numpy(), (x - x.mean(0)) / x.std(0, ddof=1), rtol=1e-10)
    back = Destandardize(3, loc=loc, scale=scale).double()(z)
    np.testing.assert_allclose(back.numpy(), x, rtol=1e-12, atol=1e-12)


def test_constant_column_gets_the_floor_and_bad_scale_is_refused():
    _, scale = standardization_stats(torch.tensor([[1.0, 2.0], [3.0, 2.0]]), min_scale=1e-3)
    assert scale[1] == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="scale must be > 0"):
        Standardize(2, scale=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        Standardize(2, loc=[1.0, 2.0, 3.0])


def test_normalized_policy_is_self_contained():
    torch.manual_seed(0)
    kw = dict(obs_loc=[1.0, -2.0], obs_scale=[0.5, 4.0], action_loc=[3.0], action_scale=[20.0])
    pi = make_policy("mlp", 2, 1, hidden=(8,), normalize=True, **kw).double()
    net = pi.module[1]
    o = torch.randn(6, 2, dtype=torch.float64)
    ref = 3.0 + 20.0 * net((o - torch.tensor([1.0, -2.0])) / torch.tensor([0.5, 4.0]))
    out = pi(TensorDict(observation=o, batch_size=[6]))["action"]
    torch.testing.assert_close(out, ref)
    # A fresh policy with default statistics recovers everything from the state_dict.
    fresh = make_policy("mlp", 2, 1, hidden=(8,), normalize=True).double()
    fresh.load_state_dict(pi.state_dict())
    torch.testing.assert_close(fresh(TensorDict(observation=o, batch_size=[6]))["action"], ref)


def test_epsilon_is_measured_in_standardized_units():
    """For a linear policy π(o) = W o the worst case in the ε-ball of y = o / s is
    r* = ε² σ_max(W diag(s))² (projected ascent = power iteration); hand-computed by numpy."""
    W = torch.tensor([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0]], dtype=torch.float64)
    s = torch.tensor([0.1, 10.0, 1.0], dtype=torch.float64)
    lin = torch.nn.Linear(3, 2, bias=False).double()
    lin.weight.data.copy_(W)
    actor = TensorDictModule(lin, ["observation"], ["action"])
    eps = 0.05
    obs = torch.randn(16, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    batch = TensorDict(observation=obs, batch_size=[16])
    out = {}
    for name, scale in (("raw", None), ("scaled", s)):
        loss = AdversarialSmoothness(
            actor, epsilon=eps, num_steps=60, step_size=10.0, init_std=1e-2,
            observation_scale=scale, generator=torch.Generator().manual_seed(2),
        )  # fmt: skip
        out[name] = loss(batch)
    sig_raw = np.linalg.svd(W.numpy(), compute_uv=False)[0]
    sig_scaled = np.linalg.svd((W * s).numpy(), compute_uv=False)[0]
    assert float(out["raw"]["r_adv"]) == pytest.approx(eps**2 * sig_raw**2, rel=1e-6)
    assert float(out["scaled"]["r_adv"]) == pytest.approx(eps**2 * sig_scaled**2, rel=1e-6)
    assert float(out["scaled"]["delta_norm"]) == pytest.approx(eps, rel=1e-9)


def test_observation_scale_validation():
    actor = make_policy("mlp", 3, 1, hidden=(4,))
    with pytest.raises(ValueError, match="observation_scale must be finite and > 0"):
        AdversarialSmoothness(actor, observation_scale=[1.0, -1.0, 1.0])
    loss = AdversarialSmoothness(actor, observation_scale=[1.0, 1.0])
    with pytest.raises(ValueError, match="observation_scale has 2 entries"):
        loss(TensorDict(observation=torch.randn(4, 3), batch_size=[4]))
