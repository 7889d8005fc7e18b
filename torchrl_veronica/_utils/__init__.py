"""Small helpers shared by every layer (private to the package): seeds, argument checks, the
device, atomic writes, checkpoints that load without running code, and the run-folder errors.

* :mod:`.seeding`: :func:`seed_everything`, :func:`derive_seed`;
* :mod:`.checks`: ``check_finite`` / ``check_nonnegative`` / ``check_positive`` /
  ``check_choice``; :mod:`.device`: :func:`resolve_device`;
* :mod:`.errors`: :class:`RunFolderError` and its kinds, free-space checks, OS error lines;
* :mod:`.atomic`: :func:`atomic_write`, file and folder modes, temporary siblings;
* :mod:`.checkpoints`: :func:`atomic_torch_save`, :func:`load_checkpoint`,
  :func:`check_settings`;
* :mod:`.run_folder`: :func:`make_run_folder`, :func:`run_folder_lock`,
  :func:`clean_orphan_temp_files`.
"""

from .atomic import atomic_write, file_mode, folder_mode, make_temp_dir, temp_prefix
from .checkpoints import atomic_torch_save, check_settings, load_checkpoint, payload_bytes
from .checks import check_choice, check_finite, check_nonnegative, check_positive
from .device import resolve_device
from .errors import (
    CorruptCheckpointError,
    DiskSpaceError,
    RunFolderError,
    RunFolderLockedError,
    StaleCheckpointError,
    UnsafeCheckpointError,
    check_free_space,
    describe_os_error,
    folder_error,
    free_space,
    space_message,
)
from .run_folder import LOCK_FILE, clean_orphan_temp_files, make_run_folder, run_folder_lock
from .seeding import derive_seed, seed_everything

__all__ = [
    "LOCK_FILE",
    "CorruptCheckpointError",
    "DiskSpaceError",
    "RunFolderError",
    "RunFolderLockedError",
    "StaleCheckpointError",
    "UnsafeCheckpointError",
    "atomic_torch_save",
    "atomic_write",
    "check_choice",
    "check_finite",
    "check_free_space",
    "check_nonnegative",
    "check_positive",
    "check_settings",
    "clean_orphan_temp_files",
    "derive_seed",
    "describe_os_error",
    "file_mode",
    "folder_error",
    "folder_mode",
    "free_space",
    "load_checkpoint",
    "make_run_folder",
    "make_temp_dir",
    "payload_bytes",
    "resolve_device",
    "run_folder_lock",
    "seed_everything",
    "space_message",
    "temp_prefix",
]
