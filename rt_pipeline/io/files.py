"""Files the user names, opened without waiting on them.

A FIFO, a device or a folder given where a file is expected must be refused, not read: a read of a FIFO waits
for a writer, a device's may never end. ``open_regular`` checks the path's ``stat`` before opening, opens with
O_NONBLOCK (a path swapped for a FIFO in between does not block the open), and checks the opened descriptor's
``fstat`` again before reads block as usual. ``write_private`` writes a file of secrets (mode 0600).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


class NotRegularFileError(OSError):
    """The path is not a regular file; ``kind`` says what it is ("a FIFO", "a folder", ...)."""

    def __init__(self, path: str | Path, kind: str) -> None:
        super().__init__(f"{path}: {kind}, not a regular file")
        self.kind = kind


def file_kind(mode: int) -> str:
    """What a ``st_mode`` that is not a regular file's is, in words."""
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | Path) -> BinaryIO:
    """``path`` opened for binary reading; ``NotRegularFileError`` unless it is a regular file (module docstring),
    ``FileNotFoundError`` or another ``OSError`` as the OS says."""
    mode = os.stat(path).st_mode
    if not stat.S_ISREG(mode):
        raise NotRegularFileError(path, file_kind(mode))
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    fh = os.fdopen(fd, "rb")
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        fh.close()
        raise NotRegularFileError(path, file_kind(mode))
    os.set_blocking(fd, True)
    return fh


def write_private(path: str | Path, text: str) -> None:
    """Write ``text`` to a file readable and writable by its owner only (mode 0600, also when it was there)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
