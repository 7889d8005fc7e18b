"""learner.logger: csv | tensorboard | wandb through TorchRL's loggers; the scalars read back
from TensorBoard's event files and from wandb's offline run folder equal what the learner
logged (its per-epoch history)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_veronica.config import load_config
from torchrl_veronica.objectives import BehaviorCloningLoss
from torchrl_veronica.run import make_logger
from torchrl_veronica.training import PolicyLearner


class _Buffer:
    def __init__(self, td, batch_size):
        self.td, self.batch_size = td, batch_size

    def __len__(self):
        return self.td.shape[0]

    def epoch(self, generator=None):
        perm = torch.randperm(len(self), generator=generator)
        for i in range(0, len(self), self.batch_size):
            yield self.td[perm[i : i + self.batch_size]]


def _fit(logger, epochs=4):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(64, 3, generator=g)
    data = TensorDict({"observation": obs, "action": obs[:, :1] * 2 - 1}, batch_size=[64])
    policy = TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["action"])
    learner = PolicyLearner(policy, BehaviorCloningLoss(policy), epochs=epochs, logger=logger)
    return learner.fit(_Buffer(data, 16), tag="it0")


def _logger(kind, tmp_path):
    cfg = load_config(overrides=[f"learner.logger={kind}"])
    return make_logger(cfg, tmp_path, "adversarial")


def test_tensorboard_scalars_read_back(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = _logger("tensorboard", tmp_path)
    history = _fit(logger)
    logger.experiment.flush()
    acc = EventAccumulator(str(tmp_path / "logs" / "adversarial"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert sorted(tags) == sorted(f"it0/{k}" for k in history[0])
    for key in history[0]:
        events = acc.Scalars(f"it0/{key}")
        assert [e.step for e in events] == list(range(len(history)))
        want = [h[key] for h in history]
        assert [e.value for e in events] == pytest.approx(want, rel=1e-6)  # stored as float32
    assert len({h["loss_bc"] for h in history}) == len(history)  # a real curve, not constants


def _wandb_records(path):
    """The records of a ``.wandb`` file (a LevelDB-style log: a 7-byte ``:W&B`` header, then
    32 KiB blocks of ``crc32, length, type`` chunks: full, or first / middle / last)."""
    data = open(path, "rb").read()
    assert data[:4] == b":W&B"
    pos, block, buf = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        _crc, n, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if left < 7 or (kind == 0 and n == 0):  # block padding
            pos += left
            continue
        chunk, pos = data[pos + 7 : pos + 7 + n], pos + 7 + n
        if kind == 1:
            yield chunk
        elif kind == 2:
            buf = chunk
        elif kind == 3:
            buf += chunk
        elif kind == 4:
            yield buf + chunk


def _finished_wandb_records(path, timeout_s: float = 60.0) -> list:
    """The parsed records of a ``.wandb`` file once its ``exit`` record is written. wandb 0.31's
    ``finish()`` can return before its service has flushed the offline log (measured: 7 bytes,
    the header alone, right after ``finish()``; 5.7 kB three seconds later)."""
    from google.protobuf.message import DecodeError
    from wandb.proto import wandb_internal_pb2

    deadline = time.monotonic() + timeout_s
    while True:
        records = []
        try:
            for raw in _wandb_records(path):
                rec = wandb_internal_pb2.Record()
                rec.ParseFromString(raw)
                records.append(rec)
        except DecodeError:  # a record still being written
            records = []
        if any(r.WhichOneof("record_type") == "exit" for r in records):
            return records
        assert time.monotonic() < deadline, f"{path} has no exit record after {timeout_s} s"
        time.sleep(0.2)


def wandb_offline_check(tmp_path) -> None:
    """The offline run folder inside ``RUN/logs/wandb`` holds one history row per logged scalar
    with the learner's value and epoch (raises ``AssertionError`` otherwise)."""
    logger = _logger("wandb", tmp_path)
    history = _fit(logger)
    logger.experiment.finish()
    runs = sorted((tmp_path / "logs" / "wandb" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1, runs
    records = _finished_wandb_records(next(runs[0].glob("*.wandb")))
    got: dict[str, list] = {}
    for rec in records:
        if rec.WhichOneof("record_type") != "history":
            continue
        row = {
            it.key or "/".join(it.nested_key): json.loads(it.value_json) for it in rec.history.item
        }
        for key, value in row.items():
            if key.startswith("it0/") and key != "it0/step":
                got.setdefault(key[4:], []).append((row["it0/step"], value))
    assert sorted(got) == sorted(history[0]), (sorted(got), sorted(history[0]))
    for key, rows in got.items():
        assert rows == [(e, pytest.approx(h[key], rel=1e-12)) for e, h in enumerate(history)]


@pytest.mark.slow  # a fresh interpreter importing wandb and its service: CI
def test_wandb_offline_run_holds_the_logged_keys(tmp_path):
    """Offline (no account, nothing sent). Run in a fresh interpreter: wandb keeps
    process-global state (its service, the active run, ``WANDB_MODE``), and inside the full
    suite's process the records of this run were once missing from its file."""
    pytest.importorskip("wandb")
    env = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")}
    env["WANDB_SILENT"] = "true"
    code = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
        f"from pathlib import Path; import test_loggers as t; "
        f"t.wandb_offline_check(Path({str(tmp_path)!r}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]


def test_csv_is_the_default_and_unknown_loggers_are_named(tmp_path):
    from torchrl.record.loggers import CSVLogger

    assert isinstance(make_logger(load_config(), tmp_path, "none"), CSVLogger)
    with pytest.raises(ValueError, match=r"learner\.logger must be 'csv', 'tensorboard', 'wandb'"):
        load_config(overrides=["learner.logger=mlflow"])
