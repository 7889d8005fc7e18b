"""EnsembleLearner: S vmapped members equal S separate PolicyLearner runs with the same seeds."""

import logging

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica.data import DemonstrationBuffer
from torchrl_veronica.modules import make_policy, standardization_stats
from torchrl_veronica.objectives import VeronicaLoss
from torchrl_veronica.pipeline import observation_scale
from torchrl_veronica.training import EnsembleLearner, PolicyLearner

logging.getLogger("torchrl").setLevel(logging.WARNING)

SEEDS = [3, 7, 11]
N_SAMPLES, OBS_DIM, ACTION_DIM, BATCH = 96, 9, 3, 32
ADV = dict(alpha=1.0, epsilon=0.1, num_steps=2, step_size=0.05, init_std=0.05, follower="sgd")
#: Loss kwargs per variant, as ``pipeline.make_loss`` passes them (plus the observation scale).
HYPER = {
    "none": {},
    "gaussian": dict(alpha=1.0, init_std=0.05),
    "adversarial": ADV,
    "stackelberg": ADV,
    "jacobian": dict(alpha=0.1),
}
#: Float64 round-off of vmapped against separate kernels. Measured (2 epochs, the six variants):
#: weights within 4e-13 (the Adam follower; 2.4e-16 for the others), the histories' entries
#: within 3.3e-14 relative. A real mismatch (another minibatch, δ⁰ or clip) is orders above.
TOL = dict(rtol=1e-10, atol=1e-12)
HISTORY_TOL = dict(rel=1e-12, abs=1e-15)


def _demos(n=N_SAMPLES, seed=0) -> TensorDict:
    """Float64 demonstrations ``[n]`` with the full schema (DemonstrationBuffer accepts them)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS_DIM, generator=g, dtype=torch.float64)
    obs = obs * torch.linspace(0.3, 2.0, OBS_DIM, dtype=torch.float64)
    mix = torch.randn(OBS_DIM, ACTION_DIM, generator=g, dtype=torch.float64)
    steps = torch.arange(n)
    return TensorDict(
        observation=obs,
        action=3.0 * torch.tanh(obs @ mix),
        goal=obs[:, :3].clone(),
        trajectory_id=steps // 12,
        time_index=steps % 12,
        cost=torch.zeros(n, dtype=torch.float64),
        batch_size=[n],
    )


def _policy(init_seed, demos, scale_factor=1.0):
    obs_loc, obs_scale = standardization_stats(demos["observation"])
    action_loc, action_scale = standardization_stats(demos["action"])
    torch.manual_seed(init_seed)
    policy = make_policy(
        "mlp",
        OBS_DIM,
        ACTION_DIM,
        hidden=(16, 16),
        normalize=True,
        obs_loc=obs_loc,
        obs_scale=obs_scale * scale_factor,
        action_loc=action_loc,
        action_scale=action_scale,
    )
    return policy.to(torch.float64)


def _kwargs(variant, policy, follower=None):
    kwargs = dict(HYPER[variant])
    if follower is not None:
        kwargs["follower"] = follower
    if variant != "none":
        kwargs["observation_scale"] = observation_scale(policy)  # as make_loss does
    return kwargs


def _weights(policy):
    return [p.detach().clone() for p in policy.parameters()]


def _maxdiff(a, b):
    return max(float((x - y).abs().max()) for x, y in zip(a, b, strict=True))


def _separate(variant, demos, *, follower=None, scale_factors=(1.0,) * 3, **learner):
    """Weights and histories of three independent PolicyLearner runs (the reference)."""
    weights, histories = [], []
    for k, seed in enumerate(SEEDS):
        policy = _policy(100 + k, demos, scale_factors[k])
        loss = VeronicaLoss(policy, regularizer=variant, **_kwargs(variant, policy, follower))
        buffer = DemonstrationBuffer(batch_size=BATCH)
        buffer.extend(demos)
        histories.append(PolicyLearner(policy, loss, seed=seed, **learner).fit(buffer, tag="it1"))
        weights.append(_weights(policy))
    return weights, histories


def _ensemble(variant, demos, *, follower=None, **learner):
    policies = [_policy(100 + k, demos) for k in range(len(SEEDS))]
    ens = EnsembleLearner(
        policies, variant, **_kwargs(variant, policies[0], follower), seeds=SEEDS, **learner
    )
    histories = ens.fit(demos, batch_size=BATCH, tag="it1")
    return [_weights(p) for p in policies], histories


def _assert_equal(got, want):
    (gw, gh), (ww, wh) = got, want
    for k in range(len(SEEDS)):
        for a, b in zip(gw[k], ww[k], strict=True):
            torch.testing.assert_close(a, b, **TOL)
        assert len(gh[k]) == len(wh[k])
        for ge, we in zip(gh[k], wh[k], strict=True):
            assert ge.keys() == we.keys()
            for key in we:
                assert ge[key] == pytest.approx(we[key], **HISTORY_TOL), key


@pytest.mark.parametrize(
    ("variant", "follower"),
    [
        ("none", None),
        ("gaussian", None),
        ("adversarial", None),
        ("stackelberg", None),
        ("stackelberg", "adam"),
        ("jacobian", None),
    ],
)
def test_ensemble_equals_separate_learners(variant, follower):
    demos = _demos()
    learner = dict(epochs=2, lr=1e-2, weight_decay=1e-2)
    want = _separate(variant, demos, follower=follower, **learner)
    got = _ensemble(variant, demos, follower=follower, **learner)
    _assert_equal(got, want)
    # the members really trained, and differ from each other (different inits, orders, δ⁰)
    init = _weights(_policy(100, demos))
    assert _maxdiff(got[0][0], init) > 1e-3
    assert _maxdiff(got[0][0], got[0][1]) > 1e-3
    if variant in ("adversarial", "stackelberg"):
        assert got[1][0][-1]["delta_norm"] > 0


def test_grad_clipping_is_per_member():
    demos = _demos()
    learner = dict(epochs=2, lr=1e-2, averaging_fraction=0.0)
    free_weights, free = _ensemble("stackelberg", demos, **learner)
    # a clip between the members' gradient norms: it binds for the member with the largest
    # gradients and never for the one with the smallest (a norm over all members would)
    first = [h[0]["grad_norm"] for h in free]
    big, small = max(range(3), key=first.__getitem__), min(range(3), key=first.__getitem__)
    clip = 0.5 * (first[big] + first[small])
    assert max(e["grad_norm"] for e in free[small]) < clip < first[big]
    want = _separate("stackelberg", demos, grad_clip=clip, **learner)
    got = _ensemble("stackelberg", demos, grad_clip=clip, **learner)
    _assert_equal(got, want)
    for a, b in zip(got[0][small], free_weights[small], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # never clipped: unchanged
    assert _maxdiff(got[0][big], free_weights[big]) > 1e-4


def test_clip_matches_clip_grad_norm_per_member():
    policies = [_policy(100 + k, _demos()) for k in range(3)]
    ens = EnsembleLearner(policies, "none", seeds=SEEDS, grad_clip=1.0)
    g = torch.Generator().manual_seed(0)
    grads = [torch.randn(3, 4, 5, generator=g), torch.randn(3, 7, generator=g)]
    grads[0][0] *= 0.01  # member 0 under the clip, the others above it
    singles = [[t[k].clone().requires_grad_() for t in grads] for k in range(3)]
    for k, params in enumerate(singles):
        for p, t in zip(params, grads, strict=True):
            p.grad = t[k].clone()
    want_norms = [torch.nn.utils.clip_grad_norm_(params, 1.0) for params in singles]
    got_norms = ens._clip(grads, 3)
    torch.testing.assert_close(got_norms, torch.stack(want_norms))
    for k in range(3):
        for t, p in zip(grads, singles[k], strict=True):
            torch.testing.assert_close(t[k], p.grad)


def test_model_averaging_equals_averaged_model():
    demos = _demos()
    learner = dict(epochs=4, lr=1e-2, averaging_fraction=0.5)
    want = _separate("adversarial", demos, **learner)
    got = _ensemble("adversarial", demos, **learner)
    _assert_equal(got, want)
    plain, _ = _ensemble("adversarial", demos, epochs=4, lr=1e-2, averaging_fraction=0.0)
    assert _maxdiff(got[0][0], plain[0]) > 1e-6


def test_per_member_observation_scale_and_buffer_input():
    demos = _demos()
    factors = (1.0, 2.0, 0.5)
    learner = dict(epochs=2, lr=1e-2)
    want = _separate("stackelberg", demos, scale_factors=factors, **learner)
    policies = [_policy(100 + k, demos, f) for k, f in enumerate(factors)]
    kwargs = dict(HYPER["stackelberg"])
    kwargs["observation_scale"] = torch.stack([observation_scale(p) for p in policies])
    buffer = DemonstrationBuffer(batch_size=BATCH)
    buffer.extend(demos)
    ens = EnsembleLearner(policies, "stackelberg", **kwargs, seeds=SEEDS, **learner)
    state = torch.get_rng_state()
    histories = ens.fit(buffer, tag="it1")  # batch size from the buffer
    assert torch.equal(torch.get_rng_state(), state)  # private streams: global RNG untouched
    _assert_equal(([_weights(p) for p in policies], histories), want)


def test_trajectory_demonstrations_flatten_like_the_buffer():
    flat = _demos()
    nt = flat.reshape(8, 12)
    learner = dict(epochs=1, lr=1e-2)
    a, ha = _ensemble("gaussian", flat, **learner)
    b, hb = _ensemble("gaussian", nt, **learner)
    _assert_equal((b, hb), (a, ha))


def test_argument_errors():
    demos = _demos()
    policies = [_policy(100 + k, demos) for k in range(2)]
    with pytest.raises(ValueError, match="one seed per member"):
        EnsembleLearner(policies, "none", seeds=[0])
    with pytest.raises(ValueError, match="does not take"):
        EnsembleLearner(policies, "gaussian", num_steps=2, seeds=[0, 1])
    with pytest.raises(ValueError, match="variant"):
        EnsembleLearner(policies, "bogus", seeds=[0, 1])
    other = make_policy("mlp", OBS_DIM, ACTION_DIM, hidden=(8, 8), normalize=True)
    with pytest.raises(ValueError, match="architecture"):
        EnsembleLearner([policies[0], other.to(torch.float64)], "none", seeds=[0, 1])
    with pytest.raises(ValueError, match="rows"):
        EnsembleLearner(
            policies, "adversarial", observation_scale=torch.ones(3, OBS_DIM), seeds=[0, 1]
        )
    ens = EnsembleLearner(policies, "none", seeds=[0, 1], epochs=1)
    with pytest.raises(ValueError, match="batch_size"):
        ens.fit(demos)
    with pytest.raises(KeyError, match="action"):
        ens.fit(demos.exclude("action"), batch_size=BATCH)
    bad = demos.clone()
    bad["observation"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        ens.fit(bad, batch_size=BATCH)
