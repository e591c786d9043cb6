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
