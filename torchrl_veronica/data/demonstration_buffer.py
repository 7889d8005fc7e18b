"""Replay buffer of per-step demonstration samples (teacher output → behaviour cloning).

A torchrl ``TensorDictReplayBuffer`` on ``LazyTensorStorage`` (memory) or ``LazyMemmapStorage``
(disk) with ``SamplerWithoutReplacement`` so one :meth:`DemonstrationBuffer.epoch` visits every
stored sample exactly once. :meth:`dumps` writes atomically: into a temporary sibling folder that
is renamed onto ``path`` only when complete, so an interrupted write leaves the previous copy.
:meth:`loads` reads back only JSON metadata and raw memory-mapped tensors, never a pickle (a
dumped buffer is part of a run folder, which people share).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    SamplerWithoutReplacement,
    TensorDictReplayBuffer,
)

from .._utils import (
    check_choice,
    check_free_space,
    folder_error,
    make_run_folder,
    make_temp_dir,
)
from .demonstration_schema import DEMONSTRATION_KEYS, validate_demonstrations

__all__ = ["DemonstrationBuffer", "storage_bytes"]

_META = "demonstration_buffer.json"
_RB = "replay_buffer"
_MIN_CAPACITY = 1024
#: torchrl's sampler/writer state and metadata files of a dumped buffer, and a filesystem
#: block per memory-mapped file (an upper estimate)
_DUMP_OVERHEAD = 64 << 10


def _allocation(num_samples: int, allocated: int = _MIN_CAPACITY) -> int:
    """The storage capacity :meth:`DemonstrationBuffer.extend` grows to for ``num_samples``."""
    return allocated if num_samples <= allocated else max(2 * allocated, num_samples)


def storage_bytes(num_samples: int, sample_bytes: int, *, allocated: int | None = None) -> int:
    """Bytes a buffer of ``num_samples`` samples of ``sample_bytes`` each writes when dumped
    (or holds in disk storage): its whole capacity, which grows by doubling from 1024, plus
    torchrl's index (8 bytes a sample) and metadata.

    Examples:
        >>> storage_bytes(60, 88)  # 60 samples fill 1024 slots of 88 + 8 bytes
        163840
    """
    capacity = _allocation(int(num_samples)) if allocated is None else int(allocated)
    return capacity * (int(sample_bytes) + 8) + _DUMP_OVERHEAD


def _dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


class DemonstrationBuffer:
    """Demonstrations as per-step samples, sampled epoch-wise without replacement.

    Args:
        storage: ``"memory"`` (``LazyTensorStorage``) or ``"disk"`` (``LazyMemmapStorage``).
        path: folder for the disk storage's memory-mapped files (a temporary folder if ``None``).
        batch_size: minibatch size of :meth:`epoch` (the last minibatch may be smaller).
        capacity: maximum number of samples (oldest are overwritten beyond it, torchrl's
            round-robin writer); ``None`` grows the storage as needed.
        device: where the memory storage lives (``None``: the CPU), e.g. the policy's GPU, so
            that minibatches are not moved one by one; the disk storage stays on the CPU.
        transform: a TorchRL ``Transform`` applied to every sampled minibatch (e.g.
            :class:`~torchrl_veronica.data.FeedbackNoise`); the stored samples stay as they are.

    Examples:
        >>> from tensordict import TensorDict
        >>> buf = DemonstrationBuffer(batch_size=4)
        >>> buf.extend(TensorDict({"observation": torch.zeros(2, 5, 3),
        ...     "action": torch.zeros(2, 5, 1), "goal": torch.zeros(2, 5, 1),
        ...     "trajectory_id": torch.arange(2).repeat_interleave(5).view(2, 5),
        ...     "time_index": torch.arange(5).repeat(2, 1), "cost": torch.zeros(2, 5)}, [2, 5]))
        >>> len(buf), [len(b) for b in buf.epoch()]
        (10, [4, 4, 2])
    """

    def __init__(
        self,
        *,
        storage: str = "memory",
        path: str | os.PathLike | None = None,
        batch_size: int = 256,
        capacity: int | None = None,
        device: str | torch.device | None = None,
        transform=None,
    ) -> None:
        self.storage_kind = check_choice("storage", storage, ("memory", "disk"))
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
        if capacity is not None and int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1 or None, got {capacity!r}")
        self.batch_size = int(batch_size)
        self.capacity = None if capacity is None else int(capacity)
        self.path = None if path is None else Path(path)
        self.device = torch.device("cpu" if device is None else device)
        self.transform = transform
        self._dims: dict[str, int] | None = None
        self._dtypes: dict[str, torch.dtype] | None = None
        self._allocated = self.capacity or _MIN_CAPACITY
        self._scratch: Path | None = None
        self._sample_bytes = 0
        self._rb = self._make_buffer(self._allocated)

    # ------------------------------------------------------------------ storage
    def _make_buffer(self, capacity: int) -> TensorDictReplayBuffer:
        if self.storage_kind == "memory":
            storage = LazyTensorStorage(capacity, device=self.device)
        else:
            if self.path is None:
                scratch = Path(tempfile.mkdtemp(prefix="demonstrations-"))
            else:
                self.path.mkdir(parents=True, exist_ok=True)
                scratch = self.path / f"storage-{uuid.uuid4().hex[:8]}"
            self._scratch = scratch
            storage = LazyMemmapStorage(capacity, scratch_dir=scratch)
        return TensorDictReplayBuffer(
            storage=storage,
            sampler=SamplerWithoutReplacement(drop_last=False, shuffle=True),
            batch_size=self.batch_size,
            transform=self.transform,
        )

    @property
    def replay_buffer(self) -> TensorDictReplayBuffer:
        """The underlying torchrl ``TensorDictReplayBuffer``."""
        return self._rb

    def __len__(self) -> int:
        return len(self._rb)

    def as_tensordict(self) -> TensorDictBase:
        """All stored samples ``[M]`` in storage order (a copy, without torchrl's ``index``)."""
        if len(self) == 0:
            raise ValueError("the buffer is empty")
        return self._rb.storage.get(torch.arange(len(self))).clone().exclude("index")

    def empty(self) -> None:
        """Remove every sample (dims and dtypes may change on the next :meth:`extend`)."""
        old_scratch = self._scratch
        self._dims = self._dtypes = None
        self._sample_bytes = 0
        self._allocated = self.capacity or _MIN_CAPACITY
        self._rb = self._make_buffer(self._allocated)
        if old_scratch is not None and old_scratch != self._scratch:
            shutil.rmtree(old_scratch, ignore_errors=True)

    def _grow(self, needed: int) -> None:
        data = self.as_tensordict() if len(self) else None
        old_scratch = self._scratch
        self._allocated = max(2 * self._allocated, needed)
        self._rb = self._make_buffer(self._allocated)
        if data is not None:
            self._rb.extend(data)
        if old_scratch is not None and old_scratch != self._scratch:
            shutil.rmtree(old_scratch, ignore_errors=True)

    # ------------------------------------------------------------------ writing / reading
    def extend(self, td: TensorDictBase) -> None:
        """Validate ``td [N, T]`` or ``[M]`` (``validate_demonstrations``) and append its steps."""
        dims = self._dims or {}
        flat = validate_demonstrations(
            td,
            obs_dim=dims.get("observation"),
            action_dim=dims.get("action"),
            goal_dim=dims.get("goal"),
            dtypes=self._dtypes,
        )
        if self._dims is None:
            self._dims = {
                k: int(flat.get(k).shape[-1]) for k, (_, f) in DEMONSTRATION_KEYS.items() if f
            }
            self._dtypes = {k: flat.get(k).dtype for k in DEMONSTRATION_KEYS}
        flat = flat.to("cpu").exclude("index")
        if not self._sample_bytes:
            self._sample_bytes = sum(
                t[0].numel() * t.element_size()
                for t in flat.values(include_nested=True, leaves_only=True)
            )
        n = len(self) + flat.numel()
        grows = self.capacity is None and n > self._allocated
        if self.storage_kind == "disk" and (grows or len(self) == 0):
            # a new memory-mapped storage: on a full disk its writes would die of SIGBUS
            capacity = self.capacity or _allocation(n, self._allocated)
            need = storage_bytes(n, self._sample_bytes, allocated=capacity)
            check_free_space(self._scratch.parent, need, "the demonstrations' disk storage")
        if grows:
            self._grow(n)
        self._rb.extend(flat)

    def epoch(self, generator: torch.Generator | None = None) -> Iterator[TensorDictBase]:
        """Yield minibatches ``[≤ batch_size]`` covering every stored sample exactly once.

        Args:
            generator: seeds the shuffling (``torch.randperm``) for reproducible epochs.
        """
        if len(self) == 0:
            return
        if generator is not None:
            self._rb.set_rng(generator)
        self._rb.sampler._empty()  # start a fresh permutation for this epoch
        while not self._rb.sampler.ran_out:
            yield self._rb.sample().exclude("index")
        self._rb.sampler._empty()

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """One random minibatch (without replacement within the current epoch)."""
        return self._rb.sample(batch_size).exclude("index")

    # ------------------------------------------------------------------ persistence
    def _metadata(self) -> dict:
        return {
            "format": 1,
            "length": len(self),
            "batch_size": self.batch_size,
            "capacity": self.capacity,
            "allocated": self._allocated,
            "storage": self.storage_kind,
            "dims": self._dims,
            "dtypes": None
            if self._dtypes is None
            else {k: _dtype_name(v) for k, v in self._dtypes.items()},
        }

    def nbytes(self) -> int:
        """About what :meth:`dumps` writes (:func:`storage_bytes`)."""
        return storage_bytes(len(self), self._sample_bytes, allocated=self._allocated)

    def dumps(self, path: str | os.PathLike) -> Path:
        """Write the buffer to folder ``path`` atomically (temp sibling folder, then rename).

        Free space for :meth:`nbytes` is checked first: the storage is written through memory
        maps, which a full disk would kill with SIGBUS instead of an error. A refusal by the
        filesystem (``ENOSPC`` included) removes the temporary folder and raises the named
        :class:`~torchrl_veronica._utils.RunFolderError` (``DiskSpaceError`` when full).
        """
        path = Path(path)
        make_run_folder(path.parent)
        what = f"the demonstrations {path.name!r}"
        check_free_space(path.parent, self.nbytes(), what)
        try:
            tmp = make_temp_dir(path)
        except OSError as err:
            raise folder_error(err, path, self.nbytes(), what) from err
        try:
            if len(self):
                self._rb.dumps(tmp / _RB)
            with open(tmp / _META, "w") as f:
                json.dump(self._metadata(), f)
                f.flush()
                os.fsync(f.fileno())
            if path.exists():
                old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
                os.replace(path, old)
                os.replace(tmp, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
        except OSError as err:
            shutil.rmtree(tmp, ignore_errors=True)
            raise folder_error(err, path, self.nbytes(), what) from err
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return path

    @classmethod
    def loads(
        cls,
        path: str | os.PathLike,
        *,
        storage: str | None = None,
        storage_path: str | os.PathLike | None = None,
    ) -> DemonstrationBuffer:
        """Read a buffer written by :meth:`dumps`.

        Args:
            path: the folder given to :meth:`dumps`.
            storage: ``"memory"`` or ``"disk"``; defaults to the saved buffer's kind.
            storage_path: folder of the new disk storage (temporary if ``None``).
        """
        path = Path(path)
        if not (path / _META).exists():
            # A crash between the two renames of dumps leaves the previous copy as .old-*.
            olds = sorted(path.parent.glob(f".{path.name}.old-*"))
            if not olds or not (olds[-1] / _META).exists():
                raise ValueError(f"no demonstration buffer found at {str(path)!r}")
            path = olds[-1]
        with open(path / _META) as f:
            meta = json.load(f)
        buf = cls(
            storage=storage or meta["storage"],
            path=storage_path,
            batch_size=meta["batch_size"],
            capacity=meta["capacity"],
        )
        if meta["length"]:
            buf._allocated = int(meta["allocated"])
            buf._rb = buf._make_buffer(buf._allocated)
            buf._rb.extend(_read_storage(path / _RB / "storage", int(meta["length"])))
            buf._dims = {k: int(v) for k, v in meta["dims"].items()}
            buf._dtypes = {k: getattr(torch, v) for k, v in meta["dtypes"].items()}
            one = buf._rb.storage.get(torch.zeros(1, dtype=torch.long)).exclude("index")
            buf._sample_bytes = sum(
                t[0].numel() * t.element_size()
                for t in one.values(include_nested=True, leaves_only=True)
            )
        return buf


def _read_storage(folder: Path, length: int) -> TensorDict:
    """The first ``length`` samples of torchrl's dumped storage ``folder``.

    Read as its ``meta.json`` and one raw memory map per key, not with torchrl's
    ``ReplayBuffer.loads``, which unpickles ``prefetch.pkl`` and so could run code from a shared
    run folder. The sampler and writer state are not read: :meth:`DemonstrationBuffer.epoch`
    starts each epoch from a fresh permutation and writing continues after the last sample.
    """
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"unreadable demonstration storage {str(folder)!r}: {err}") from err
    out = {}
    for key, entry in meta.items():
        if not isinstance(entry, dict) or key == "index":
            continue  # the tensordict's own shape/device/type fields; torchrl's index
        dtype = getattr(torch, str(entry.get("dtype", "")).removeprefix("torch."), None)
        shape = entry.get("shape")
        if not isinstance(dtype, torch.dtype) or not isinstance(shape, list):
            raise ValueError(
                f"demonstration storage {str(folder)!r}: key {key!r} has dtype "
                f"{entry.get('dtype')!r} and shape {shape!r}, expected a torch dtype and a list"
            )
        file = folder / f"{key}.memmap"
        expected = torch.Size(shape).numel() * torch.empty((), dtype=dtype).element_size()
        if expected == 0 and shape and shape[0] >= length:  # e.g. the cart-pole's goal [N, 0]:
            out[key] = torch.empty(length, *shape[1:], dtype=dtype)  # torchrl writes no file
            continue
        size = file.stat().st_size if file.is_file() else -1
        if size != expected or not shape or shape[0] < length:
            raise ValueError(
                f"demonstration storage file {str(file)!r} holds {size} bytes for shape {shape} "
                f"of {dtype} ({expected} expected, at least {length} rows): the folder is "
                "truncated or from another buffer; delete it and rerun the stage that wrote it"
            )
        mm = MemoryMappedTensor.from_filename(file, dtype=dtype, shape=torch.Size(shape))
        out[key] = mm[:length].clone()
    return TensorDict(out, batch_size=[length])
