"""LossModule behaviour: keys, input safety, dtypes, determinism, composition, bad input."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import BCLoss

from torchrl_veronica.modules import make_policy
from torchrl_veronica.objectives import (
    AdversarialSmoothness,
    BehaviorCloningLoss,
    GaussianSmoothness,
    JacobianSmoothness,
    StackelbergSmoothness,
    VeronicaLoss,
)

REGULARIZERS = [
    GaussianSmoothness,
    AdversarialSmoothness,
    StackelbergSmoothness,
    JacobianSmoothness,
]
ALL = [BehaviorCloningLoss, VeronicaLoss, *REGULARIZERS]


def _kw(cls):
    if cls in (AdversarialSmoothness, StackelbergSmoothness):
        return dict(epsilon=0.1, init_std=0.05, step_size=0.5, num_steps=2)
    if cls is GaussianSmoothness:
        return dict(init_std=0.05)
    if cls is VeronicaLoss:
        return dict(regularizer="stackelberg", epsilon=0.1, init_std=0.05, step_size=0.5)
    return {}


def _batch(n=16, d_in=5, d_out=3, dtype=torch.float32):
    return TensorDict(
        observation=torch.randn(n, d_in, dtype=dtype),
        action=torch.randn(n, d_out, dtype=dtype),
        batch_size=[n],
    )


def _loss_sum(out):
    return sum(v for k, v in out.items() if k.startswith("loss_"))


@pytest.mark.parametrize("cls", ALL)
def test_input_not_mutated_and_keys_unchanged(cls):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    td = _batch()
    before = td.clone()
    out = cls(actor, **_kw(cls))(td)
    assert set(td.keys()) == {"observation", "action"}
    for k in before.keys():
        torch.testing.assert_close(td[k], before[k], rtol=0, atol=0)
    assert out.batch_size == torch.Size([])
    assert all(v.dim() == 0 for v in out.values())


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtypes_and_leading_batch_dims(cls, dtype):
    actor = make_policy("mlp", 5, 3, hidden=(8,)).to(dtype)
    td = _batch(n=6, dtype=dtype).reshape(2, 3)  # [B, T] trajectories
    out = cls(actor, **_kw(cls))(td)
    for v in out.values():
        assert v.dtype == dtype and bool(torch.isfinite(v))
    _loss_sum(out).backward()


@pytest.mark.parametrize("cls", [GaussianSmoothness, AdversarialSmoothness, StackelbergSmoothness])
def test_deterministic_under_manual_seed_and_generator(cls):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    td = _batch()
    loss = cls(actor, **_kw(cls))
    torch.manual_seed(3)
    a = loss(td)["loss_smooth"]
    torch.manual_seed(3)
    b = loss(td)["loss_smooth"]
    c = loss(td)["loss_smooth"]
    assert a.item() == b.item() and a.item() != c.item()
    g = torch.Generator()
    gl = cls(actor, generator=g, **_kw(cls))
    g.manual_seed(9)
    x = gl(td)["loss_smooth"]
    torch.manual_seed(123)  # the global RNG does not matter with an explicit generator
    g.manual_seed(9)
    assert gl(td)["loss_smooth"].item() == x.item()


def test_set_keys_remaps_observation_expert_and_prediction_keys():
    net = make_policy("mlp", 5, 3, hidden=(8,)).module
    actor = TensorDictModule(net, in_keys=[("agent", "obs")], out_keys=["pred"])
    td = TensorDict(
        {("agent", "obs"): torch.randn(16, 5), "expert": torch.randn(16, 3)}, batch_size=[16]
    )
    ref = ((net(td["agent", "obs"]) - td["expert"]) ** 2).sum(-1).mean()
    bc = BehaviorCloningLoss(actor)
    with pytest.raises(KeyError, match="observation"):
        bc(td)
    bc.set_keys(observation=("agent", "obs"), action="expert", policy_action="pred")
    torch.testing.assert_close(bc(td)["loss_bc"], ref)
    assert set(bc.in_keys) == {("agent", "obs"), "expert"}
    for cls in REGULARIZERS:
        reg = cls(actor, **_kw(cls))
        reg.set_keys(observation=("agent", "obs"), policy_action="pred")
        assert bool(torch.isfinite(reg(td)["loss_smooth"]))
    v = VeronicaLoss(actor, **_kw(VeronicaLoss))
    v.set_keys(observation=("agent", "obs"), action="expert", policy_action="pred")
    torch.testing.assert_close(v(td)["loss_bc"], ref)
    with pytest.raises(ValueError, match="not an accepted"):
        v.set_keys(nonsense="x")


def test_actor_with_extra_in_keys_gets_them_unperturbed():
    """Only the observation is perturbed; other actor inputs are copied from the batch."""

    class Net(torch.nn.Module):
        def forward(self, obs, goal):
            return torch.tanh(obs).sum(-1, keepdim=True) * 0 + goal  # independent of obs

    actor = TensorDictModule(Net(), in_keys=["observation", "goal"], out_keys=["action"])
    td = _batch().set("goal", torch.randn(16, 3))
    out = AdversarialSmoothness(actor, epsilon=0.1, init_std=0.1)(td)
    assert out["loss_smooth"].item() == 0.0
    bc = BehaviorCloningLoss(actor)(td)["loss_bc"]
    torch.testing.assert_close(bc, ((td["goal"] - td["action"]) ** 2).sum(-1).mean())
    with pytest.raises(KeyError, match="goal"):
        BehaviorCloningLoss(actor)(td.exclude("goal"))


@pytest.mark.filterwarnings("ignore:The name target_actor_network_params:UserWarning")
def test_composes_with_torchrl_bcloss_and_trains_on_fixed_batch():
    torch.manual_seed(0)
    actor = make_policy("mlp", 5, 3, hidden=(32, 32))
    td = _batch(n=64)
    bc = BCLoss(actor)
    smooth = AdversarialSmoothness(actor, alpha=1.0, epsilon=0.05, init_std=0.01, step_size=0.1)
    sar = StackelbergSmoothness(actor, alpha=1.0, epsilon=0.05, init_std=0.01, step_size=0.1)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    params = {id(p) for p in actor.parameters()}
    assert params == {id(p) for p in smooth.parameters()}  # shared, not copied

    def total():
        out = bc(td).update(smooth(td)).update({"loss_sar": sar(td)["loss_smooth"]})
        return _loss_sum(out)

    first = total().item()
    for _ in range(60):
        opt.zero_grad()
        total().backward()
        opt.step()
    assert total().item() < 0.5 * first


def test_veronica_module_conversion_and_regularizer_instance():
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    loss = VeronicaLoss(actor, regularizer="adversarial", epsilon=0.1)
    loss.double()
    assert all(p.dtype == torch.float64 for p in actor.parameters())
    out = loss(_batch(dtype=torch.float64))
    assert out["loss_bc"].dtype == torch.float64
    inst = StackelbergSmoothness(actor, epsilon=0.2, num_steps=2)
    v = VeronicaLoss(actor, regularizer=inst)
    assert v.regularizer is inst
    assert set(v.out_keys) == {"loss_bc", "loss_smooth", "r_adv", "delta_norm", "lipschitz"}


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("cls", ALL)
def test_cuda(cls):
    actor = make_policy("mlp", 5, 3, hidden=(8,)).cuda()
    kw = _kw(cls)
    if cls is not BehaviorCloningLoss and cls is not JacobianSmoothness:
        kw["generator"] = torch.Generator().manual_seed(0)  # CPU generator, CUDA data
    out = cls(actor, **kw)(_batch().cuda())
    assert all(v.device.type == "cuda" for v in out.values())
    _loss_sum(out).backward()


BAD_HYPER = [
    ("alpha", -1.0),
    ("alpha", math.nan),
    ("epsilon", -0.1),
    ("init_std", -1.0),
    ("step_size", -1.0),
    ("num_steps", -1),
    ("num_steps", 1.5),
    ("num_steps", True),
    ("follower", "rmsprop"),
    ("generator", 3),
    ("check_finite", "yes"),
]


@pytest.mark.parametrize("name,value", BAD_HYPER)
@pytest.mark.parametrize("cls", [AdversarialSmoothness, StackelbergSmoothness, VeronicaLoss])
def test_bad_hyper_parameters_raise_value_error_naming_them(cls, name, value):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    kw = {"regularizer": "adversarial"} if cls is VeronicaLoss else {}
    with pytest.raises(ValueError, match=name):
        cls(actor, **kw, **{name: value})


@pytest.mark.parametrize("name,value", [("alpha", -1.0), ("init_std", -0.5), ("epsilon", -1.0)])
def test_bad_gaussian_and_jacobian_parameters(name, value):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    with pytest.raises(ValueError, match=name):
        GaussianSmoothness(actor, **{name: value})
    if name == "alpha":
        with pytest.raises(ValueError, match="alpha"):
            JacobianSmoothness(actor, alpha=value)


def test_hyper_parameters_are_keyword_only_and_actor_is_checked():
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    with pytest.raises(TypeError):
        AdversarialSmoothness(actor, 1.0)
    with pytest.raises(ValueError, match="actor_network"):
        AdversarialSmoothness(torch.nn.Linear(5, 3))


def test_veronica_bad_regularizer_arguments():
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    with pytest.raises(ValueError, match="regularizer"):
        VeronicaLoss(actor, regularizer="tangent")
    with pytest.raises(ValueError, match="regularizer"):
        VeronicaLoss(actor, regularizer=3)
    with pytest.raises(ValueError, match="epsilon"):
        VeronicaLoss(actor, regularizer="jacobian", epsilon=0.1)
    with pytest.raises(ValueError, match="alpha"):
        VeronicaLoss(actor, regularizer="none", alpha=1.0)
    other = make_policy("mlp", 5, 3, hidden=(8,))
    with pytest.raises(ValueError, match="same actor"):
        VeronicaLoss(actor, regularizer=AdversarialSmoothness(other))
    with pytest.raises(ValueError, match="epsilon"):
        VeronicaLoss(actor, regularizer=AdversarialSmoothness(actor), epsilon=0.1)


@pytest.mark.parametrize("cls", ALL)
def test_missing_keys_raise_key_error_naming_them(cls):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    loss = cls(actor, **_kw(cls))
    td = _batch()
    with pytest.raises(KeyError, match="'observation'"):
        loss(td.exclude("observation"))
    if cls in (BehaviorCloningLoss, VeronicaLoss):
        with pytest.raises(KeyError, match="'action'"):
            loss(td.exclude("action"))
    bad_actor = TensorDictModule(actor.module, in_keys=["observation"], out_keys=["other"])
    with pytest.raises(KeyError, match="policy_action"):
        cls(bad_actor, **_kw(cls))(td)


@pytest.mark.parametrize("cls", ALL)
def test_non_finite_inputs_and_losses(cls):
    actor = make_policy("mlp", 5, 3, hidden=(8,))
    loss = cls(actor, **_kw(cls))
    td = _batch()
    bad = td.clone()
    bad["observation"][3, 1] = math.nan
    with pytest.raises(ValueError, match=r"observation.*non-finite"):
        loss(bad)
    if cls in (BehaviorCloningLoss, VeronicaLoss):
        bad = td.clone()
        bad["action"][0, 0] = math.inf
        with pytest.raises(ValueError, match=r"action.*non-finite"):
            loss(bad)
        with pytest.raises(ValueError, match="shape"):
            loss(td.clone().set("action", torch.zeros(16, 2)))
    with pytest.raises(ValueError, match="floating-point"):
        loss(td.clone().set("observation", torch.zeros(16, 5, dtype=torch.long)))
    with torch.no_grad():
        next(actor.parameters()).fill_(math.nan)
    with pytest.raises(FloatingPointError, match="loss_"):
        loss(td)
    unchecked = cls(actor, check_finite=False, **_kw(cls))
    out = unchecked(td)
    assert not bool(torch.isfinite(_loss_sum(out)))
    with pytest.raises(ValueError, match="TensorDict"):
        loss({"observation": torch.zeros(2, 5)})


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_composes_with_torchrl_td3_actor_loss():
    """loss_actor (−Q(s, π(s)) of a fixed critic) + loss_smooth falls when training the actor."""
    from torchrl.data import Bounded
    from torchrl.modules import ValueOperator
    from torchrl.objectives import TD3Loss

    torch.manual_seed(0)
    actor = make_policy("mlp", 5, 3, hidden=(32, 32), action_low=-1.0, action_high=1.0)

    class Critic(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.net = torch.nn.Sequential(
                torch.nn.Linear(8, 32), torch.nn.Tanh(), torch.nn.Linear(32, 1)
            )

        def forward(self, obs, act):
            return self.net(torch.cat([obs, act], -1))

    critic = ValueOperator(Critic(), in_keys=["observation", "action"])
    spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
    td3 = TD3Loss(actor, critic, action_spec=spec)
    smooth = StackelbergSmoothness(actor, epsilon=0.05, init_std=0.01, step_size=0.1)
    td = _batch(n=64)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-2)

    def total():
        return td3.actor_loss(td)[0] + smooth(td)["loss_smooth"]

    first = total().item()
    for _ in range(40):
        opt.zero_grad()
        total().backward()
        opt.step()
    assert total().item() < first - 0.1 * abs(first)
