"""Where a recording goes: a new regular file, never one that already holds something.

``--record FILE`` over an existing file is refused (nothing already recorded is lost);
a FIFO, a device, a socket or a folder is refused too: opening a FIFO for writing
blocks until a reader appears, which would hang start-up, and a device such as
``/dev/full`` is not a recording anyone can open later. The file is created with
``O_EXCL`` (no window in which another process's file could be truncated) and
``O_NONBLOCK`` (even a FIFO created in that window cannot block the open).

The messages start with the path, so a command prefixes its option:
``--record runs/today.mcap: exists; ...``.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

# `run`, `sim` and `demo`: the run ended as asked, but its recording stopped early
# (disk full, a write error); what was flushed before stays readable.
EXIT_RECORDING_STOPPED = 5


class RecordingError(Exception):
    """The recording file cannot be created (exists, not a regular file, bad folder)."""


def _kind(mode: int) -> str | None:
    """What a non-regular file is, in words (None: a regular file)."""
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "not a regular file"


def open_target(path: str | Path, *, overwrite: bool = False) -> BinaryIO:
    """A new file at ``path`` for writing; raises :class:`RecordingError` with one line.

    ``overwrite``: replace an existing *regular* file (the demo rewrites its own output
    folder); anything else is still refused.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot create: {exc.strerror or exc}") from None
    if st is not None:
        kind = _kind(st.st_mode)
        if kind is not None:
            raise RecordingError(
                f"{path}: is {kind}, not a regular file; a recording is written to a new file"
            )
        if not overwrite:
            raise RecordingError(
                f"{path}: exists ({st.st_size} bytes); a recording never overwrites a file: "
                "give a new name or move the old one away"
            )
    flags = os.O_WRONLY | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    flags |= os.O_TRUNC if overwrite else os.O_EXCL
    try:
        fd = os.open(path, flags, 0o644)
    except FileExistsError:  # created between the stat and the open
        raise RecordingError(
            f"{path}: exists; a recording never overwrites a file: give a new name"
        ) from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot create: {exc.strerror or exc}") from None
    try:
        kind = _kind(os.fstat(fd).st_mode)  # a FIFO swapped in for the old file
        if kind is not None:
            raise RecordingError(f"{path}: is {kind}, not a regular file")
        os.set_blocking(fd, True)  # a regular file: plain blocking writes from here
        return os.fdopen(fd, "wb")
    except BaseException:
        os.close(fd)
        raise
