"""An exclusive lock on a folder, so that one process at a time writes into it.

The lock is ``flock`` on ``<folder>/.mvdhpe.lock``. The kernel releases it when the holder
exits, however it exits, so a lock file left behind by a killed process never blocks: only
the lock counts, not the file. The file names the holder (PID, host, start time) for the
message of a process that is refused. It is never removed or replaced, which would let two
processes lock two different files of the same name.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import DataError

LOCK_FILE = ".mvdhpe.lock"


def _holder(path: Path) -> str:
    """Who holds the lock, as its file says."""
    try:
        info = json.loads(path.read_text())
        return f"PID {int(info['pid'])} on {info['host']} (since {info['started']})"
    except (OSError, ValueError, TypeError, KeyError):
        return "another process (PID not yet recorded)"


@contextmanager
def folder_lock(folder: str | os.PathLike, advice: str = "wait for it to finish") -> Iterator[Path]:
    """Hold the folder's lock for the ``with`` block; yields the lock file's path.

    Raises:
        DataError: another process holds it; the message names that process and ends with ``advice``.
    """
    path = Path(folder) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DataError(f"{folder} is in use by {_holder(path)}: {advice}") from None
        started = time.strftime("%Y-%m-%d %H:%M:%S")
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": started}).encode())
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)  # released: the file names nobody
    finally:
        os.close(fd)
