"""Checkpoints as plain data: saved atomically, loaded without running code, and checked
against the settings they were computed under."""

from __future__ import annotations

import collections
import os
import warnings
from pathlib import Path

import numpy as np
import torch

from .atomic import atomic_write
from .errors import (
    CorruptCheckpointError,
    RunFolderError,
    StaleCheckpointError,
    UnsafeCheckpointError,
)


def payload_bytes(obj) -> int:
    """About what ``torch.save(obj)`` writes: every tensor storage once, plus 1 KiB per tensor
    and 64 KiB for the archive's records (an upper estimate)."""
    from tensordict import TensorDictBase

    seen: dict[int, int] = {}
    count = 0
    stack = [obj]
    while stack:
        o = stack.pop()
        if isinstance(o, torch.Tensor):
            storage = o.untyped_storage()
            seen[storage.data_ptr()] = storage.nbytes()
            count += 1
        elif isinstance(o, (dict, TensorDictBase)):
            stack.extend(o.values())
        elif isinstance(o, (list, tuple)):
            stack.extend(o)
    return sum(seen.values()) + 1024 * count + (64 << 10)


def _remedy(path: Path) -> str:
    if path.name == "evaluation.pt":
        return f"delete {str(path)!r} and run `veronica evaluate RUN_DIR` to recompute it"
    return (
        f"delete {str(path)!r} and resume (`veronica train RECIPE --run-dir RUN_DIR --resume`) "
        "to recompute that stage"
    )


def _plain(obj, where: str):
    """``obj`` as what ``torch.load(weights_only=True)`` rebuilds: tensors (plain
    ``torch.Tensor``), ``TensorDict`` of them, dicts, lists, tuples, ``str``/``int``/``float``/
    ``bool``/``None``, ``torch.Size``/``dtype``/``device``; numpy arrays and scalars become
    tensors and Python numbers; anything else raises ``TypeError`` naming ``where``. Tensors go
    to the CPU (a run folder trained on a GPU reads the same on any machine)."""
    from tensordict import TensorDict

    kind = type(obj)
    if obj is None or kind in (str, int, float, bool, torch.Size, torch.dtype, torch.device):
        return obj
    if isinstance(obj, torch.Tensor):
        t = obj if kind in (torch.Tensor, torch.nn.Parameter) else obj.as_subclass(torch.Tensor)
        return t.cpu()
    if kind is TensorDict:
        data = {k: _plain(v, f"{where}[{k!r}]") for k, v in obj.items()}
        return TensorDict(data, batch_size=obj.batch_size, device=obj.device and "cpu")
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):  # dict, OrderedDict (state dicts) keep their type
        out = {_plain(k, f"{where} key"): _plain(v, f"{where}[{k!r}]") for k, v in obj.items()}
        return type(obj)(out) if kind in (dict, collections.OrderedDict) else out
    if isinstance(obj, (list, tuple)):
        items = [_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return items if isinstance(obj, list) else tuple(items)
    raise TypeError(
        f"cannot save {where}: a {kind.__module__}.{kind.__qualname__} is not tensors or plain "
        "data, and torch.load(weights_only=True) would refuse the file; convert it first"
    )


def atomic_torch_save(obj, path: str | os.PathLike) -> Path:
    """``torch.save`` through :func:`atomic_write` of ``obj`` as plain data (:func:`_plain`),
    so that :func:`load_checkpoint` reads it without running code; free space for
    :func:`payload_bytes` is checked first (:class:`DiskSpaceError`)."""
    obj = _plain(obj, f"{str(path)!r}")

    def write(p: Path) -> None:
        with open(p, "wb") as f:  # a file object: a full disk raises OSError(ENOSPC)
            torch.save(obj, f)

    return atomic_write(path, write, nbytes=payload_bytes(obj))


def load_checkpoint(path: str | os.PathLike):
    """Read a file written by :func:`atomic_torch_save` without running code from it.

    ``torch.load(weights_only=True)``: tensors and plain data only; ``TensorDict`` is rebuilt by
    the reducers that ``tensordict`` itself allowlists (they build it from tensors, import
    nothing the file names). A file that needs anything else (a pickle that would call
    ``os.system``, say) raises :class:`UnsafeCheckpointError`, a truncated or foreign file
    :class:`CorruptCheckpointError`; both name the file and what to do.

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "x.pt"
        >>> _ = atomic_torch_save({"w": torch.ones(2), "n": 3}, p)
        >>> load_checkpoint(p)["n"]
        3
    """
    import pickle
    import re
    import zipfile

    import tensordict  # noqa: F401  (registers TensorDict's reducers as safe globals)

    path = Path(path)
    try:
        return torch.load(path, weights_only=True)
    except pickle.UnpicklingError as err:
        msg = str(err)
        found = re.search(r"GLOBAL ([\w.]+)", msg)
        with open(path, "rb") as f:
            head = f.read(2)
        if found is None and not zipfile.is_zipfile(path) and head[:1] != b"\x80":
            raise CorruptCheckpointError(
                f"{str(path)!r} is not a checkpoint (unreadable pickle data): {_remedy(path)}"
            ) from None
        what = f"the global {found.group(1)}" if found else "pickle instructions beyond plain data"
        raise UnsafeCheckpointError(
            f"refused to load {str(path)!r}: it needs {what}, so loading it could run code "
            "(torchrl_veronica writes only tensors and plain data). Do not use run folders "
            f"from sources you do not trust; if this is your own run, {_remedy(path)}"
        ) from None
    except (FileNotFoundError, IsADirectoryError):
        raise
    except PermissionError as err:
        raise RunFolderError(
            f"cannot read {str(path)!r}: permission denied ({err.strerror})"
        ) from None
    except (EOFError, RuntimeError, OSError, ValueError, zipfile.BadZipFile) as err:
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CorruptCheckpointError(
            f"{str(path)!r} is truncated or corrupt ({reason}): {_remedy(path)}"
        ) from None


def _by_key(settings: dict) -> dict:
    """``{"section.key": value}`` (a top-level non-dict setting under its own name)."""
    out = {}
    for section, value in settings.items():
        if isinstance(value, dict):
            out.update({f"{section}.{k}": v for k, v in value.items()})
        else:
            out[section] = value
    return out


def check_settings(
    path: str | os.PathLike, recorded: dict | None, expected: dict | None, *, stage: str
) -> None:
    """Refuse to resume from a checkpoint computed under other settings than ``expected``.

    Compares ``section.key`` by ``section.key`` (a key the checkpoint does not record did not
    exist when it was written: its default reproduces that version, so it is not compared).
    ``expected=None``: nothing to check; ``recorded=None`` (a run from before checkpoints
    recorded their settings): accepted with a ``UserWarning``.

    Raises:
        StaleCheckpointError: naming the checkpoint, the stage, each differing key with its
            recorded and current value, and the remedy.
    """
    if expected is None:
        return
    if recorded is None:
        warnings.warn(
            f"{str(path)!r} records no settings (written before checkpoints did): resuming "
            f"{stage} from it without checking that config.yaml still gives its settings",
            UserWarning,
            stacklevel=2,
        )
        return
    old, new = _by_key(recorded), _by_key(expected)
    keys = [k for k in old if k in new and old[k] != new[k]]
    if not keys:
        return
    was = ", ".join(f"{k}={old[k]!r}" for k in keys)
    now = ", ".join(f"{k}={new[k]!r}" for k in keys)
    raise StaleCheckpointError(
        f"{str(path)!r} ({stage}) was computed with {was}, the config now says {now}: rerun "
        f"without --resume in a new --run-dir, or delete {str(path)!r} to recompute it"
    )
