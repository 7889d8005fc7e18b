import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.record.loggers import CSVLogger

from torchrl_veronica.objectives import BehaviorCloningLoss, VeronicaLoss
from torchrl_veronica.training import PolicyLearner


class FakeBuffer:
    """Minimal DemonstrationBuffer stand-in: shuffled minibatches without replacement."""

    def __init__(self, td, batch_size, on_epoch=None, fail_after=None):
        self.td, self.batch_size, self.on_epoch, self.fail_after = (
            td,
            batch_size,
            on_epoch,
            fail_after,
        )
        self.batches = 0

    def __len__(self):
        return self.td.shape[0]

    def epoch(self, generator=None):
        if self.on_epoch is not None:
            self.on_epoch()
        perm = torch.randperm(len(self), generator=generator)
        for i in range(0, len(self), self.batch_size):
            if self.fail_after is not None and self.batches >= self.fail_after:
                raise RuntimeError("simulated crash")
            self.batches += 1
            yield self.td[perm[i : i + self.batch_size]]


def _data(n=96, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 3, generator=g)
    w = torch.tensor([[1.0, -2.0, 0.5]])
    return TensorDict({"observation": obs, "action": obs @ w.T + 0.3}, batch_size=[n])


def _policy(seed=0):
    torch.manual_seed(seed)
    return TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["action"])


def _weights(policy):
    return torch.cat([p.detach().flatten().clone() for p in policy.parameters()])


def test_training_fits_linear_target():
    policy = _policy()
    learner = PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=60, lr=5e-2, weight_decay=0)
    hist = learner.fit(FakeBuffer(_data(), 32))
    assert len(hist) == 60 and hist[-1]["loss_bc"] < 0.05 * hist[0]["loss_bc"]
    w = _weights(policy)
    torch.testing.assert_close(w, torch.tensor([1.0, -2.0, 0.5, 0.3]), atol=0.1, rtol=0)


def test_model_averaging_is_the_mean_of_the_last_quarter():
    epochs = 8
    # reference: no averaging; snapshot weights at the end of every epoch
    policy = _policy()
    snaps = []
    buf = FakeBuffer(_data(), 32, on_epoch=lambda: snaps.append(_weights(policy)))
    PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=epochs, averaging_fraction=0).fit(buf)
    snaps = [*snaps[1:], _weights(policy)]  # weights after epochs 0..7
    expected = torch.stack(snaps[-2:]).mean(0)  # last quarter of 8 epochs = 2 epochs
    policy2 = _policy()
    learner = PolicyLearner(policy2, BehaviorCloningLoss(policy2), epochs=epochs)
    assert learner.num_averaged_epochs == 2
    learner.fit(FakeBuffer(_data(), 32))
    torch.testing.assert_close(_weights(policy2), expected, rtol=0, atol=1e-7)


def test_grad_clipping_bounds_the_step_gradient(monkeypatch):
    norms = []
    orig = torch.optim.AdamW.step

    def spy(self, *a, **k):
        grads = [p.grad for g in self.param_groups for p in g["params"] if p.grad is not None]
        norms.append(torch.linalg.vector_norm(torch.stack([x.norm() for x in grads])).item())
        return orig(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", spy)
    policy = _policy()
    PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=2, grad_clip=0.01).fit(
        FakeBuffer(_data(), 32)
    )
    assert len(norms) == 6 and max(norms) <= 0.01 + 1e-6
    norms.clear()
    policy = _policy()
    PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=2).fit(FakeBuffer(_data(), 32))
    assert max(norms) > 0.1


@pytest.mark.parametrize("regularizer", ["none", "stackelberg"])
def test_resume_after_crash_equals_uninterrupted(tmp_path, regularizer):
    def make(seed):
        policy = _policy(seed)
        kwargs = {} if regularizer == "none" else {"epsilon": 0.05, "num_steps": 2}
        loss = VeronicaLoss(policy, regularizer=regularizer, **kwargs)
        return policy, loss

    policy, loss = make(0)
    PolicyLearner(policy, loss, epochs=5, seed=3).fit(FakeBuffer(_data(), 32), tag="it1")
    reference = _weights(policy)

    ckpt = tmp_path / "learner.pt"
    policy, loss = make(0)
    learner = PolicyLearner(policy, loss, epochs=5, seed=3, checkpoint_path=ckpt)
    with pytest.raises(RuntimeError, match="simulated crash"):
        learner.fit(FakeBuffer(_data(), 32, fail_after=10), tag="it1")  # dies in epoch 3
    assert torch.load(ckpt, weights_only=False)["epochs_done"] == 3
    policy, loss = make(123)  # a fresh process would start from other weights
    hist = PolicyLearner(policy, loss, epochs=5, seed=3, checkpoint_path=ckpt).fit(
        FakeBuffer(_data(), 32), tag="it1"
    )
    assert len(hist) == 5
    assert torch.equal(_weights(policy), reference)
    # a finished update is returned as is; another tag starts afresh
    again = _weights(policy)
    PolicyLearner(policy, loss, epochs=5, seed=3, checkpoint_path=ckpt).fit(
        FakeBuffer(_data(), 32, fail_after=0), tag="it1"
    )
    assert torch.equal(_weights(policy), again)


def test_logger_and_validation(tmp_path):
    policy = _policy()
    logger = CSVLogger("variant", log_dir=str(tmp_path))
    PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=3, logger=logger).fit(
        FakeBuffer(_data(), 32), tag="it1"
    )
    csv = tmp_path / "variant" / "scalars" / "it1" / "loss_bc.csv"
    lines = csv.read_text().strip().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["0", "1", "2"]
    with pytest.raises(ValueError, match="epochs"):
        PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=0)
    with pytest.raises(ValueError, match="grad_clip"):
        PolicyLearner(policy, BehaviorCloningLoss(policy), grad_clip=-1.0)
    other = copy.deepcopy(policy)
    with pytest.raises(ValueError, match="share"):
        PolicyLearner(policy, BehaviorCloningLoss(other))


def test_resume_refuses_a_checkpoint_of_other_settings(tmp_path):
    """The per-epoch checkpoint records ``settings``; an update resumed under others (same tag)
    is refused naming the key, so it never continues from epochs trained differently."""
    from torchrl_veronica._utils import StaleCheckpointError

    ckpt = tmp_path / "learner.pt"
    policy = _policy()
    learner = PolicyLearner(
        policy,
        BehaviorCloningLoss(policy),
        epochs=3,
        checkpoint_path=ckpt,
        settings={"learner": {"lr": 1e-3, "epochs": 3}},
    )
    with pytest.raises(RuntimeError, match="simulated crash"):
        learner.fit(FakeBuffer(_data(), 32, fail_after=4), tag="it1")
    assert torch.load(ckpt, weights_only=True)["settings"]["learner"]["lr"] == 1e-3
    policy = _policy()
    other = PolicyLearner(
        policy,
        BehaviorCloningLoss(policy),
        epochs=3,
        checkpoint_path=ckpt,
        settings={"learner": {"lr": 1e-2, "epochs": 3}},
    )
    with pytest.raises(StaleCheckpointError, match=r"learner\.lr=0\.001.*learner\.lr=0\.01"):
        other.fit(FakeBuffer(_data(), 32), tag="it1")
    assert len(other.fit(FakeBuffer(_data(), 32), tag="it2")) == 3  # another update: afresh
