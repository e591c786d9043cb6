"""The runtime's plain data: its options, what a run returns, and why it would not start."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from escort_robot.types import Command, Fault


class StartError(Exception):
    """The runtime refused to start; ``kind`` says whose fault: "device" or "config"."""

    def __init__(self, message: str, kind: Literal["device", "config"]) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class RuntimeOptions:
    max_frames: int | None = None  # stop after perceiving this many frames
    # auto: enrol the escortee from the first frames, then START; operator: enrol once
    # arm_enrolment() is called (the operator view's Start); never: no escort.
    start: Literal["auto", "operator", "never"] = "auto"
    control_priority: int = 0  # > 0: the control thread runs under SCHED_FIFO
    camera_stall_s: float | None = None  # no new image this long: fault (None: see Runtime)
    reconnect_initial_s: float = 0.25
    reconnect_max_s: float = 4.0
    stop_margin_s: float = 1.0  # braking may take the stopping time plus this
    check_frame_size: bool = True  # refuse frames whose size the intrinsics are not for
    measure: bool = False  # keep per-tick compute and jitter (LoopStats)
    join_timeout_s: float = 2.0
    # 2: the network pass of frame k+1 runs on its own thread while frame k is finished
    # (perception that offers network_pass/finish, such as EscortPerception); 1: each
    # frame whole on one thread; None: 2 where perception can and there are 2+ cores.
    perception_stages: int | None = None
    # CPython hands the GIL to a waiting thread after this long (sys.setswitchinterval,
    # default 5 ms): the control thread waking on time must not wait for perception's
    # Python. 0.5 ms: loop jitter p99 0.08 / 0.24 ms against 0.36 ms (bench runtime, two
    # stages, 20 s, AMD EPYC). None: leave the interpreter's setting alone.
    gil_switch_interval_s: float | None = 0.0005

    def __post_init__(self) -> None:
        if self.perception_stages not in (None, 1, 2):
            raise ValueError(f"perception_stages = {self.perception_stages}: choose 1, 2 or None")
        iv = self.gil_switch_interval_s
        if iv is not None and not 1e-5 <= iv <= 0.1:
            raise ValueError(f"gil_switch_interval_s = {iv}: choose 1e-5 to 0.1 s, or None")


@dataclass(frozen=True, slots=True)
class FrameLatency:
    """One frame's way through the runtime, on the controller's clock."""

    frame_index: int
    capture_s: float
    observed_s: float  # perception published its Observation
    command_s: float  # the tick that used it sent its command


@dataclass
class RunResult:
    stop_reason: str
    faults: list[Fault]  # the first fault of each source
    counters: dict[str, int]
    last_command: Command | None
    at_rest: bool  # the last tick commanded zero and the base reported standstill
    crashed: str | None = None  # the control loop died (a bug); the base was stopped
    fault_count: int = 0

    @property
    def faulted(self) -> bool:
        return bool(self.faults) or self.crashed is not None
