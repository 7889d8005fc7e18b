"""The errors a run folder raises, each naming the path and what to do (disk space included)."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path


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
        >>> import tempfile
        >>> check_free_space(tempfile.gettempdir(), 1, "one byte")
    """
    free = free_space(folder)
    if 0 <= free < needed:
        raise DiskSpaceError(space_message(Path(folder), int(needed), free, what))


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
