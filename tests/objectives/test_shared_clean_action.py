"""Sharing π(x) between losses (``set_keys(clean_action=...)``): fewer actor calls, same gradients.

References: the fused :class:`VeronicaLoss` (one π(x) for Q_BC and r) and the unshared
composition (every loss evaluates the actor itself), float64, with δ⁰ re-drawn from the same
generator seed; forward hooks count the actor's evaluations.
"""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import Actor
from torchrl.objectives import BCLoss

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import (
    AdversarialSmoothness,
    BehaviorCloningLoss,
    GaussianSmoothness,
    StackelbergSmoothness,
    VeronicaLoss,
)

SEED = 99
CLS = {
    "gaussian": GaussianSmoothness,
    "adversarial": AdversarialSmoothness,
    "stackelberg": StackelbergSmoothness,
}
pytestmark = pytest.mark.filterwarnings("ignore:The name target_actor_network_params:UserWarning")


def _setup(regularizer, n=24, normalize=False):
    torch.manual_seed(3)
    actor = make_policy(
        "mlp", 5, 3, hidden=(16, 16), normalize=normalize, obs_loc=0.2, obs_scale=1.5,
        action_loc=-0.1, action_scale=2.0,
    ).double()  # fmt: skip
    g = torch.Generator().manual_seed(4)
    td = TensorDict(
        observation=torch.randn(n, 5, generator=g, dtype=torch.float64),
        action=torch.randn(n, 3, generator=g, dtype=torch.float64),
        batch_size=[n],
    )
    gen = torch.Generator()
    kw = dict(alpha=0.7, init_std=0.1, generator=gen)
    if regularizer != "gaussian":
        kw.update(epsilon=0.3, step_size=1.5, num_steps=2)
    return actor, td, gen, kw


def _grads(params, fn, gen):
    for p in params:
        p.grad = None
    gen.manual_seed(SEED)
    out = fn()
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    return out, [p.grad.clone() for p in params]


def _with_clean(actor, td, key="clean_action"):
    """What the caller does: π(x) once, on the graph, on a fresh TensorDict of the actor's keys."""
    out = td.copy()
    out.set(key, actor(td.select(*actor.in_keys))["action"])
    return out


@pytest.mark.parametrize("regularizer", sorted(CLS))
@pytest.mark.parametrize("normalize", [False, True])
def test_shared_composition_equals_fused_veronica_loss(regularizer, normalize):
    actor, td, gen, kw = _setup(regularizer, normalize=normalize)
    params = list(actor.parameters())
    fused = VeronicaLoss(actor, regularizer=regularizer, **kw)
    bc = BehaviorCloningLoss(actor)
    reg = CLS[regularizer](actor, **kw)
    bc.set_keys(clean_action="clean_action")
    reg.set_keys(clean_action="clean_action")
    out_f, g_f = _grads(params, lambda: fused(td), gen)

    calls = []
    handle = actor.module.register_forward_hook(lambda *a: calls.append(1))

    def shared():
        shared_td = _with_clean(actor, td)
        return bc(shared_td).update(reg(shared_td))

    out_s, g_s = _grads(params, shared, gen)
    handle.remove()
    # one clean call (the caller's) + the regularizer's perturbed ones (K follower + 1 final)
    assert len(calls) == 1 + (kw.get("num_steps", 0) + 1)
    for key in out_f.keys():
        torch.testing.assert_close(out_s[key], out_f[key], rtol=1e-12, atol=1e-14)
    for a, b in zip(g_s, g_f, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-14)
    # and the shared tensor is really used: a different π(x) gives a different loss
    moved = td.copy()
    moved.set("clean_action", _with_clean(actor, td)["clean_action"] + 0.5)
    gen.manual_seed(SEED)
    assert abs(reg(moved)["loss_smooth"].item() - out_s["loss_smooth"].item()) > 1e-3


@pytest.mark.parametrize("regularizer", ["adversarial", "stackelberg"])
def test_torchrl_bcloss_sharing_pi_x_equals_the_unshared_readme_composition(regularizer):
    """TorchRL's BCLoss on a pass-through actor + a regularizer reading the same π(x)."""
    actor, td, gen, kw = _setup(regularizer)
    params = list(actor.parameters())
    bc, reg = BCLoss(actor), CLS[regularizer](actor, **kw)
    out_u, g_u = _grads(params, lambda: bc(td).update(reg(td)), gen)

    passthrough = TensorDictModule(nn.Identity(), in_keys=["clean_action"], out_keys=["action"])
    bc_shared, reg_shared = BCLoss(passthrough), CLS[regularizer](actor, **kw)
    reg_shared.set_keys(clean_action="clean_action")

    def shared():
        shared_td = _with_clean(actor, td)
        return bc_shared(shared_td).update(reg_shared(shared_td))

    calls = []
    handle = actor.module.register_forward_hook(lambda *a: calls.append(1))
    out_s, g_s = _grads(params, shared, gen)
    handle.remove()
    assert len(calls) == 1 + kw["num_steps"] + 1  # the README composition makes 2 + K + 1
    for key in out_u.keys():
        torch.testing.assert_close(out_s[key], out_u[key], rtol=1e-12, atol=1e-14)
    for a, b in zip(g_s, g_u, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-11, atol=1e-14)


def test_stackelberg_shared_gradient_matches_central_differences():
    """The shared path's SAR gradient against float64 FD of the whole objective (δ⁰ re-seeded)."""
    actor, td, gen, kw = _setup("stackelberg")
    params = list(actor.parameters())
    bc, reg = BehaviorCloningLoss(actor), StackelbergSmoothness(actor, **kw)
    for loss in (bc, reg):
        loss.set_keys(clean_action="clean_action")

    def objective():
        gen.manual_seed(SEED)
        shared_td = _with_clean(actor, td)
        return bc(shared_td)["loss_bc"] + reg(shared_td)["loss_smooth"]

    for p in params:
        p.grad = None
    objective().backward()
    grads = [p.grad.clone() for p in params]
    dirs = [torch.randn_like(p) for p in params]
    h = 1e-5
    with torch.no_grad():
        for p, v in zip(params, dirs, strict=True):
            p.add_(h * v)
        plus = objective().item()
        for p, v in zip(params, dirs, strict=True):
            p.sub_(2 * h * v)
        minus = objective().item()
        for p, v in zip(params, dirs, strict=True):
            p.add_(h * v)
    fd = (plus - minus) / (2 * h)
    an = float(sum((g * v).sum() for g, v in zip(grads, dirs, strict=True)))
    assert abs(fd - an) / abs(an) < 1e-6


def test_clean_action_key_unset_or_absent_computes_pi_x_and_bad_entries_raise():
    actor, td, gen, kw = _setup("adversarial")
    plain = AdversarialSmoothness(actor, **kw)
    keyed = AdversarialSmoothness(actor, **kw)
    keyed.set_keys(clean_action="clean_action")
    assert "clean_action" not in keyed.in_keys  # optional: not a required input
    gen.manual_seed(SEED)
    ref = plain(td)["loss_smooth"]
    gen.manual_seed(SEED)
    torch.testing.assert_close(keyed(td)["loss_smooth"], ref)  # key set, entry absent
    # an unset key ignores a "clean_action" entry
    junk = td.clone().set("clean_action", torch.zeros(td.shape[0], 3, dtype=torch.float64))
    gen.manual_seed(SEED)
    torch.testing.assert_close(plain(junk)["loss_smooth"], ref)
    # a detached π(x) would drop ∂π(x)/∂W: refused while gradients are recorded
    detached = td.clone().set("clean_action", actor(td.select("observation"))["action"].detach())
    with pytest.raises(ValueError, match=r"clean_action.*does not require grad"):
        keyed(detached)
    with torch.no_grad():  # evaluation: fine
        assert torch.isfinite(keyed(detached)["loss_smooth"])
    wrong = TensorDict(observation=td["observation"], clean_action=torch.zeros(4, 3).double())
    with pytest.raises(ValueError, match=r"clean_action 'clean_action' has shape \(4, 3\)"):
        keyed(wrong)
    nan = _with_clean(actor, td)
    nan.set("clean_action", nan["clean_action"] * float("nan"))
    with pytest.raises(ValueError, match=r"clean_action.*non-finite"):
        keyed(nan)


def test_actor_subclasses_and_hooks_keep_the_tensordict_path():
    """Only a plain TensorDictModule is evaluated as its module; others see their TensorDict."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(5, 8), nn.Tanh(), nn.Linear(8, 3)).double()
    td = _setup("adversarial")[1]
    kw = dict(epsilon=0.2, step_size=1.0, num_steps=1, init_std=0.1, generator=torch.Generator())
    plain = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    hooked = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    seen = []
    hooked.register_forward_hook(lambda mod, args, out: seen.append(type(args[0]).__name__))
    actor = Actor(net, in_keys=["observation"])  # a TorchRL subclass
    values = []
    for a in (plain, hooked, actor):
        kw["generator"].manual_seed(SEED)
        values.append(VeronicaLoss(a, regularizer="stackelberg", **kw)(td)["loss_smooth"])
    assert seen and set(seen) == {"TensorDict"}  # the hook ran on every evaluation
    for v in values[1:]:
        torch.testing.assert_close(v, values[0], rtol=1e-12, atol=1e-14)
