"""What the operator page shows, as plain JSON: the controller's latest tick and an event log.

:class:`EventLog` listens to the control stack (prompts, faults, transitions, operator
commands as the tick consumed them) and keeps the last few; :func:`state_json` turns
``stack.last_record`` plus that log into the ``/api/state`` document. Both run off the
control thread's hot path: the listener only appends to a bounded deque when something
happened, and the snapshot is built on the web thread.

JSON has no NaN or infinity (a browser's ``JSON.parse`` rejects them), so every
non-finite number becomes ``null``.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from escort_robot.types import ACTION_NAMES, Fault, Mode, OperatorCommand

if TYPE_CHECKING:
    from escort_robot.records import TickRecord
    from escort_robot.runtime.control_stack import ControlStack

EventKind = Literal["prompt", "fault", "transition", "operator", "halted", "terminated"]

# A fault source that keeps reporting (a silent base faults every tick) is logged once,
# then again only after it has been quiet this long.
_FAULT_REPEAT_S = 2.0


@dataclass(frozen=True, slots=True)
class Event:
    stamp_s: float
    kind: EventKind
    text: str

    def as_json(self) -> dict[str, Any]:
        return {"stamp_s": _num(self.stamp_s), "kind": self.kind, "text": self.text}


class EventLog:
    """The last ``max_events`` prompts/faults/transitions/commands, and the open alert.

    The alert is what staff must look at now: the newest prompt or fault, or entering
    halted / terminated (kind: the mode); an operator ACKNOWLEDGE or RESET consumed by a
    tick, or a return to idle, clears it. Entering FAULT keeps the fault that caused it.
    """

    def __init__(self, max_events: int = 50) -> None:
        self._events: deque[Event] = deque(maxlen=max_events)
        self._lock = threading.Lock()
        self._fault_last_s: dict[str, float] = {}
        self.alert: Event | None = None
        # Most ticks consume no observation (camera 30 fps, control 50-100 Hz): keep the
        # newest one's head count for the page.
        self.people_in_view: int | None = None
        self.faults_logged = 0  # fault events logged (repeats of a persisting fault excluded)

    def attach(self, stack: ControlStack) -> None:
        stack.listeners.append(self.on_tick)
        stack.fault_listeners.append(self.on_fault)

    def detach(self, stack: ControlStack) -> None:
        if self.on_tick in stack.listeners:
            stack.listeners.remove(self.on_tick)
        if self.on_fault in stack.fault_listeners:
            stack.fault_listeners.remove(self.on_fault)

    def events(self) -> list[Event]:
        with self._lock:
            return list(self._events)

    # ------------------------------------------------------------- listeners

    def on_tick(self, record: TickRecord) -> None:
        """Control-thread listener: cheap unless something happened this tick."""
        if record.observation is not None:
            self.people_in_view = len(record.observation.people)
        d = record.decision
        quiet = record.operator is None and d.prompt is None and d.transition is None
        if quiet and not record.faults:
            return
        with self._lock:
            op = record.operator
            if op is not None:
                self._add(Event(record.stamp_s, "operator", f"operator {op.value}"))
                if op in (OperatorCommand.ACKNOWLEDGE, OperatorCommand.RESET):
                    self.alert = None
                if op is OperatorCommand.RESET:
                    self._fault_last_s.clear()
            t = d.transition
            if t is not None:
                text = f"{t.from_mode.value} → {t.to_mode.value}: {t.reason}"
                self._add(Event(t.stamp_s, "transition", text))
                if t.to_mode is Mode.HALTED:
                    self.alert = Event(t.stamp_s, "halted", t.reason)
                elif t.to_mode is Mode.TERMINATED:
                    self.alert = Event(t.stamp_s, "terminated", t.reason)
                elif t.to_mode is Mode.FAULT and (self.alert is None or self.alert.kind != "fault"):
                    self.alert = Event(t.stamp_s, "fault", t.reason)
                elif t.to_mode is Mode.IDLE:
                    self.alert = None
            if d.prompt is not None:
                self.alert = self._add(Event(record.stamp_s, "prompt", d.prompt))
            for fault in record.faults:
                self._add_fault(fault)

    def on_fault(self, fault: Fault) -> None:
        """A fault reported outside the tick (camera, perception threads)."""
        with self._lock:
            self._add_fault(fault)

    # --------------------------------------------------------------- helpers

    def _add(self, event: Event) -> Event:
        self._events.append(event)
        return event

    def _add_fault(self, fault: Fault) -> None:
        last = self._fault_last_s.get(fault.source)
        self._fault_last_s[fault.source] = fault.stamp_s
        if last is not None and fault.stamp_s - last < _FAULT_REPEAT_S:
            return
        self.faults_logged += 1
        self.alert = self._add(Event(fault.stamp_s, "fault", f"{fault.source}: {fault.message}"))


def _num(value: float | None, digits: int = 3) -> float | None:
    """A JSON-safe number: rounded, non-finite -> None."""
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def state_json(stack: ControlStack, log: EventLog, controls_enabled: bool) -> dict[str, Any]:
    """The ``/api/state`` document for the stack's latest tick (see docs/operator.md)."""
    now_s = stack.clock.now_s()
    rec = stack.last_record
    c = stack.counters
    out: dict[str, Any] = {
        "now_s": _num(now_s),
        "stamp_s": None,
        "tick_age_s": None,
        "mode": stack.mode.value,
        "reason": None,
        "emergency": False,
        "reference_captured": stack.reference_captured,
        "escortee": None,
        "speed": None,
        "people": None,
        "alert": log.alert.as_json() if log.alert is not None else None,
        "events": [e.as_json() for e in reversed(log.events())],  # newest first
        "counters": {
            "ticks": c.ticks,
            "observations": c.observations,
            "observations_rejected": c.observations_rejected,
            "driver_errors": c.driver_errors,
            "faults": c.faults,
            "prompts": c.prompts,
            "transitions": len(c.transitions),
            "faults_logged": log.faults_logged,
        },
        "controls_enabled": controls_enabled,
    }
    if rec is None:
        return out
    out.update(
        stamp_s=_num(rec.stamp_s),
        tick_age_s=_num(now_s - rec.stamp_s),
        mode=rec.decision.mode.value,
        reason=rec.decision.reason,
        emergency=rec.command.emergency,
        speed={
            "commanded_mps": _num(rec.command.twist.linear_mps),
            "target_mps": _num(rec.decision.target_linear_mps),
            "angular_radps": _num(rec.command.twist.angular_radps),
            "measured_mps": _num(rec.odometry.linear_mps) if rec.odometry else None,
        },
    )
    out["people"] = log.people_in_view
    est = rec.estimate
    if est is not None and stack.reference_captured:
        out["escortee"] = {
            "seen": est.seen,
            "gap_m": _num(est.gap_m),
            "gap_sigma_m": _num(est.gap_sigma_m),
            "gap_rate_mps": _num(est.gap_rate_mps),
            "bearing_deg": _num(math.degrees(est.bearing_rad), 1),
            "confidence": _num(est.confidence),
            "measurement_age_s": _num(est.measurement_age_s),
            "action": ACTION_NAMES[int(est.action)],
            "action_probs": {
                n: _num(p) for n, p in zip(ACTION_NAMES, est.action_probs, strict=True)
            },
        }
    return out
