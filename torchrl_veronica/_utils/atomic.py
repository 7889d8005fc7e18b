"""Atomic writes: a temporary sibling, then ``os.replace``, with the run's file and folder modes."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import check_free_space, folder_error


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
