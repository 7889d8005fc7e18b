"""A run folder's life: created, locked against a second writer, cleaned of what killed
writers left."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

from .errors import RunFolderLockedError, folder_error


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
