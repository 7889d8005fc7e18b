"""Values and gradients of the smoothness LossModules against independent references.

* SAR: float64 central finite differences of the whole regularized objective (the follower
  re-run at W ± h·v with δ⁰ held fixed by re-seeding the generator), along random directions.
* AR: finite differences of r(x, W, δᴷ) with δᴷ frozen, and a hand-written autograd reference
  whose δᴷ comes from ``torch.optim.SGD`` on a detached δ.
* Gaussian / BC / Jacobian: plain-torch formulas and finite-difference Jacobians.
"""

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import (
    AdversarialSmoothness,
    BehaviorCloningLoss,
    GaussianSmoothness,
    JacobianSmoothness,
    StackelbergSmoothness,
    VeronicaLoss,
)

SEED = 1234


def _actor(d_in=5, d_out=3, hidden=(16, 16), dtype=torch.float64, kind="mlp"):
    torch.manual_seed(7)
    return make_policy(kind, d_in, d_out, hidden=hidden).to(dtype)


def _batch(n=32, d_in=5, d_out=3, dtype=torch.float64):
    g = torch.Generator().manual_seed(11)
    return TensorDict(
        observation=torch.randn(n, d_in, generator=g, dtype=dtype),
        action=torch.randn(n, d_out, generator=g, dtype=dtype),
        batch_size=[n],
    )


def _objective(loss, td, gen, keys=("loss_smooth",)):
    gen.manual_seed(SEED)
    out = loss(td)
    return sum(out[k] for k in keys)


def _grads(loss, td, gen, params, keys=("loss_smooth",)):
    for p in params:
        p.grad = None
    _objective(loss, td, gen, keys).backward()
    return [p.grad.clone() for p in params]


def _directional_fd(fn, params, dirs, h):
    with torch.no_grad():
        for p, v in zip(params, dirs, strict=True):
            p.add_(h * v)
        plus = fn().item()
        for p, v in zip(params, dirs, strict=True):
            p.sub_(2 * h * v)
        minus = fn().item()
        for p, v in zip(params, dirs, strict=True):
            p.add_(h * v)
    return (plus - minus) / (2 * h)


def _dot(grads, dirs):
    return float(sum((g * v).sum() for g, v in zip(grads, dirs, strict=True)))


SAR_CASES = [
    dict(follower="sgd", num_steps=1, step_size=2.0),
    dict(follower="sgd", num_steps=3, step_size=2.0),
    dict(follower="adam", num_steps=3, step_size=0.05),
]


@pytest.mark.parametrize("case", SAR_CASES, ids=lambda c: f"{c['follower']}-K{c['num_steps']}")
def test_stackelberg_gradient_matches_central_differences_float64(case):
    actor = _actor()
    td = _batch()
    gen = torch.Generator()
    kw = dict(alpha=0.7, epsilon=0.3, init_std=0.1, generator=gen, **case)
    sar = StackelbergSmoothness(actor, **kw)
    ar = AdversarialSmoothness(actor, **kw)
    params = list(actor.parameters())
    g_sar = _grads(sar, td, gen, params)
    g_ar = _grads(ar, td, gen, params)
    dgen = torch.Generator().manual_seed(5)
    for _ in range(3):
        dirs = [torch.randn(p.shape, generator=dgen, dtype=p.dtype) for p in params]
        fd = _directional_fd(lambda: _objective(sar, td, gen), params, dirs, h=1e-5)
        an = _dot(g_sar, dirs)
        assert abs(fd - an) / abs(an) < 1e-6, (fd, an)
        # the check is sensitive: the leader-only gradient misses the follower term
        assert abs(fd - _dot(g_ar, dirs)) / abs(an) > 1e-3


def test_veronica_stackelberg_total_objective_matches_central_differences():
    actor = _actor()
    td = _batch()
    gen = torch.Generator()
    loss = VeronicaLoss(
        actor,
        regularizer="stackelberg",
        alpha=1.0,
        epsilon=0.2,
        num_steps=2,
        step_size=1.5,
        init_std=0.05,
        generator=gen,
    )
    params = list(actor.parameters())
    keys = ("loss_bc", "loss_smooth")
    grads = _grads(loss, td, gen, params, keys)
    dirs = [torch.randn_like(p) for p in params]
    fd = _directional_fd(lambda: _objective(loss, td, gen, keys), params, dirs, h=1e-5)
    an = _dot(grads, dirs)
    assert abs(fd - an) / abs(an) < 1e-6


def _reference_delta_k(net, x, delta0, eps, steps, lr):
    """δᴷ from torch.optim.SGD (maximize) on a detached δ, with explicit projection."""
    clean = net(x).detach()
    delta = torch.nn.Parameter(delta0.clone())
    opt = torch.optim.SGD([delta], lr=lr, maximize=True)

    def proj():
        with torch.no_grad():
            delta.mul_(torch.clamp(eps / delta.norm(dim=-1, keepdim=True), max=1.0))

    proj()
    for _ in range(steps):
        opt.zero_grad()
        (clean - net(x + delta)).pow(2).sum().backward()
        opt.step()
        proj()
    return delta.detach()


def test_adversarial_gradient_is_leader_gradient_with_delta_k_detached():
    actor = _actor()
    net = actor.module
    td = _batch()
    x = td["observation"]
    gen = torch.Generator()
    kw = dict(alpha=0.5, epsilon=0.3, init_std=0.1, num_steps=3, step_size=2.0, generator=gen)
    ar = AdversarialSmoothness(actor, **kw)
    params = list(actor.parameters())
    g_ar = _grads(ar, td, gen, params)
    # reference: same δ⁰ (randn from the same seed, times σ), δᴷ by torch.optim, then frozen
    gen.manual_seed(SEED)
    delta0 = torch.randn(x.shape, generator=gen, dtype=x.dtype) * 0.1
    delta_k = _reference_delta_k(net, x, delta0, 0.3, 3, 2.0)
    for p in params:
        p.grad = None
    (0.5 * (net(x) - net(x + delta_k)).pow(2).sum(-1).mean()).backward()
    for got, ref in zip(g_ar, [p.grad for p in params], strict=True):
        torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-13)
    # and the leader gradient is the finite-difference derivative at frozen δᴷ
    dirs = [torch.randn_like(p) for p in params]

    def frozen():
        return 0.5 * (net(x) - net(x + delta_k)).pow(2).sum(-1).mean()

    fd = _directional_fd(frozen, params, dirs, h=1e-5)
    assert abs(fd - _dot(g_ar, dirs)) / abs(fd) < 1e-6
    # and it differs from the Stackelberg gradient
    g_sar = _grads(StackelbergSmoothness(actor, **kw), td, gen, params)
    diff = sum(float((a - b).norm()) for a, b in zip(g_ar, g_sar, strict=True))
    assert diff > 1e-3 * sum(float(g.norm()) for g in g_sar)


def test_values_and_diagnostics_match_plain_torch():
    actor = _actor()
    net = actor.module
    td = _batch()
    x = td["observation"]
    gen = torch.Generator()
    ar = AdversarialSmoothness(
        actor, alpha=2.0, epsilon=0.3, init_std=0.1, num_steps=3, step_size=2.0, generator=gen
    )
    gen.manual_seed(SEED)
    out = ar(td)
    gen.manual_seed(SEED)
    delta0 = torch.randn(x.shape, generator=gen, dtype=x.dtype) * 0.1
    dk = _reference_delta_k(net, x, delta0, 0.3, 3, 2.0)
    with torch.no_grad():
        gap = net(x) - net(x + dk)
        r = gap.pow(2).sum(-1)
        torch.testing.assert_close(out["loss_smooth"].detach(), 2.0 * r.mean())
        torch.testing.assert_close(out["r_adv"], r.mean())
        torch.testing.assert_close(out["delta_norm"], dk.norm(dim=-1).mean())
        torch.testing.assert_close(out["lipschitz"], (gap.norm(dim=-1) / dk.norm(dim=-1)).mean())
    for k in ("r_adv", "delta_norm", "lipschitz"):
        assert not out[k].requires_grad


def test_gaussian_value_matches_plain_torch_and_k0_equals_gaussian():
    actor = _actor()
    net = actor.module
    td = _batch()
    x = td["observation"]
    gen = torch.Generator()
    gauss = GaussianSmoothness(actor, alpha=1.5, init_std=0.2, generator=gen)
    gen.manual_seed(SEED)
    out = gauss(td)
    gen.manual_seed(SEED)
    d = torch.randn(x.shape, generator=gen, dtype=x.dtype) * 0.2
    with torch.no_grad():
        ref = 1.5 * (net(x) - net(x + d)).pow(2).sum(-1).mean()
    torch.testing.assert_close(out["loss_smooth"].detach(), ref)
    # K = 0: the adversarial regularizers reduce to the Gaussian one (same ball, same stream)
    params = list(actor.parameters())
    for eps in (0.25, 1e6):
        g_kw = dict(alpha=1.5, init_std=0.2, generator=gen, epsilon=eps if eps < 1e6 else None)
        ref_loss = GaussianSmoothness(actor, **g_kw)
        ref_val = _objective(ref_loss, td, gen)
        ref_grad = _grads(ref_loss, td, gen, params)
        for cls in (AdversarialSmoothness, StackelbergSmoothness):
            k0 = cls(actor, alpha=1.5, init_std=0.2, epsilon=eps, num_steps=0, generator=gen)
            torch.testing.assert_close(_objective(k0, td, gen), ref_val, rtol=0, atol=0)
            for a, b in zip(_grads(k0, td, gen, params), ref_grad, strict=True):
                torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("follower", ["sgd", "adam"])
@pytest.mark.parametrize("cls", [AdversarialSmoothness, StackelbergSmoothness, GaussianSmoothness])
def test_epsilon_zero_gives_exactly_zero_loss_and_gradient(cls, follower):
    actor = _actor(dtype=torch.float32)
    td = _batch(dtype=torch.float32)
    if cls is GaussianSmoothness:
        loss = cls(actor, epsilon=0.0, init_std=0.1)
    else:
        loss = cls(actor, epsilon=0.0, init_std=0.1, num_steps=3, step_size=1.0, follower=follower)
    out = loss(td)
    assert out["loss_smooth"].item() == 0.0 and out["delta_norm"].item() == 0.0
    assert out["lipschitz"].item() == 0.0
    out["loss_smooth"].backward()
    for p in actor.parameters():
        assert bool((p.grad == 0).all())


def test_delta_never_leaves_the_ball():
    actor = _actor(dtype=torch.float32)
    td = _batch(n=256, dtype=torch.float32)
    for follower, lr in (("sgd", 100.0), ("adam", 1.0)):
        for eps in (1e-3, 5e-3, 0.1):
            loss = AdversarialSmoothness(
                actor, epsilon=eps, init_std=1.0, num_steps=3, step_size=lr, follower=follower
            )
            dk = loss.perturbation(actor.module, td["observation"], actor.module(td["observation"]))
            assert float(dk.norm(dim=-1).max()) <= eps * (1 + 1e-6)


def test_follower_increases_the_regularizer():
    actor = _actor()
    td = _batch(n=128)
    gen = torch.Generator()
    kw = dict(epsilon=1.0, init_std=0.01, step_size=0.05, generator=gen)
    r0 = _objective(AdversarialSmoothness(actor, num_steps=0, **kw), td, gen)
    r1 = _objective(AdversarialSmoothness(actor, num_steps=1, **kw), td, gen)
    r3 = _objective(AdversarialSmoothness(actor, num_steps=3, **kw), td, gen)
    assert r0.item() < r1.item() < r3.item()


def _fd_jacobian_fro_sq(net, x, h=1e-6):
    total = torch.zeros(x.shape[:-1], dtype=x.dtype)
    for j in range(x.shape[-1]):
        e = torch.zeros_like(x)
        e[..., j] = h
        total += ((net(x + e) - net(x - e)) / (2 * h)).pow(2).sum(-1)
    return total


@pytest.mark.parametrize("kind", ["mlp", "residual_mlp"])
def test_jacobian_value_and_gradient_match_finite_differences(kind):
    hidden = (16, 16) if kind == "mlp" else (12, 10, 12)
    actor = _actor(kind=kind, hidden=hidden)
    net = actor.module
    td = _batch()
    x = td["observation"]
    loss = JacobianSmoothness(actor, alpha=0.3)
    out = loss(td)
    with torch.no_grad():
        ref = _fd_jacobian_fro_sq(net, x)
    torch.testing.assert_close(out["loss_smooth"].detach(), 0.3 * ref.mean(), rtol=1e-8, atol=0)
    torch.testing.assert_close(out["lipschitz"], ref.sqrt().mean(), rtol=1e-8, atol=0)
    params = list(actor.parameters())
    out["loss_smooth"].backward()
    grads = [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in params]
    dirs = [torch.randn_like(p) for p in params]
    fd = _directional_fd(lambda: loss(td)["loss_smooth"], params, dirs, h=1e-5)
    assert abs(fd - _dot(grads, dirs)) / abs(fd) < 1e-6


def test_behavior_cloning_matches_hand_formula_and_ignores_actor_action_key():
    actor = _actor()
    td = _batch()
    out = BehaviorCloningLoss(actor)(td)
    with torch.no_grad():
        pred = actor.module(td["observation"])
    ref = ((pred - td["action"]) ** 2).sum(-1).mean()
    torch.testing.assert_close(out["loss_bc"].detach(), ref)
    assert out["loss_bc"].item() > 0.1  # not the prediction compared with itself
    v = VeronicaLoss(actor, regularizer="none")(td)
    torch.testing.assert_close(v["loss_bc"], out["loss_bc"])
    assert list(v.keys()) == ["loss_bc"]


@pytest.mark.parametrize("regularizer", ["gaussian", "adversarial", "stackelberg", "jacobian"])
def test_veronica_is_bc_plus_regularizer(regularizer):
    actor = _actor()
    td = _batch()
    gen = torch.Generator()
    kw = {} if regularizer == "jacobian" else dict(generator=gen, init_std=0.1)
    if regularizer in ("adversarial", "stackelberg"):
        kw.update(epsilon=0.3, step_size=1.0, num_steps=2)
    cls = {
        "gaussian": GaussianSmoothness,
        "adversarial": AdversarialSmoothness,
        "stackelberg": StackelbergSmoothness,
        "jacobian": JacobianSmoothness,
    }[regularizer]
    combined = _objective(
        VeronicaLoss(actor, regularizer=regularizer, alpha=0.4, **kw),
        td,
        gen,
        ("loss_bc", "loss_smooth"),
    )
    gen.manual_seed(SEED)
    separate = (
        BehaviorCloningLoss(actor)(td)["loss_bc"] + cls(actor, alpha=0.4, **kw)(td)["loss_smooth"]
    )
    torch.testing.assert_close(combined, separate, rtol=1e-12, atol=0)
