"""One run per dataset at a time: an exclusive lock on `datasets/.<name>.lock`, held for the
whole run. Two runs of one config would otherwise delete each other's half-built folders.

The lock is an flock(2) on the file, so the kernel drops it when the holder exits, however it
dies (SIGKILL included): there is never a stale lock to clean up. The file itself stays (it
holds the holder's pid, for the message); deleting it would let a third run lock a new file
while the second still holds the old one.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from apor.errors import OutputError


def lock_path(dataset_dir: Path) -> Path:
    dataset_dir = Path(dataset_dir)
    return dataset_dir.parent / f".{dataset_dir.name}.lock"


@contextmanager
def dataset_lock(dataset_dir: Path) -> Iterator[None]:
    """Hold the dataset's lock for the block; OutputError at once if another process holds it
    (the second run refuses rather than waits: a run can take hours) or the folder is not writable."""
    path = lock_path(dataset_dir)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(f"cannot create the lock file {path}: {exc.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            raise OutputError(
                f"{dataset_dir} is in use by another apor process (pid {holder}, lock {path}); "
                "wait for it to finish, then run again"
            ) from None
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError as exc:
            raise OutputError(f"cannot write the lock file {path}: {exc.strerror}") from None
        yield
    finally:
        os.close(fd)
