"""A fuzz or a sweep killed from outside leaves no worker process burning the cores."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="the kernel's parent-death signal is Linux's"
)

PARENT = """
import sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from escort_robot.sim.fuzz import one_thread_worker
from escort_robot.sim.sweep import _single_threaded

init = {{"fuzz": one_thread_worker, "sweep": _single_threaded}}[{which!r}]
pool = ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn"), initializer=init)
futures = [pool.submit(time.sleep, 120) for _ in range(2)]
while len(pool._processes) < 2:
    time.sleep(0.05)
time.sleep(3.0)  # both workers past their set-up
print(" ".join(str(p) for p in pool._processes), flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    """Running (a zombie no one has reaped yet counts as ended)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


@pytest.mark.parametrize("which", ["fuzz", "sweep"])
def test_workers_end_when_the_fuzz_is_killed(which: str) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT.format(which=which)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert parent.stdout is not None
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        parent.send_signal(signal.SIGKILL)  # no handler, no clean-up of its own
        parent.wait(timeout=10)
        deadline = time.monotonic() + 15.0
        while any(_alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [p for p in pids if _alive(p)]
        assert not left, f"workers {left} outlived the killed {which}"
    finally:
        parent.kill()
        for pid in pids if "pids" in locals() else []:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
