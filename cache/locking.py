"""An exclusive ``flock`` on a lock file, serializing the writers of one file on one host.

The catalog refs (``catalogs/<name>.lock``) and the LUT files (``lut/<class>.lock``) are
replaced atomically, so readers take no lock; writers that read, change and write back
take this one, so two of them cannot both start from the same old version. The lock is
released when the file is closed, and by the kernel when its holder dies (flock(2)), so a
killed writer never leaves it held. Lock files are never deleted: a writer could be about
to open the one being removed and lock a file nobody else sees.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from nerfhub.cache.store import StoreWriteError

__all__ = ["exclusive_lock"]


@contextlib.contextmanager
def exclusive_lock(lock: Path, *, root: Path, what: str) -> Iterator[None]:
    """Hold the exclusive flock of the file ``lock`` (created with its folder if absent).

    An OS failure to create it raises :class:`StoreWriteError` naming ``what`` under the
    store ``root``.
    """
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise StoreWriteError.from_os_error(root, what, exc) from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
