import numpy as np
import pytest
import torch

from torchrl_veronica.evaluation import (
    cumulative_cost,
    local_lipschitz,
    percentile_curve,
    summarize,
    total_variation,
    unstable_mask,
)


def test_constant_control_has_zero_total_variation():
    u = torch.full((4, 50, 2), 0.7)
    assert torch.equal(total_variation(u), torch.zeros(4))


def test_total_variation_hand_computed():
    # u = [0, 1, -1, -1] on one dim, [0, 0, 2, 0] on the other: |1|+|2|+0 + 0+|2|+|2| = 7
    u = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [-1.0, 2.0], [-1.0, 0.0]]])
    assert total_variation(u).item() == pytest.approx(7.0)


def test_linear_policy_lipschitz_is_its_operator_norm_along_top_singular_direction():
    torch.manual_seed(1)
    w = torch.randn(3, 5, dtype=torch.float64)
    _, s, vh = torch.linalg.svd(w)
    # rollouts moving along the top right-singular vector: ratio equals sigma_max exactly
    steps = torch.cumsum(torch.rand(6, 20, 1, dtype=torch.float64) + 0.1, dim=1)
    obs = steps * vh[0]
    act = obs @ w.T
    np.testing.assert_allclose(local_lipschitz(obs, act).numpy(), s[0].item(), rtol=1e-10)
    # random directions: never above sigma_max, and at least sigma_min
    obs = torch.randn(6, 20, 5, dtype=torch.float64)
    lip = local_lipschitz(obs, obs @ w.T)
    assert bool((lip <= s[0] + 1e-10).all()) and bool((lip >= s[-1] - 1e-10).all())


def test_lipschitz_skips_repeated_observations():
    obs = torch.tensor([[[0.0], [0.0], [1.0]]])
    act = torch.tensor([[[5.0], [0.0], [2.0]]])
    assert local_lipschitz(obs, act).item() == pytest.approx(2.0)


def test_cumulative_cost_and_unstable():
    c = cumulative_cost(torch.tensor([[1.0, 2.0], [3.0, 4.0]]), torch.tensor([0.5, 0.0]))
    assert c.tolist() == [3.5, 7.0]
    m = unstable_mask(torch.tensor([1.0, 2.1, float("nan"), 1.9]), baseline_max=1.0, factor=2.0)
    assert m.tolist() == [False, True, True, False]
    with pytest.raises(ValueError, match="factor"):
        unstable_mask(c, 1.0, factor=0.0)


def test_summarize_matches_numpy():
    rng = np.random.default_rng(0)
    x = rng.lognormal(size=37)
    s = summarize(torch.tensor(x), percentiles=(5, 25, 50, 75, 95))
    assert s["mean"] == pytest.approx(x.mean())
    assert s["std"] == pytest.approx(x.std(ddof=1))
    assert s["median"] == pytest.approx(np.median(x))
    for p in (5, 25, 50, 75, 95):
        assert s[f"p{p}"] == pytest.approx(np.percentile(x, p))
    _pct, val = percentile_curve(torch.tensor(x), num=11)
    np.testing.assert_allclose(val.numpy(), np.percentile(x, np.linspace(0, 100, 11)))


def test_shape_errors():
    with pytest.raises(ValueError, match="actions"):
        total_variation(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="share"):
        local_lipschitz(torch.zeros(2, 3, 1), torch.zeros(2, 4, 1))
