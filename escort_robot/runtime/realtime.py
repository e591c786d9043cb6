"""The robot's runtime: camera, perception and the control loop, each on its own thread.

    camera thread ──Latest[Frame]──▶ perception thread ──Latest[Observation]──▶ control thread
    camera.read(), record_frame,     enrol, then process the      ControlLoop at rate_hz on
    loss -> reconnect with backoff   newest frame                 the clock; camera watchdog

Every hand-off is newest-wins (:class:`~escort_robot.runtime.mailbox.Latest`) and counts
what it overwrote: nothing is queued behind a slow consumer. Each frame's capture time
travels with it, so :attr:`Runtime.latencies` holds capture -> observation -> the command
of the tick that used it.

Faults: one log line ``fault from SOURCE at T s: MESSAGE`` each, then the behaviours
latch FAULT and brake to zero on the emergency profile; the run goes on (camera,
recording) until it is stopped, and the controller stays halted until an operator reset.

- camera lost (CameraLostError): reported once; reopened with a backoff doubling from
  ``reconnect_initial_s`` to ``reconnect_max_s``.
- camera frozen or silent: no *new* image for ``camera_stall_s``. Repeated images are
  counted and never handed to perception: a stale image with a fresh stamp would tell
  the tracker the escortee is still where it was.
- perception raised: reported; the perception thread ends, camera and recording go on.
- driver: the control stack's own faults (no acknowledgement, DriverError). From the
  first DriverError on, only zero is sent (``ControlStack.driver_latched``).

Stopping (:meth:`Runtime.request_stop`: a signal, ``max_frames``, the end of a file):
operator CANCEL, a controlled stop on the normal profile; ticks go on until the command
and the odometry are zero or the stopping time (plus ``stop_margin_s``) has passed; then
``driver.stop()`` and the devices close. A second request cuts the braking short.

The camera thread and watchdog are :mod:`~escort_robot.runtime.camera_watch`, the
perception thread :mod:`~escort_robot.runtime.perception_worker`; what they share
(``perception_port``: FramePerception; ``run_types``: options, results) is re-exported here.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from escort_robot.cores import available_cores
from escort_robot.hardware import Camera, Frame, HardwareError
from escort_robot.records import TickRecord
from escort_robot.runtime.camera_watch import CameraWatch, FrameSink, open_camera_checked
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.runtime.loop import ControlLoop
from escort_robot.runtime.mailbox import Latest
from escort_robot.runtime.perception_port import (
    FramePerception,
    NoSubjectPerception,
    StagedPerception,
)
from escort_robot.runtime.perception_worker import PerceptionWorker
from escort_robot.runtime.rt import set_realtime_priority
from escort_robot.runtime.run_types import FrameLatency, RunResult, RuntimeOptions, StartError
from escort_robot.types import Fault, OperatorCommand

if TYPE_CHECKING:
    from escort_robot.recording import Recorder

__all__ = [
    "FrameLatency",
    "FramePerception",
    "NoSubjectPerception",
    "RunResult",
    "Runtime",
    "RuntimeOptions",
    "StartError",
    "stop_on_signals",
]

log = logging.getLogger("escort_robot.runtime")


_AT_REST_MPS = 0.01
_AT_REST_RADPS = 0.02
_LATENCY_HISTORY = 100_000


@dataclass
class _Book:
    """Faults seen by the control thread and from outside it, guarded by Runtime._lock."""

    faults: dict[str, Fault] = field(default_factory=dict)
    fault_count: int = 0


class Runtime:
    """Runs a ControlStack with a camera and a perception; see the module docstring."""

    def __init__(
        self,
        stack: ControlStack,
        camera: Camera,
        perception: FramePerception,
        *,
        recorder: Recorder | None = None,
        options: RuntimeOptions | None = None,
        run_info: str = "",
        frame_sink: FrameSink | None = None,
    ) -> None:
        self.stack = stack
        self.camera = camera
        self.perception = perception
        self.recorder = recorder
        self.options = options or RuntimeOptions()
        self.clock = stack.clock
        self.run_info = run_info
        cfg = stack.cfg
        opts = self.options
        self.frames: Latest[Frame] = Latest()
        self.latencies: deque[FrameLatency] = deque(maxlen=_LATENCY_HISTORY)
        self._lock = threading.RLock()  # RLock: a signal handler may run inside a holder
        self._book = _Book()
        self._stop = threading.Event()  # a stop was requested
        self._halt = threading.Event()  # camera and perception threads must end
        # Perception older than max_perception_age_s is already "not seen"; a slow camera
        # gets at least three frame periods before silence counts as a fault.
        stall_s = opts.camera_stall_s or max(
            cfg.control.max_perception_age_s, 3.0 / cfg.robot.camera.fps
        )
        self.camera_watch = CameraWatch(
            stack,
            camera,
            self.frames,
            stall_s=stall_s,
            reconnect_initial_s=opts.reconnect_initial_s,
            reconnect_max_s=opts.reconnect_max_s,
            halt=self._halt,
            request_stop=self.request_stop,
            recorder=recorder,
            frame_sink=frame_sink,
        )
        stages = opts.perception_stages
        if stages is None:
            stages = 2 if isinstance(perception, StagedPerception) and available_cores() >= 2 else 1
        self.perception_worker = PerceptionWorker(
            stack,
            perception,
            self.frames,
            start=opts.start,
            max_frames=opts.max_frames,
            halt=self._halt,
            stop=self._stop,
            request_stop=self.request_stop,
            stages=stages,
        )
        self.loop = ControlLoop(
            stack,
            self.clock,
            cfg.control.rate_hz,
            self.camera_watch.check,
            opts.measure,
            collect_in_slack=True,  # garbage collection between ticks, not inside them
        )
        self._hurry = False
        self._reason = ""
        self._stop_deadline_s: float | None = None
        self._crashed: str | None = None
        self._threads: dict[str, threading.Thread] = {}
        self._switch_interval_s: float | None = None  # to restore at close
        self._result: RunResult | None = None
        self.scheduler = "default scheduler (SCHED_OTHER)"  # the control thread's
        stack.fault_listeners.append(self._on_reported_fault)
        stack.listeners.append(self._on_tick)

    @property
    def frame_sink(self) -> FrameSink | None:
        """The operator view: every frame, with the newest observation (None: no view)."""
        return self.camera_watch.frame_sink

    @frame_sink.setter
    def frame_sink(self, sink: FrameSink | None) -> None:
        self.camera_watch.frame_sink = sink

    # ------------------------------------------------------------------ control

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    def request_stop(self, reason: str, *, hurry: bool = False) -> None:
        """Brake to zero and end the run (thread- and signal-safe). ``hurry``: if a stop
        is already under way, stop the base now instead of waiting for the profile."""
        with self._lock:
            if self._stop.is_set():
                if hurry and not self._hurry:
                    self._hurry = True
                    log.warning("stop requested again (%s): stopping the base now", reason)
                return
            self._reason = reason
            self._stop.set()
        log.info("stop requested (%s): braking to zero", reason)

    def arm_enrolment(self) -> None:
        """Enrol the escortee from the next frames (the operator view's ``on_start``)."""
        self.perception_worker.arm()

    def start(self) -> None:
        """Open the devices, check the first frame and start the threads."""
        try:
            try:
                self.stack.driver.connect()
            except (ValueError, OverflowError) as exc:  # DeviceConfigError is a ValueError
                # Numbers the base cannot take (a register overflowed): a person must
                # change the configuration, so not the device code a restart may heal.
                raise StartError(
                    f"the base cannot run with this configuration: {type(exc).__name__}: {exc}",
                    "config",
                ) from None
            except HardwareError as exc:
                raise StartError(f"the base cannot be opened: {exc}", "device") from None
            first = open_camera_checked(
                self.camera, self.stack.cfg.robot.camera, self.options.check_frame_size
            )
        except StartError as exc:
            self.camera.disconnect()
            self._disconnect_driver()
            if self.recorder is not None:
                self.recorder.record_event("refused", str(exc), self.clock.now_s())
                self.recorder.close()
            raise
        if self.options.gil_switch_interval_s is not None:
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(self.options.gil_switch_interval_s)
        now = self.clock.now_s()
        self.camera_watch.begin(now)
        if self.recorder is not None:
            self.recorder.record_config(self.stack.cfg, now)
            self.recorder.record_event("start", self.run_info or "run started", now)
            self.recorder.attach(self.stack)
            self.recorder.record_frame(first.image, first.stamp_s)
        log.info(
            "running at %g Hz: camera %s, first frame %dx%d px%s",
            self.stack.cfg.control.rate_hz,
            self.camera.info.get("source", "?"),
            first.width_px,
            first.height_px,
            f"; {self.run_info}" if self.run_info else "",
        )
        self.frames.put(first)
        threads = [("control", self._control_main), ("perception", self.perception_worker.run)]
        if self.perception_worker.stages == 2:
            threads.append(("network", self.perception_worker.run_network))
        threads.append(("camera", self.camera_watch.run))
        for name, target in threads:
            thread = threading.Thread(target=target, name=f"escort-{name}", daemon=True)
            self._threads[name] = thread
            thread.start()

    def run(self, duration_s: float | None = None) -> RunResult:
        """start(), wait until a stop is requested (or ``duration_s`` passed), close()."""
        self.start()
        try:
            end_s = None if duration_s is None else self.clock.now_s() + duration_s
            control = self._threads["control"]
            while not self._stop.is_set() and control.is_alive():
                if end_s is not None and self.clock.now_s() >= end_s:
                    self.request_stop("run time over")
                    break
                self._stop.wait(0.05)
        finally:
            result = self.close()
        return result

    def close(self) -> RunResult:
        """Brake to zero, end the threads, close the devices and the recording."""
        if self._result is not None:
            return self._result
        self.request_stop(self._reason or "closed")
        control = self._threads.get("control")
        if control is not None:
            control.join(self._control_join_timeout_s())
            if control.is_alive():
                log.error("control thread did not stop in time: stopping the base directly")
                self.stack.shutdown()
        self._halt.set()
        for name in ("perception", "network", "camera"):
            thread = self._threads.get(name)
            if thread is not None:
                thread.join(self.options.join_timeout_s)
                if thread.is_alive():
                    log.warning("%s thread still busy at exit (left behind)", name)
        self.camera.disconnect()
        self._disconnect_driver()
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)  # the interpreter's, as it was
            self._switch_interval_s = None
        self._result = result = self._summary()
        if self.recorder is not None:
            text = f"{result.stop_reason}; at rest: {result.at_rest}"
            self.recorder.record_event("stop", text, self.clock.now_s())
            self.recorder.close()
        return result

    def counters(self) -> dict[str, int]:
        cam = self.camera.stats
        perceived, errors = self.perception_worker.perceived, self.camera_watch.errors
        return {
            "frames_read": cam.frames,
            "frames_dropped_at_camera": cam.dropped,
            "frames_repeated": cam.stalled,
            "camera_reconnects": cam.reconnects,
            "camera_errors": errors,
            "frames_dropped_before_perception": self.frames.dropped,
            "frames_dropped_between_stages": self.perception_worker.passes.dropped,
            "frames_perceived": perceived,
            "observations_dropped_before_control": self.stack.observations.dropped,
            "observations_used": self.stack.counters.observations,
            "control_ticks": self.stack.counters.ticks,
            "control_overruns": self.loop.stats.overruns,
            "prompt_failures": self.stack.prompter.failures,
        }

    # ------------------------------------------------------------------ threads

    def _control_main(self) -> None:
        if self.options.control_priority > 0:
            self.scheduler = set_realtime_priority(self.options.control_priority)
            log.info("control thread: %s", self.scheduler)
        try:
            self.loop.run(until=self._until)
        except Exception as exc:  # a bug in the controller: the base must still stop
            self._crashed = f"{type(exc).__name__}: {exc}"
            log.error("control loop crashed (%s): stopping the base", self._crashed)
            log.debug("control traceback", exc_info=True)
            self.request_stop("control loop crashed")
        finally:
            self.stack.shutdown()

    # -------------------------------------------------------- control-thread hooks

    def _until(self, record: TickRecord) -> bool:
        if not self._stop.is_set():
            return False
        if self._hurry:
            return True
        if self._stop_deadline_s is None:
            braking_s = self.stack.profiler.stopping_time_s(emergency=False)
            self._stop_deadline_s = record.stamp_s + braking_s + self.options.stop_margin_s
            self.stack.operator(OperatorCommand.CANCEL)
            return False
        if self.stack.driver_latched is not None:
            return True  # only zero goes out anyway: nothing to wait for
        return _at_rest(record) or record.stamp_s >= self._stop_deadline_s

    def _on_tick(self, record: TickRecord) -> None:
        obs = record.observation
        if obs is not None:
            self.latencies.append(
                FrameLatency(
                    obs.frame_index, obs.stamp_s, obs.stamp_s + obs.latency_s, self.clock.now_s()
                )
            )
        if record.faults:
            with self._lock:
                for f in record.faults:
                    self._book.faults.setdefault(f.source, f)
                    self._book.fault_count += 1

    def _on_reported_fault(self, fault: Fault) -> None:
        """Faults from outside the tick: the one log line, and into the recording."""
        log.warning("fault from %s at %.3f s: %s", fault.source, fault.stamp_s, fault.message)
        with self._lock:
            self._book.faults.setdefault(fault.source, fault)
            self._book.fault_count += 1
        if self.recorder is not None:
            self.recorder.record_reported_fault(fault)

    # ------------------------------------------------------------------ helpers

    def _control_join_timeout_s(self) -> float:
        lin = self.stack.profiler.limits.normal.linear
        worst_s = lin.velocity / lin.acceleration + lin.acceleration / lin.jerk
        return worst_s + self.options.stop_margin_s + self.options.join_timeout_s

    def _disconnect_driver(self) -> None:
        try:
            self.stack.driver.disconnect()
        except HardwareError as exc:
            log.error("base disconnect failed: %s", exc)

    def _summary(self) -> RunResult:
        last = self.stack.last_record
        at_rest = last is None or _at_rest(last)
        with self._lock:
            faults = list(self._book.faults.values())
            count = self._book.fault_count
        result = RunResult(
            stop_reason=self._reason,
            faults=faults,
            counters=self.counters(),
            last_command=None if last is None else last.command,
            at_rest=at_rest,
            crashed=self._crashed,
            fault_count=count,
        )
        twist = last.command.twist if last is not None else None
        c = result.counters
        log.info(
            "stopped (%s): %s; last command %.3f m/s %.3f rad/s; frames read %d, perceived %d, "
            "dropped %d, repeated %d; faults %d",
            result.stop_reason,
            "at rest" if at_rest else "NOT confirmed at rest",
            0.0 if twist is None else twist.linear_mps,
            0.0 if twist is None else twist.angular_radps,
            c["frames_read"],
            c["frames_perceived"],
            c["frames_dropped_at_camera"] + c["frames_dropped_before_perception"],
            c["frames_repeated"],
            count,
        )
        return result


def _at_rest(record: TickRecord) -> bool:
    twist = record.command.twist
    if abs(twist.linear_mps) > 1e-6 or abs(twist.angular_radps) > 1e-6:
        return False
    odom = record.odometry
    return odom is None or (
        abs(odom.linear_mps) <= _AT_REST_MPS and abs(odom.angular_radps) <= _AT_REST_RADPS
    )


@contextlib.contextmanager
def stop_on_signals(
    runtime: Runtime, signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
) -> Iterator[None]:
    """SIGINT/SIGTERM request a braked stop; a second one stops the base at once.

    Installs the handlers in the calling (main) thread and restores the old ones after.
    """

    def handler(signum: int, _frame: object) -> None:
        runtime.request_stop(f"{signal.Signals(signum).name} received", hurry=True)

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
