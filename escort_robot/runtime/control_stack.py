"""One control tick: tracker → behaviours → motion → safety → driver.

The stack owns no thread and reads no wall clock: :class:`ControlLoop` calls
:meth:`ControlStack.tick` at a fixed rate on an injected clock, perception hands
observations in with :meth:`ControlStack.submit`, and every tick's inputs and outputs
are published as a :class:`TickRecord` to listeners (recorder, operator view, tests).

Where a frame is fused. The tracker's update (association already done, a Kalman
update, the action filter: 0.1-0.4 ms in Python) runs in ``submit``, on the caller's
thread (the perception thread on the robot), whenever the pose history already covers
the frame's capture time, which it does for any real camera (capture to observation
takes 20-45 ms, a tick 10 ms). The tick then only reads the estimate, and costs the same
with or without a frame. An observation the poses do not cover yet (newer than the
newest odometry, or before any), or one arriving while the last fused one is still
unread by a tick, waits in a newest-wins mailbox and the next tick fuses it, as every
tick once did. Either way each tick records at most one observation, the one it saw,
and a frame covered by the poses is placed with the same pose wherever it is fused:
the two paths give the same estimates, and a recording replays exactly.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from escort_robot.behaviours import EscortStateMachine
from escort_robot.clock import Clock
from escort_robot.config import Config
from escort_robot.hardware import HardwareError, MotorDriver, Prompter
from escort_robot.motion import HeadingSource, SpeedProfiler
from escort_robot.records import TickRecord
from escort_robot.runtime.mailbox import Latest
from escort_robot.runtime.pose_history import PoseHistory
from escort_robot.safety import SafetyLayer
from escort_robot.tracking.calibration import BoxCalibration
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import (
    MOVING_MODES,
    ZERO_TWIST,
    BehaviourInput,
    BoxPx,
    Command,
    Fault,
    Mode,
    Observation,
    Odometry,
    OperatorCommand,
    Transition,
    Twist,
)

log = logging.getLogger("escort_robot.control")

# Speed below which a terminated escort counts as stopped and the driver is disabled.
_STOPPED_MPS = 0.01
_MOVING = tuple(MOVING_MODES)


def _fault_text(faults: list[Fault]) -> str | None:
    """The behaviours' view of this tick's faults: one line, None when there is none."""
    return "; ".join(f"{f.source}: {f.message}" for f in faults) or None


@dataclass
class StackCounters:
    ticks: int = 0
    observations: int = 0
    observations_rejected: int = 0
    # Of the observations, those the tick fused itself (the poses did not cover them
    # when they were handed in): ControlStack's docstring, "where a frame is fused".
    observations_fused_by_tick: int = 0
    driver_errors: int = 0
    faults: int = 0
    prompts: int = 0
    transitions: list[Transition] = field(default_factory=list)


class ControlStack:
    """The controller. Build it, ``start()`` an escort via the operator, then ``tick()``."""

    def __init__(
        self,
        cfg: Config,
        driver: MotorDriver,
        clock: Clock,
        heading: HeadingSource,
        prompter: Prompter,
        box_calibration: BoxCalibration | None = None,
    ) -> None:
        """``box_calibration``: the perception model's measured box calibration (its
        folder's box_calibration.json), used where the configuration leaves the
        ``tracking.box_*`` keys unset."""
        self.cfg = cfg
        self.driver = driver
        self.clock = clock
        self.heading = heading
        self.prompter = prompter
        period_s = cfg.control_period_s
        limits = cfg.effective_limits()
        self.tracker = SubjectTracker(
            cfg.tracking, cfg.robot.camera, cfg.control.max_perception_age_s, box_calibration
        )
        self.behaviour = EscortStateMachine(cfg.escort)
        self.profiler = SpeedProfiler(limits, period_s, cfg.control.odometry_resync_mps)
        self.safety = SafetyLayer(limits, period_s, cfg.control.driver_ack_timeout_s)
        # Observations the next tick fuses itself (module docstring: where a frame is fused).
        self.observations: Latest[Observation] = Latest()
        self.poses = PoseHistory()
        self._poses_lock = threading.Lock()  # poses: written by the tick, read by perception
        # The tracker: fed by submit() (perception's thread), read and reset by the tick.
        self._track_lock = threading.RLock()
        self._fused: tuple[Observation, bool] | None = None  # fused in submit, not yet ticked
        self.counters = StackCounters()
        self.listeners: list[Callable[[TickRecord], None]] = []
        # Faults reported from outside the tick (camera, perception), as they arrive.
        self.fault_listeners: list[Callable[[Fault], None]] = []
        self.reference_captured = False
        self._operator: list[OperatorCommand] = []
        self._op_lock = threading.Lock()
        self._pending_faults: list[Fault] = []
        self._at_goal = False
        self._driver_disabled = False
        # From a driver's first failed transaction until RESET only zero is sent: a base
        # whose replies are lost or garbled may still obey every command, so a braking
        # profile stretched by the driver's retries would keep it twitching; zero lets
        # its own ramp brake it and keeps its watchdog fed.
        self.driver_latched: str | None = None
        self._logged_fault_sources: set[str] = set()
        self._last_odom: Odometry | None = None
        self.last_record: TickRecord | None = None

    # ------------------------------------------------------------------ inputs

    def speed_at(self, stamp_s: float) -> float:
        """The base's forward speed at ``stamp_s`` from its odometry (interpolated; the
        nearest end of the last two seconds outside them; 0.0 before the first report, when
        the robot has not moved). Safe from any thread: perception asks it per frame."""
        with self._poses_lock:
            odom = self.poses.at(stamp_s)
        return 0.0 if odom is None else odom.linear_mps

    def predicted_subject_box(self) -> BoxPx | None:
        """Where the newest estimate puts the escortee in the camera image (camera pixels);
        None when not tracking. Perception's motion gate takes it."""
        last = self.last_record
        est = None if last is None else last.estimate
        if est is None or not self.reference_captured:
            return None
        with self._track_lock:
            return self.tracker.predicted_box(est)

    def submit(self, obs: Observation) -> None:
        """Perception's hand-off (thread-safe): fused into the tracker now when the pose
        history covers its capture time and nothing older is waiting for a tick; otherwise
        it waits for the next tick (newest wins, an overwritten one counts as dropped)."""
        with self._track_lock:
            if self._fused is None and not self.observations.fresh:
                with self._poses_lock:
                    covered = self.poses.covers(obs.stamp_s)
                    at_capture = self.poses.at(obs.stamp_s) if covered else None
                if at_capture is not None:
                    self._fused = (obs, self._fuse(obs, at_capture))
                    return
            self.observations.put(obs)

    def _fuse(self, obs: Observation, at_capture: Odometry) -> bool:
        """One observation into the tracker (the caller holds the tracker's lock)."""
        accepted = self.tracker.observe(obs, at_capture)
        self.counters.observations += 1
        if not accepted and obs.subject is not None:
            self.counters.observations_rejected += 1
        return accepted

    def operator(self, command: OperatorCommand) -> None:
        """Queue an operator command for the next tick (thread-safe)."""
        with self._op_lock:
            self._operator.append(command)

    def set_reference_captured(self, captured: bool) -> None:
        """Perception enrolled (or dropped) the escortee's reference."""
        self.reference_captured = captured

    def report_fault(self, source: str, message: str) -> None:
        """A fault from outside the tick (camera thread, perception): halt next tick."""
        fault = Fault(self.clock.now_s(), source, message)
        self._pending_faults.append(fault)
        for listener in self.fault_listeners:
            listener(fault)

    @property
    def mode(self) -> Mode:
        return self.behaviour.mode

    # -------------------------------------------------------------------- tick

    def tick(self) -> TickRecord:
        now = self.clock.now_s()
        # Faults found after last tick's behaviour step reach the behaviours now; they
        # were already recorded and logged when they happened.
        carried, self._pending_faults = self._pending_faults, []
        faults: list[Fault] = []

        odom = self._read_odometry(now, faults)
        if odom is not None:
            with self._poses_lock:
                self.poses.add(odom)
            self._last_odom = odom
        pose = odom or self._last_odom

        obs: Observation | None
        accepted: bool | None = None
        with self._track_lock:
            fused, self._fused = self._fused, None
            if fused is not None:  # fused by submit() since the last tick
                obs, accepted = fused
            else:
                obs = self.observations.take()
                if obs is not None and pose is not None:
                    accepted = self._fuse(obs, self.poses.at(obs.stamp_s) or pose)
                    self.counters.observations_fused_by_tick += 1
            estimate = self.tracker.estimate(now, pose) if pose is not None else None

        # A disabled driver is sent nothing, so there is nothing to acknowledge.
        last_ack_s = self.driver.last_ack_s
        ack_fault = None if self._driver_disabled else self.safety.assess(now, last_ack_s)
        if ack_fault:
            faults.append(Fault(now, "driver", ack_fault))

        # The usual tick has no operator command: no call (the queue is read unlocked).
        op = self._next_operator() if self._operator else None
        if op is None:
            pass  # the usual tick: neither test below (each a global and an attribute lookup)
        elif op is OperatorCommand.RESET:
            if self.safety.reset():
                self.profiler.reset()
                self._reset_tracker()
                self.reference_captured = False
                self._driver_disabled = False
                self.driver_latched = None
                self._logged_fault_sources.clear()
                self._enable_driver(now, faults)
            else:
                log.warning("reset refused at %.3f s: still braking to a stop", now)
                op = None
        elif op is OperatorCommand.START:
            self._reset_tracker()
            self._at_goal = False

        # Built only when there is a fault: most ticks have none (a join over an empty
        # generator still costs a tick ~1 us).
        fault_text = _fault_text(carried + faults) if carried or faults else None
        last = self.last_record  # the speed commanded last tick (lead-off, keeping pace)
        # The tick's records are built by position, in their field order: keywords cost
        # a real-time tick several µs (docs/benchmarks.md, "The tick, lighter still").
        decision = self.behaviour.step(
            BehaviourInput(
                now,  # stamp_s
                estimate if self.reference_captured else None,  # estimate
                self._at_goal,  # at_goal
                fault_text,  # fault
                op,  # operator
                self.reference_captured,  # reference_captured
                0.0 if last is None else last.command.twist.linear_mps,  # linear_mps
            )
        )
        if decision.mode is Mode.FAULT and not self.safety.latched:
            self.safety.latch(decision.reason)

        angular = 0.0
        # A tuple, not MOVING_MODES: hashing an Enum runs Python code (Enum.__hash__).
        if decision.mode in _MOVING and pose is not None:
            angular, self._at_goal = self.heading.command(pose, decision.target_linear_mps)
        target = Twist(decision.target_linear_mps, angular)
        motion = self.profiler.step(target, emergency=decision.emergency, measured=odom)
        late: list[Fault] = []
        if motion.error:
            late.append(Fault(now, "motion", motion.error))
        verdict = self.safety.filter(motion.twist, now)
        if verdict.fault:
            late.append(Fault(now, "safety", verdict.fault))
        twist = verdict.twist
        if self.driver_latched is not None:
            twist = ZERO_TWIST

        self._send(now, twist, late)
        faults.extend(late)
        self._pending_faults.extend(late)
        if decision.disable_driver and not self._driver_disabled:
            moving = abs(twist.linear_mps) > _STOPPED_MPS or abs(twist.angular_radps) > 0.01
            if not moving:
                errors: list[Fault] = []
                self._disable_driver(now, errors)
                faults.extend(errors)
                self._pending_faults.extend(errors)

        if decision.prompt:
            self.counters.prompts += 1
            self.prompter.say(decision.prompt, now)
        if decision.transition is not None:
            t = decision.transition
            self.counters.transitions.append(t)
            log.info(
                "transition %s -> %s at %.3f s: %s",
                t.from_mode.value,
                t.to_mode.value,
                t.stamp_s,
                t.reason,
            )
        for f in faults:
            self.counters.faults += 1
            # One line per fault source until the operator resets: a silent base would
            # otherwise log every tick.
            if f.source not in self._logged_fault_sources:
                self._logged_fault_sources.add(f.source)
                log.warning("fault from %s at %.3f s: %s", f.source, f.stamp_s, f.message)

        command = Command(
            now,  # stamp_s
            twist,
            decision.mode,  # mode
            decision.emergency or motion.emergency or self.safety.latched,  # emergency
            motion.linear_accel_mps2,  # linear_accel_mps2
            motion.angular_accel_radps2,  # angular_accel_radps2
        )
        record = TickRecord(
            now,  # stamp_s
            odom,  # odometry
            obs,  # observation
            accepted,
            estimate,
            decision,
            motion,
            command,
            tuple(faults) if faults else (),  # faults
            op,  # operator
            self.reference_captured,  # reference_captured
            self._at_goal,  # at_goal
            target,
            last_ack_s,
        )
        self.counters.ticks += 1
        self.last_record = record
        for listener in self.listeners:
            listener(record)
        return record

    # --------------------------------------------------------------- helpers

    def _reset_tracker(self) -> None:
        """Forget the escortee's track, and any frame fused into it but not yet ticked."""
        with self._track_lock:
            self.tracker.reset()
            self._fused = None

    def _next_operator(self) -> OperatorCommand | None:
        if not self._operator:  # the usual tick: no lock taken (a list's length is atomic)
            return None
        with self._op_lock:
            return self._operator.pop(0) if self._operator else None

    def _read_odometry(self, now: float, faults: list[Fault]) -> Odometry | None:
        try:
            odom = self.driver.odometry()
        except HardwareError as exc:
            self._latch_driver(f"odometry failed: {exc}")
            faults.append(Fault(now, "driver", f"odometry failed: {exc}"))
            return None
        fin = math.isfinite  # written out: all() over a generator costs ~4x, every tick
        if not (
            fin(odom.x_m)
            and fin(odom.y_m)
            and fin(odom.yaw_rad)
            and fin(odom.linear_mps)
            and fin(odom.angular_radps)
        ):
            faults.append(Fault(now, "driver", "odometry is not finite"))
            return None
        return odom

    def _send(self, now: float, twist: Twist, faults: list[Fault]) -> None:
        if self._driver_disabled:
            return
        try:
            self.driver.send(twist)
        except HardwareError as exc:
            self.counters.driver_errors += 1
            # Next tick's behaviours see it and latch FAULT; from now on only zero is sent.
            faults.append(Fault(now, "driver", f"{type(exc).__name__}: {exc}"))
            self._latch_driver(f"{type(exc).__name__}: {exc}")

    def _latch_driver(self, reason: str) -> None:
        if self.driver_latched is None:
            self.driver_latched = reason
            log.warning("driver fault: only zero goes to the base until a reset (%s)", reason)

    def _disable_driver(self, now: float, faults: list[Fault]) -> None:
        try:
            self.driver.stop()
            self.driver.disable()
            self._driver_disabled = True
            log.info("driver disabled at %.3f s (escort terminated)", now)
        except HardwareError as exc:
            faults.append(Fault(now, "driver", f"disable failed: {exc}"))

    def _enable_driver(self, now: float, faults: list[Fault]) -> None:
        try:
            self.driver.enable()
        except HardwareError as exc:
            faults.append(Fault(now, "driver", f"enable failed: {exc}"))

    def shutdown(self) -> None:
        """Brake to zero now (signal handler / exit path): best effort, never raises."""
        try:
            self.driver.stop()
        except HardwareError as exc:
            log.error("stop on shutdown failed: %s", exc)
        except Exception as exc:  # a driver's own bug must not end the exit path here
            log.error("stop on shutdown failed (%s: %s)", type(exc).__name__, exc)
            log.debug("driver traceback", exc_info=True)
