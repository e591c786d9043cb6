"""Real-time scheduling for the control thread, where the OS allows it (the cores this
process may use: :mod:`escort_robot.cores`)."""

from __future__ import annotations

import logging
import os

log = logging.getLogger("escort_robot.runtime")


def set_realtime_priority(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1-99); 0 leaves it alone.

    Returns what was done, for logs and benchmark reports. Never raises: a controller
    without the privilege (CAP_SYS_NICE) still runs, with a warning.
    """
    if priority <= 0:
        return "default scheduler (SCHED_OTHER)"
    if not hasattr(os, "sched_setscheduler"):
        return "default scheduler (no SCHED_FIFO on this OS)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(priority, 99)))
    except (PermissionError, OSError) as exc:
        log.warning("cannot use SCHED_FIFO priority %d (%s): running unprioritised", priority, exc)
        return f"default scheduler (SCHED_FIFO refused: {exc})"
    return f"SCHED_FIFO priority {min(priority, 99)}"
