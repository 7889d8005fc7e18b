"""Small helpers shared by every layer: seeding, finite checks, argument validation, atomic
writes and checkpoints that load without running code (with the run-folder errors)."""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import random
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch


def seed_everything(seed: int) -> torch.Generator:
    """Seed Python, numpy and torch's global RNGs; return a fresh CPU generator seeded the same.

    Examples:
        >>> g = seed_everything(0)
        >>> isinstance(g, torch.Generator)
        True
    """
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - seeds legacy global RNG users too
    torch.manual_seed(seed)
    return torch.Generator().manual_seed(seed)


def check_finite(name: str, value: torch.Tensor) -> torch.Tensor:
    """Raise ``FloatingPointError`` naming ``name`` if ``value`` has NaN or Inf entries."""
    if not bool(torch.isfinite(value).all()):
        bad = (~torch.isfinite(value)).sum().item()
        raise FloatingPointError(
            f"{name} has {bad} non-finite entries (NaN or Inf) out of {value.numel()}"
        )
    return value


def check_nonnegative(name: str, value: float) -> float:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number ``>= 0``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


def check_positive(name: str, value: float) -> float:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is a finite number ``> 0``."""
    v = check_nonnegative(name, value)
    if v == 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def check_choice(name: str, value, choices) -> object:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {sorted(choices)!r}, got {value!r}")
    return value


def atomic_write(path: str | os.PathLike, write: Callable[[Path], None]) -> Path:
    """Write a file atomically: ``write(tmp_path)`` then ``os.replace`` onto ``path``.

    A crash mid-write leaves the previous copy of ``path`` intact. A write refused by the
    filesystem (no permission, read-only, full, a file where a folder should be) raises
    :class:`RunFolderError` naming ``path`` and what to do.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:
        raise _folder_error(err, path) from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except OSError as err:
        raise _folder_error(err, path) from err
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def _folder_error(err: OSError, path: Path) -> OSError:
    """``err`` as a :class:`RunFolderError` naming ``path`` when the filesystem refused it."""
    if err.errno in _OS_REMEDIES or isinstance(err, FileExistsError):
        return RunFolderError(describe_os_error(err, path))
    return err


class RunFolderError(Exception):
    """A run folder, or a file in it, that cannot be used; the message names the path and the
    remedy (``veronica`` prints it as one line, exit code 2)."""


class UnsafeCheckpointError(RunFolderError):
    """A checkpoint refused because unpickling it could run code (not tensors and plain data)."""


class CorruptCheckpointError(RunFolderError):
    """A checkpoint that is truncated or not a checkpoint at all."""


class RunFolderLockedError(RunFolderError):
    """Another process holds the run folder's lock (:func:`run_folder_lock`)."""


class StaleCheckpointError(RunFolderError):
    """A checkpoint computed under other settings than the run's ``config.yaml`` now gives."""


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
    so that :func:`load_checkpoint` reads it without running code."""
    obj = _plain(obj, f"{str(path)!r}")
    return atomic_write(path, lambda p: torch.save(obj, p))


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


_OS_REMEDIES = {
    errno.EACCES: "no permission: choose a folder you can write to (--run-dir)",
    errno.EPERM: "operation not permitted: choose a folder you can write to (--run-dir)",
    errno.EROFS: "read-only file system: copy the run folder somewhere writable first",
    errno.ENOTDIR: "a part of the path is a file, not a folder: choose another --run-dir",
    errno.ENOSPC: "no space left on the device: free some space, then resume (--resume)",
    errno.EDQUOT: "disk quota exceeded: free some space, then resume (--resume)",
    errno.EEXIST: "a file is in the way of a folder there: choose another --run-dir",
}


def describe_os_error(err: OSError, path: str | os.PathLike | None = None) -> str:
    """One line for a filesystem failure: the path, the reason and what to do.

    Examples:
        >>> describe_os_error(PermissionError(errno.EACCES, "Permission denied", "/x"))
        "cannot access '/x': no permission: choose a folder you can write to (--run-dir)"
    """
    where = path if path is not None else err.filename
    remedy = _OS_REMEDIES.get(err.errno, err.strerror or str(err))
    return f"cannot access {str(where)!r}: {remedy}" if where is not None else remedy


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


def make_run_folder(path: str | os.PathLike) -> Path:
    """``mkdir -p path``; a refusal (a file in the way, no permission, read-only filesystem)
    raises :class:`RunFolderError` naming the folder and what to do."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _folder_error(err, path) from err
    return path


#: The lock file of a run folder (:func:`run_folder_lock`).
LOCK_FILE = ".lock"


@contextlib.contextmanager
def run_folder_lock(path: str | os.PathLike):
    """Hold ``path/.lock`` (an exclusive ``fcntl.flock``; the folder is created) while the
    block runs, so that a second process training in the same run folder is refused. The
    kernel drops the lock when the process ends, killed or not; the file stays.

    Raises:
        RunFolderLockedError: another process holds it (naming the folder and the file).
    """
    try:
        import fcntl
    except ImportError:  # Windows: no advisory locks here
        yield
        return
    lock = make_run_folder(path) / LOCK_FILE
    try:
        f = open(lock, "a")  # held for the whole block
    except OSError as err:
        raise _folder_error(err, lock) from err
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFolderLockedError(
                f"run folder {str(path)!r} is in use by another veronica process (it holds "
                f"{str(lock)!r}): wait for it to finish or stop it, then resume"
            ) from None
        yield


def resolve_device(spec: str) -> torch.device:
    """A recipe's ``device``: ``cpu``, ``cuda``, ``cuda:<k>``, or ``auto`` (``cuda`` when torch
    sees a GPU, else ``cpu``).

    Raises:
        ValueError: a CUDA device torch does not see (named, with what torch sees).

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(spec)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"device must be 'auto', 'cpu', 'cuda' or 'cuda:<k>', got {spec!r}"
        ) from None
    if dev.type == "cuda":
        seen = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if seen == 0 or (dev.index or 0) >= seen:
            raise ValueError(
                f"device={spec!r} but torch {torch.__version__} sees "
                + (
                    f"{seen} CUDA GPU(s)"
                    if seen
                    else "no CUDA GPU (torch.cuda.is_available() "
                    "is False: a CPU build, no driver, or CUDA_VISIBLE_DEVICES empty)"
                )
                + "; use device=cpu or device=auto"
            )
    elif dev.type != "cpu":
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:<k>', got {spec!r}")
    return dev
