"""DemonstrationBuffer: epochs cover every sample once, exact round-trips, atomic writes, schema."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_veronica.data import DemonstrationBuffer, validate_demonstrations


def _demos(n=5, t=7, obs=4, nu=2, ng=3, offset=0):
    g = torch.Generator().manual_seed(offset)
    return TensorDict(
        {
            "observation": torch.randn(n, t, obs, generator=g),
            "action": torch.randn(n, t, nu, generator=g, dtype=torch.float64),
            "goal": torch.randn(n, 1, ng, generator=g).expand(n, t, ng).clone(),
            "trajectory_id": (torch.arange(n) + offset).view(n, 1).expand(n, t).clone(),
            "time_index": torch.arange(t).view(1, t).expand(n, t).clone(),
            "cost": torch.rand(n, 1, generator=g).expand(n, t).clone(),
        },
        [n, t],
    )


def _key(td):
    return (td["trajectory_id"] * 1000 + td["time_index"]).tolist()


@pytest.mark.parametrize("storage", ["memory", "disk"])
def test_epoch_covers_every_sample_exactly_once(storage, tmp_path):
    buf = DemonstrationBuffer(storage=storage, path=tmp_path / "s", batch_size=8)
    buf.extend(_demos(5, 7))
    buf.extend(_demos(2, 7, offset=10).reshape(-1))  # per-step samples [M] work too
    assert len(buf) == 49
    for _ in range(2):
        batches = list(buf.epoch())
        assert [len(b) for b in batches] == [8] * 6 + [1]
        seen = sorted([k for b in batches for k in _key(b)])
        expected = sorted(i * 1000 + j for i in [*range(5), 10, 11] for j in range(7))
        assert seen == expected
    # Samples keep their content: observation matches the source row.
    src = _demos(5, 7)
    b = next(iter(buf.epoch()))
    for tid, ti, obs in zip(b["trajectory_id"], b["time_index"], b["observation"], strict=True):
        if tid < 5:
            torch.testing.assert_close(obs, src["observation"][tid, ti], rtol=0, atol=0)


def test_epoch_order_seeded_by_generator():
    buf = DemonstrationBuffer(batch_size=10)
    buf.extend(_demos(4, 5))
    a = [_key(b) for b in buf.epoch(torch.Generator().manual_seed(1))]
    c = [_key(b) for b in buf.epoch(torch.Generator().manual_seed(1))]
    d = [_key(b) for b in buf.epoch(torch.Generator().manual_seed(2))]
    assert a == c and a != d


def test_growth_beyond_initial_allocation():
    buf = DemonstrationBuffer(batch_size=500)
    buf.extend(_demos(100, 8))  # 800
    buf.extend(_demos(50, 8, offset=100))  # 1200 > 1024 initial allocation
    assert len(buf) == 1200
    assert len(set([k for b in buf.epoch() for k in _key(b)])) == 1200


@pytest.mark.parametrize("storage", ["memory", "disk"])
def test_dumps_loads_round_trip_exactly(storage, tmp_path):
    buf = DemonstrationBuffer(storage=storage, path=tmp_path / "scratch", batch_size=6)
    buf.extend(_demos())
    buf.dumps(tmp_path / "demos")
    back = DemonstrationBuffer.loads(tmp_path / "demos")
    assert back.storage_kind == storage and back.batch_size == 6 and len(back) == len(buf)
    a, b = buf.as_tensordict(), back.as_tensordict()
    assert set(a.keys()) == set(b.keys())
    for k in a.keys():
        assert a[k].dtype == b[k].dtype
        assert torch.equal(a[k], b[k]), k
    assert sorted([k for x in back.epoch() for k in _key(x)]) == sorted(_key(a))
    # Loaded buffers keep validating against the saved dims/dtypes.
    with pytest.raises(ValueError, match="'observation'"):
        back.extend(_demos(obs=5))


@pytest.mark.parametrize("storage", ["memory", "disk"])
def test_dumps_loads_a_zero_width_goal(storage, tmp_path):
    """A task without a goal (the cart-pole: ``goal [N, 0]``): torchrl writes no memory map for
    the empty entry, and loading gives it back, empty, beside the other keys unchanged."""
    buf = DemonstrationBuffer(storage=storage, path=tmp_path / "scratch", batch_size=6)
    buf.extend(_demos(ng=0))
    buf.dumps(tmp_path / "demos")
    back = DemonstrationBuffer.loads(tmp_path / "demos").as_tensordict()
    a = buf.as_tensordict()
    assert back["goal"].shape == (35, 0) and back["goal"].dtype == a["goal"].dtype
    for k in a.keys():
        assert torch.equal(a[k], back[k]), k


def test_interrupted_write_leaves_previous_copy(tmp_path, monkeypatch):
    path = tmp_path / "demos"
    buf = DemonstrationBuffer(batch_size=4)
    buf.extend(_demos(3, 4))
    buf.dumps(path)
    buf.extend(_demos(3, 4, offset=3))

    from torchrl.data import TensorDictReplayBuffer

    real = TensorDictReplayBuffer.dumps

    def crash(self, p):
        real(self, p)  # files are half way there ...
        raise KeyboardInterrupt("simulated crash mid-write")

    monkeypatch.setattr(TensorDictReplayBuffer, "dumps", crash)
    with pytest.raises(KeyboardInterrupt):
        buf.dumps(path)
    monkeypatch.setattr(TensorDictReplayBuffer, "dumps", real)
    old = DemonstrationBuffer.loads(path)
    assert len(old) == 12 and sorted(_key(old.as_tensordict())) == sorted(
        _key(_demos(3, 4).reshape(-1))
    )
    assert [p.name for p in tmp_path.iterdir()] == ["demos"]  # no temp folders left
    buf.dumps(path)
    assert len(DemonstrationBuffer.loads(path)) == 24


def test_schema_errors_name_the_key():
    good = _demos()
    assert validate_demonstrations(good).batch_size == torch.Size([35])
    with pytest.raises(KeyError, match="'goal'"):
        validate_demonstrations(good.exclude("goal"))
    bad = good.clone()
    bad["cost"][0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"'cost'.*non-finite"):
        validate_demonstrations(bad)
    bad = good.clone()
    bad["observation"][1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match="'observation'"):
        DemonstrationBuffer().extend(bad)
    bad = good.clone()
    bad["trajectory_id"] = bad["trajectory_id"].float()
    with pytest.raises(ValueError, match=r"'trajectory_id'.*integer"):
        validate_demonstrations(bad)
    bad = good.clone()
    bad["time_index"] = torch.zeros(5, 7, 1, dtype=torch.long)
    with pytest.raises(ValueError, match=r"'time_index'.*shape"):
        validate_demonstrations(bad)
    with pytest.raises(ValueError, match=r"'action'.*last dim 3"):
        validate_demonstrations(good, action_dim=3)
    with pytest.raises(ValueError, match=r"'observation'.*float64"):
        validate_demonstrations(good, dtypes={"observation": torch.float64})
    with pytest.raises(ValueError, match="batch dims"):
        validate_demonstrations(good.unsqueeze(0))
    with pytest.raises(ValueError, match="storage"):
        DemonstrationBuffer(storage="cloud")
    with pytest.raises(ValueError, match="no demonstration buffer"):
        DemonstrationBuffer.loads("/nonexistent/demos")


class _Payload:
    """Unpickling this writes a file: the code a crafted ``prefetch.pkl`` would run."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (Path(self.target).write_text, ("pwned",))


@pytest.mark.parametrize("storage", ["memory", "disk"])
def test_loads_runs_no_pickle_from_the_folder(storage, tmp_path):
    """torchrl's dump holds pickles (``prefetch.pkl``): loading a shared folder must not run one."""
    import pickle

    buf = DemonstrationBuffer(storage=storage, path=tmp_path / "scratch", batch_size=6)
    buf.extend(_demos())
    folder = buf.dumps(tmp_path / "demos")
    pickles = list(folder.rglob("*.pkl"))
    assert pickles, "torchrl's dump layout changed: no pickle to plant"
    target = tmp_path / "executed"
    for p in pickles:
        p.write_bytes(pickle.dumps(_Payload(target)))
    back = DemonstrationBuffer.loads(folder)
    assert not target.exists()
    assert torch.equal(back.as_tensordict()["action"], buf.as_tensordict()["action"])


def test_truncated_storage_file_is_named(tmp_path):
    buf = DemonstrationBuffer(batch_size=6)
    buf.extend(_demos())
    folder = buf.dumps(tmp_path / "demos")
    file = folder / "replay_buffer" / "storage" / "action.memmap"
    file.write_bytes(file.read_bytes()[:-4])
    with pytest.raises(ValueError, match=r"action\.memmap.*truncated"):
        DemonstrationBuffer.loads(folder)
