"""The runtime's perception thread: enrol when the start policy asks, then process frames.

It takes the newest frame (older ones were overwritten, see
:class:`~escort_robot.runtime.mailbox.Latest`), hands the tracker's predicted box to
perception, and submits each Observation with its capture-to-now latency. Any exception
is reported as a perception fault and ends the thread; camera and recording go on.

With two stages (``stages=2``, a :class:`StagedPerception`), a second thread
(:meth:`PerceptionWorker.run_network`) runs the network pass of the newest frame and
hands it on, newest-wins again, to the perception thread, which finishes the frames in
order: on two cores the network of frame k+1 runs while frame k is finished. On an
AVX2 EPYC (int8 ONNX, 1 thread each) the shipped depth-4 model's network pass is ~20 ms
and the rest of a frame ~8 ms (depth 6: ~31 ms of ~42 ms, and frames queued behind it).

The simulator steps the same worker on its fake clock instead of running its thread:
:meth:`PerceptionWorker.prepare` (enrol, the tracker's predicted box, the base's speed
at capture: it reads the control stack, so it runs between ticks) then
:meth:`PerceptionWorker.complete` (perception and the hand-off to ``outbox``; it reads
no control state, so it may run on another thread while the world moves on).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from escort_robot.hardware import Frame
from escort_robot.runtime.control_stack import ControlStack
from escort_robot.runtime.mailbox import Latest
from escort_robot.runtime.perception_port import FramePerception, StagedPerception
from escort_robot.types import BoxPx, Observation, OperatorCommand

log = logging.getLogger("escort_robot.runtime")


@dataclass(frozen=True)
class PerceptionJob:
    """A frame and what perception is told about it, taken when it was prepared."""

    frame: Frame
    predicted_box: BoxPx | None  # where the tracker expected the escortee (camera pixels)
    ego_speed_mps: float  # the base's forward speed at capture (odometry)
    net: Any = None  # the network pass, with two stages


def _nothing(reason: str) -> None:
    """No stop to request: whoever steps the worker decides when it ends."""


class PerceptionWorker:
    """The perception thread (:meth:`run`) and the enrolment it does on the way."""

    def __init__(
        self,
        stack: ControlStack,
        perception: FramePerception,
        frames: Latest[Frame],
        *,
        start: Literal["auto", "operator", "never"],
        max_frames: int | None = None,
        halt: threading.Event | None = None,
        stop: threading.Event | None = None,
        request_stop: Callable[[str], None] = _nothing,
        stages: int = 1,
        outbox: Callable[[Observation], None] | None = None,
    ) -> None:
        """``outbox``: where each Observation goes (default: the stack's mailbox; the
        simulator holds them back for the scenario's latency)."""
        self._staged: StagedPerception | None = None  # set: two stages
        if stages == 2:
            if not isinstance(perception, StagedPerception):
                raise ValueError(
                    f"two perception stages need network_pass() and finish(); "
                    f"{type(perception).__name__} has not"
                )
            self._staged = perception
        self.stages = stages
        self.passes: Latest[tuple[Frame, Any]] = Latest()  # stage 1 -> stage 2
        self._network_done = threading.Event()  # stage 1 ended (halted, stopped or failed)
        self.stack = stack
        self.perception = perception
        self.frames = frames
        self.clock = stack.clock
        self.start = start
        self.max_frames = max_frames
        self._halt = halt or threading.Event()  # set: the thread must end
        self._stop = stop or threading.Event()  # set: a stop was requested, no more perception
        self._outbox = outbox or stack.submit
        self._request_stop = request_stop
        self._lock = threading.RLock()
        self._perceived = 0
        self._stamps_s: tuple[float, float] | None = None  # first and last frame perceived
        self._enrolled = False
        self._enrolments = 0  # references captured
        self._arm_requested = False  # arm() called; the perception thread takes it
        self._armed_until_s: float | None = None  # enrolling until enrolled or this time

    @property
    def perceived(self) -> int:
        """Frames processed so far."""
        with self._lock:
            return self._perceived

    @property
    def perceived_span(self) -> tuple[int, float | None]:
        """(frames processed, capture time between the first and the last of them)."""
        with self._lock:
            first_last = self._stamps_s
            return self._perceived, None if first_last is None else first_last[1] - first_last[0]

    @property
    def enrolments(self) -> int:
        """References captured so far (one per escort started)."""
        with self._lock:
            return self._enrolments

    def arm(self) -> None:
        """Enrol the escortee from the next frames (a new escort)."""
        with self._lock:
            self._arm_requested = True

    def _running(self) -> bool:
        return not self._halt.is_set() and not self._stop.is_set()

    def _failed(self, frame: Frame, exc: Exception) -> None:
        log.debug("perception traceback", exc_info=True)
        self.stack.report_fault(
            "perception",
            f"perception failed on frame {frame.index}: {type(exc).__name__}: {exc}",
        )

    def run(self) -> None:
        """The perception thread: until halted, stopped or perception raises."""
        staged = self._staged is not None
        inbox: Latest[Any] = self.passes if staged else self.frames
        while self._running():
            if not inbox.wait(0.1):
                if staged and self._network_done.is_set():
                    return  # stage 1 failed: nothing more will come
                continue
            item = inbox.take()
            if item is None:
                continue
            frame, net = item if staged else (item, None)
            try:
                self._perceive(frame, net)
            except Exception as exc:  # any bug or model failure: stop the robot, keep recording
                self._failed(frame, exc)
                return

    def run_network(self) -> None:
        """Stage 1 of two: the network pass of the newest frame, handed to :meth:`run`."""
        staged = self._staged
        assert staged is not None, "run_network() is stage 1 of two"
        try:
            while self._running():
                if not self.frames.wait(0.1):
                    continue
                frame = self.frames.take()
                if frame is None:
                    continue
                try:
                    net = staged.network_pass(frame.image)
                except Exception as exc:  # as in run(): a perception fault
                    self._failed(frame, exc)
                    return
                self.passes.put((frame, net))
        finally:
            self._network_done.set()

    def _perceive(self, frame: Frame, net: Any = None) -> None:
        self.complete(self.prepare(frame, net))

    def prepare(self, frame: Frame, net: Any = None) -> PerceptionJob:
        """Enrol when the start policy asks, then take what perception is told about the
        frame from the control stack (its predicted box, the base's speed at capture)."""
        self._enrol(frame, net)
        predicted, ego = self._predicted_box(), self.stack.speed_at(frame.stamp_s)
        return PerceptionJob(frame, predicted, ego, net)

    def complete(self, job: PerceptionJob) -> Observation:
        """Perception on the prepared frame, stamped with its latency and handed to the
        outbox; returns the Observation handed on."""
        frame, predicted, ego = job.frame, job.predicted_box, job.ego_speed_mps
        if self._staged is not None:
            obs = self._staged.finish(
                job.net, frame.stamp_s, frame.index, predicted_box=predicted, ego_speed_mps=ego
            )
        else:
            obs = self.perception.process(
                frame.image, frame.stamp_s, frame.index, predicted_box=predicted, ego_speed_mps=ego
            )
        if not isinstance(obs, Observation):
            raise TypeError(f"process() returned {type(obs).__name__}, not an Observation")
        obs = replace(obs, latency_s=self.clock.now_s() - frame.stamp_s)
        self._outbox(obs)
        with self._lock:
            self._perceived += 1
            first = frame.stamp_s if self._stamps_s is None else self._stamps_s[0]
            self._stamps_s = (first, frame.stamp_s)
            done = self.max_frames is not None and self._perceived >= self.max_frames
        if done:
            self._request_stop(f"{self.max_frames} frames processed")
        return obs

    def _enrol(self, frame: Frame, net: Any = None) -> None:
        """Capture the escortee's reference when the start policy asks for it: from the
        frame's network pass when the two stages made one and the perception can enrol
        from it (``enrol_pass``; EscortPerception can while the pass holds the real
        detector's boxes of this very frame), else from the frame."""
        now = self.clock.now_s()
        with self._lock:
            if self._arm_requested:  # a new escort: forget the old reference
                self._arm_requested, self._enrolled = False, False
                self._armed_until_s = now + self.stack.cfg.escort.acquire_timeout_s
                self.stack.set_reference_captured(False)
                reset = getattr(self.perception, "reset", None)
                if callable(reset):
                    reset()
            auto = self.start == "auto" and not self._enrolled
            armed = self._armed_until_s is not None and now <= self._armed_until_s
        if not (auto or armed) or not self._enrol_on(frame, net):
            return
        with self._lock:
            self._enrolled, self._armed_until_s = True, None
            self._enrolments += 1
        self.stack.set_reference_captured(True)
        if auto:
            self.stack.operator(OperatorCommand.START)
            log.info("escortee enrolled from frame %d: escort started", frame.index)
        else:
            log.info("escortee enrolled from frame %d", frame.index)

    def _enrol_on(self, frame: Frame, net: Any) -> bool:
        by_pass = getattr(self._staged, "enrol_pass", None) if net is not None else None
        if callable(by_pass):
            enrolled = by_pass(net)
            if enrolled is not None:
                return bool(enrolled)
        return bool(self.perception.enrol(frame.image))

    def _predicted_box(self) -> BoxPx | None:
        """Where the tracker's newest estimate puts the escortee in the image (or None)."""
        return self.stack.predicted_subject_box()
