"""Small helpers shared by every layer: seeding, finite checks, argument validation, atomic
writes and checkpoints that load without running code (with the run-folder errors)."""

from __future__ import annotations

import collections
import contextlib
import errno
import os
import random
import re
import shutil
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


def _umask() -> int:
    """The process's umask (Linux: read from ``/proc``, without changing it)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore (not thread-safe, but brief)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of every file a run writes: ``0o666 & ~umask`` (``0o644`` under the usual
    umask ``022``), as ``open()`` and ordinary tools create files. Folders get
    :func:`folder_mode`."""
    return 0o666 & ~_umask()


def folder_mode() -> int:
    """The mode of every folder a run creates: ``0o777 & ~umask`` (``0o755`` under ``022``)."""
    return 0o777 & ~_umask()


def temp_prefix(path: Path) -> str:
    """The name prefix of ``path``'s temporary sibling while it is written:
    ``.<name>.tmp-<pid>-`` (:func:`clean_orphan_temp_files` reads the writer's pid from it)."""
    return f".{path.name}.tmp-{os.getpid()}-"


def make_temp_dir(path: Path) -> Path:
    """A fresh temporary sibling folder of ``path`` (:func:`temp_prefix`), with the run's
    :func:`folder_mode` (``mkdtemp`` alone gives ``0o700``)."""
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(path), dir=path.parent))
    with contextlib.suppress(OSError):
        tmp.chmod(folder_mode())
    return tmp


def atomic_write(
    path: str | os.PathLike, write: Callable[[Path], None], *, nbytes: int | None = None
) -> Path:
    """Write a file atomically: ``write(tmp_path)`` then ``os.replace`` onto ``path``.

    A crash mid-write leaves the previous copy of ``path`` intact (and a temporary
    ``.<name>.tmp-<pid>-*`` that the next run start removes). The file gets
    :func:`file_mode`. With ``nbytes`` (what ``write`` will write, about), free space is
    checked first. A write refused by the filesystem (no permission, read-only, full, a file
    where a folder should be) raises :class:`RunFolderError` naming ``path`` and what to do;
    a full disk (``ENOSPC``, before or while writing) :class:`DiskSpaceError`.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if nbytes is not None:
            check_free_space(path.parent, nbytes, repr(path.name))
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path), dir=path.parent)
    except OSError as err:
        raise folder_error(err, path, nbytes) from err
    try:
        os.fchmod(fd, file_mode())
    except OSError:  # a filesystem without modes (FAT, some mounts): keep its default
        pass
    finally:
        os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, path)
    except OSError as err:
        raise folder_error(err, path, nbytes) from err
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def folder_error(
    err: OSError, path: Path, nbytes: int | None = None, what: str | None = None
) -> OSError:
    """``err`` as a :class:`RunFolderError` naming ``path`` when the filesystem refused it
    (a full disk: :class:`DiskSpaceError` with ``what``, the bytes needed and free)."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        what = what or repr(path.name)
        return DiskSpaceError(space_message(path.parent, nbytes, free_space(path.parent), what))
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


class DiskSpaceError(RunFolderError):
    """Too little free space for what a stage writes: found before writing
    (:func:`check_free_space`) or as ``ENOSPC`` while writing (the partial file removed)."""


def free_space(path: str | os.PathLike) -> int:
    """Free bytes (``shutil.disk_usage``) on the filesystem of ``path`` or its nearest
    existing parent; ``-1`` when even that cannot be read."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return int(shutil.disk_usage(p).free)
    except OSError:
        return -1


def _bytes(n: int) -> str:
    for unit, size in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n} bytes ({n / size:.1f} {unit})"
    return f"{n} bytes"


def space_message(folder: Path, needed: int | None, free: int, what: str) -> str:
    """The one line of a :class:`DiskSpaceError`: what, where, bytes needed and free, remedy."""
    need = f"about {_bytes(needed)}" if needed is not None else "more than is free"
    have = f"{_bytes(free)} free" if free >= 0 else "free space unknown"
    return (
        f"not enough disk space for {what} in {str(folder)!r}: it needs {need}, {have}: free "
        "some space (or use another --run-dir), then run the command again (`veronica train "
        "RECIPE --run-dir RUN_DIR --resume` continues a run where it stopped)"
    )


def check_free_space(folder: str | os.PathLike, needed: int, what: str) -> None:
    """Raise :class:`DiskSpaceError` unless ``folder``'s filesystem has ``needed`` bytes free.

    Examples:
        >>> check_free_space(tempfile.gettempdir(), 1, "one byte")
    """
    free = free_space(folder)
    if 0 <= free < needed:
        raise DiskSpaceError(space_message(Path(folder), int(needed), free, what))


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
        raise folder_error(err, path) from err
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
        raise folder_error(err, lock) from err
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunFolderLockedError(
                f"run folder {str(path)!r} is in use by another veronica process (it holds "
                f"{str(lock)!r}): wait for it to finish or stop it, then resume"
            ) from None
        yield


#: What a killed writer leaves: ``.<name>.tmp-<pid>-<random>`` (a file of :func:`atomic_write`
#: or a folder of :func:`make_temp_dir`), or, written before names carried the pid, a
#: ``.<name>.<random>.tmp`` file or ``.<name>.tmp-<random>`` folder.
_TEMP_NAME = re.compile(r"^\..+\.tmp-(?:(\d+)-)?\w+$|^\..+\.\w{8}\.tmp$")
#: The previous copy of a folder ``DemonstrationBuffer.dumps`` replaces: ``.<name>.old-<hex>``.
_OLD_NAME = re.compile(r"^\.(.+)\.old-[0-9a-f]{8}$")


def _writer_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine runs (this process: no, it writes nothing yet)."""
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def clean_orphan_temp_files(run_dir: str | os.PathLike) -> list[Path]:
    """Remove the temporary files and folders that killed writers left in ``run_dir``
    (recursively); return them. Call it only while holding :func:`run_folder_lock`.

    A name that carries the pid of a process still running here is kept (a ``veronica
    evaluate`` or ``report`` writing into the folder takes no lock); a dumped folder's
    previous copy (``.<name>.old-*``) only once ``<name>`` itself is there (until then it is
    the copy ``DemonstrationBuffer.loads`` falls back to).
    """
    removed = []
    for folder, dirs, files in os.walk(run_dir):
        here = Path(folder)
        for name in [*dirs, *files]:
            temp, old = _TEMP_NAME.match(name), _OLD_NAME.match(name)
            if temp and temp.group(1) and _writer_alive(int(temp.group(1))):
                continue
            if not temp and not (old and (here / old.group(1)).exists()):
                continue
            path = here / name
            if name in dirs:
                shutil.rmtree(path, ignore_errors=True)
                dirs.remove(name)
            else:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
            removed.append(path)
    return removed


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
