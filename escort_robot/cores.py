"""The CPU cores this process may run on.

Below every package that sizes thread pools (the runtime's perception stages, the
training's torch threads), so that none of them imports another to ask.
"""

from __future__ import annotations

import contextlib
import os


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    count = os.cpu_count() or 1
    with contextlib.suppress(AttributeError):  # sched_getaffinity is Linux-only
        count = min(count, len(os.sched_getaffinity(0)))
    return max(1, count)


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent() -> None:
    """A worker process (a fuzz's or a sweep's job) asks the kernel to end it when the
    process that started it dies, however it dies: a fuzz killed with SIGTERM or SIGKILL
    leaves no worker behind burning the cores. Linux only; elsewhere a no-op."""
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent was gone before the request: end now
        os._exit(1)
