"""Where a command writes, checked when its options are parsed.

Use ``output_folder`` or ``output_file`` as an option's ``type=``. A path that cannot be
written is then refused before any work starts. argparse reports the refusal as one line
naming the option, with exit code 2. Without this check, a demo, a sweep or an evaluation
could run to its end and then fail with a traceback when it writes its results.

The checks change nothing on disk: the command still creates its folders. They catch what
the path itself gives away: a file where a folder must be (or a folder where a file must
be), a folder inside a file, a folder that is not writable. Whatever they cannot foresee
(a full disk, a file system that refuses new entries) fails later, with the error
:func:`escort_robot.cli.main` reports.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def output_folder(text: str) -> Path:
    """argparse ``type=`` for a folder a command creates (if needed) and writes into."""
    path = _path(text)
    try:
        if path.exists() and not path.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: is a file, not a folder")
        _check_writable_ancestor(path, text)
    except OSError as exc:  # a folder on the way this process may not even look into
        raise argparse.ArgumentTypeError(f"{text}: {exc.strerror or exc}") from None
    return path


def output_file(text: str) -> Path:
    """argparse ``type=`` for a file a command writes (its folder created if needed)."""
    path = _path(text)
    try:
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: is a folder, not a file")
        _check_writable_ancestor(path.parent, text)
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc.strerror or exc}") from None
    return path


def _path(text: str) -> Path:
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r}: a path cannot hold a NUL byte")
    return Path(text)


def _check_writable_ancestor(folder: Path, text: str) -> None:
    """The folder itself, or the nearest part of it that exists, must be a folder this
    process may create entries in."""
    probe = folder
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    shown = probe if str(probe) != "." else Path.cwd()
    if not probe.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: {shown} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text}: the folder {shown} is not writable")
