"""Re-run the controller on a recording and report where its decisions differ.

Open-loop replay: the recorded odometry stands in for the base, the recorded
observations for perception, the recorded operator commands and reference flag for
the operator; a real :class:`ControlStack` (tracker, behaviours, motion, safety)
built from the given configuration ticks at the recorded tick stamps on a fake
clock. Tick k of the replay sees exactly what tick k of the recording saw, so with
the recorded configuration every decision is reproduced bit for bit, and a changed
threshold shows up as the first tick whose decision differs.

What is replayed rather than re-computed: the base (odometry, and the driver
errors the recorded faults name: failed odometry reads, refused or lost sends,
failed enable/disable), acknowledgements (each successful send is acknowledged at
once; a recording made against a base with a long ack delay can differ near the
ack timeout), and the heading source (the recorded target angular speed and
at-goal flag where the recording has them; otherwise the recorded output angular
speed, and at-goal inferred from the recorded arrival). Being open loop, replay
cannot tell what the escortee would have done had the robot behaved differently:
after the first difference, later ones are consequences, not independent findings.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from escort_robot.clock import FakeClock
from escort_robot.config import Config
from escort_robot.config_load import config_as_dict
from escort_robot.hardware import (
    DriverError,
    HardwareError,
    MotorDriver,
)
from escort_robot.hardware import errors as hw_errors
from escort_robot.recording.reader import Recording, RecordingReadError, read_recording
from escort_robot.recording.schema import TickInfo, to_json
from escort_robot.records import TickRecord
from escort_robot.runtime.stack_factory import build_control_stack
from escort_robot.types import (
    MOVING_MODES,
    Decision,
    Mode,
    Odometry,
    Transition,
    Twist,
)

# Fault texts the stack writes for driver failures (control_stack.py).
_ODOM_FAILED = "odometry failed: "
_ODOM_NOT_FINITE = "odometry is not finite"
_ENABLE_FAILED = "enable failed: "
_DISABLE_FAILED = "disable failed: "


@dataclass(frozen=True)
class Difference:
    tick: int
    stamp_s: float
    field: str
    recorded: Any
    replayed: Any

    def __str__(self) -> str:
        return (
            f"tick {self.tick} at {self.stamp_s:.3f} s: {self.field} "
            f"recorded {self.recorded!r}, replayed {self.replayed!r}"
        )


@dataclass
class ReplayReport:
    path: str
    ticks_compared: int
    differences: list[Difference] = field(default_factory=list)
    differing_ticks: int = 0
    recorded_transitions: list[Transition] = field(default_factory=list)
    replayed_transitions: list[Transition] = field(default_factory=list)
    config_changes: list[str] = field(default_factory=list)  # "key: recorded -> replayed"
    truncated: str | None = None
    replayed: list[TickRecord] = field(default_factory=list, repr=False)

    @property
    def identical(self) -> bool:
        return not self.differences

    @property
    def first_difference(self) -> Difference | None:
        return self.differences[0] if self.differences else None

    def to_json(self, max_differences: int = 1000) -> dict[str, Any]:
        def transitions(ts: Sequence[Transition]) -> list[dict[str, Any]]:
            return [to_json(t) for t in ts]

        first = self.first_difference
        return {
            "recording": self.path,
            "identical": self.identical,
            "ticks_compared": self.ticks_compared,
            "differing_ticks": self.differing_ticks,
            "first_difference": None if first is None else _diff_json(first),
            "differences": [_diff_json(d) for d in self.differences[:max_differences]],
            "differences_total": len(self.differences),
            "config_changes": self.config_changes,
            "recorded_transitions": transitions(self.recorded_transitions),
            "replayed_transitions": transitions(self.replayed_transitions),
            "truncated": self.truncated,
        }

    def summary_lines(self, max_differences: int = 10) -> list[str]:
        lines = [f"replayed {self.ticks_compared} ticks of {self.path}"]
        if self.truncated:
            lines.append(f"recording cut short ({self.truncated}); replayed what was flushed")
        for change in self.config_changes:
            lines.append(f"config: {change}")
        if self.identical:
            lines.append("decisions identical to the recording")
            return lines
        lines.append(
            f"decisions differ on {self.differing_ticks} of {self.ticks_compared} ticks "
            f"({len(self.differences)} field differences); first:"
        )
        lines.extend(f"  {d}" for d in self.differences[:max_differences])
        if len(self.differences) > max_differences:
            lines.append(f"  ... {len(self.differences) - max_differences} more")
        lines.append("transitions, recorded:")
        lines.extend(f"  {_transition_text(t)}" for t in self.recorded_transitions)
        lines.append("transitions, replayed:")
        lines.extend(f"  {_transition_text(t)}" for t in self.replayed_transitions)
        return lines


def _diff_json(d: Difference) -> dict[str, Any]:
    return {
        "tick": d.tick,
        "stamp_s": d.stamp_s,
        "field": d.field,
        "recorded": _jsonable(d.recorded),
        "replayed": _jsonable(d.replayed),
    }


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v


def _transition_text(t: Transition) -> str:
    return f"{t.stamp_s:8.3f} s  {t.from_mode.value} -> {t.to_mode.value}: {t.reason}"


# ------------------------------------------------------------ replayed devices


class ReplayDriver(MotorDriver):
    """A base that reports the recorded odometry and the recorded driver errors."""

    def __init__(self, clock: FakeClock) -> None:
        self._clock = clock
        self._odom: Odometry | None = None
        self._odom_error: str | None = None
        self._odom_nan = False
        self._send_error: HardwareError | None = None
        self._enable_error: str | None = None
        self._disable_error: str | None = None
        self._last_ack_s: float | None = None
        self._connected = True
        self.enabled = True

    def load(self, record: TickRecord) -> None:
        """Script this tick from what the recording saw."""
        self._odom = record.odometry
        self._odom_error = self._send_error = self._enable_error = self._disable_error = None
        self._odom_nan = False
        for f in record.faults:
            if f.source != "driver":
                continue
            msg = f.message
            if msg.startswith(_ODOM_FAILED):
                self._odom_error = msg[len(_ODOM_FAILED) :]
            elif msg == _ODOM_NOT_FINITE:
                self._odom_nan = True
            elif msg.startswith(_ENABLE_FAILED):
                self._enable_error = msg[len(_ENABLE_FAILED) :]
            elif msg.startswith(_DISABLE_FAILED):
                self._disable_error = msg[len(_DISABLE_FAILED) :]
            else:
                self._send_error = _send_error(msg) or self._send_error

    def connect(self) -> None:
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def send(self, twist: Twist) -> None:
        if self._send_error is not None:
            raise self._send_error
        self._last_ack_s = self._clock.now_s()

    def stop(self) -> None:
        return None

    def enable(self) -> None:
        if self._enable_error is not None:
            raise HardwareError(self._enable_error)
        self.enabled = True

    def disable(self) -> None:
        if self._disable_error is not None:
            raise HardwareError(self._disable_error)
        self.enabled = False

    def odometry(self) -> Odometry:
        if self._odom_error is not None:
            raise HardwareError(self._odom_error)
        if self._odom_nan:
            nan = math.nan
            return Odometry(self._clock.now_s(), nan, nan, nan, nan, nan)
        if self._odom is None:
            raise HardwareError("no odometry in the recording for this tick")
        return self._odom

    @property
    def last_ack_s(self) -> float | None:
        return self._last_ack_s

    @property
    def info(self) -> dict[str, str]:
        return {"model": "ReplayDriver", "firmware": "-", "state": "replay"}


def _send_error(message: str) -> HardwareError | None:
    """The exception behind a recorded '<ErrorClass>: <text>' send fault, if it is one."""
    name, sep, text = message.partition(": ")
    if not sep or not name.isidentifier() or not name.endswith("Error"):
        return None
    cls = getattr(hw_errors, name, None)
    if not (isinstance(cls, type) and issubclass(cls, DriverError)):
        cls = type(name, (DriverError,), {})  # a driver's own error class: same name
    err: HardwareError = cls(text)
    return err


class ReplayHeading:
    """Steering as recorded (see the module doc for the fallbacks)."""

    def __init__(self) -> None:
        self.angular_radps = 0.0
        self.at_goal = False

    def command(self, pose: Odometry, linear_mps: float) -> tuple[float, bool]:
        return self.angular_radps, self.at_goal


def _inferred_at_goal(ticks: Sequence[TickRecord]) -> list[bool]:
    """At-goal per tick for recordings without it: true on the last moving tick
    before a recorded arrival (the heading source said so there)."""
    out = [False] * len(ticks)
    arrival_ahead = False
    for k in range(len(ticks) - 1, -1, -1):
        d = ticks[k].decision
        if d.transition is not None and d.transition.to_mode is Mode.ARRIVED:
            arrival_ahead = True
            continue
        if arrival_ahead and d.mode in MOVING_MODES:
            out[k] = True
            arrival_ahead = False
    return out


# ----------------------------------------------------------------------- replay


def replay(
    recording: Recording | str | Path,
    cfg: Config | None = None,
    *,
    atol_mps: float = 1e-9,
    quiet: bool = True,
) -> ReplayReport:
    """Replay ``recording`` with ``cfg`` (default: the recorded configuration).

    ``quiet``: silence the re-run controller's own log lines (transitions, faults),
    which would repeat the recording's.
    """
    control_log = logging.getLogger("escort_robot.control")
    level = control_log.level
    if quiet:
        control_log.setLevel(logging.ERROR)
    try:
        return _replay(recording, cfg, atol_mps)
    finally:
        control_log.setLevel(level)


def _replay(recording: Recording | str | Path, cfg: Config | None, atol_mps: float) -> ReplayReport:
    rec = recording if isinstance(recording, Recording) else read_recording(recording, frames=False)
    if cfg is None:
        if rec.config is None:
            why = rec.config_error or "the recording holds no configuration"
            raise RecordingReadError(f"{rec.path}: {why}; give a configuration to replay with")
        cfg = rec.config
    if not rec.ticks:
        raise RecordingReadError(f"{rec.path}: holds no ticks to replay")

    ticks, infos = rec.ticks, rec.tick_infos
    clock = FakeClock(ticks[0].stamp_s)
    driver = ReplayDriver(clock)
    heading = ReplayHeading()
    stack = build_control_stack(cfg, driver, clock, heading=heading)
    at_goal_fallback = _inferred_at_goal(ticks)
    reported = sorted(rec.reported_faults, key=lambda f: f.stamp_s)
    next_reported = 0

    report = ReplayReport(
        path=str(rec.path),
        ticks_compared=0,
        recorded_transitions=[t.decision.transition for t in ticks if t.decision.transition],
        config_changes=config_changes(rec.config_data, cfg),
        truncated=rec.truncated,
    )
    for k, (recorded, info) in enumerate(zip(ticks, infos, strict=True)):
        clock.sleep_until(recorded.stamp_s)
        driver.load(recorded)
        heading.angular_radps, heading.at_goal = _heading_for(recorded, info, at_goal_fallback[k])
        while next_reported < len(reported) and reported[next_reported].stamp_s <= recorded.stamp_s:
            f = reported[next_reported]
            stack.report_fault(f.source, f.message)
            next_reported += 1
        stack.set_reference_captured(
            True if info.reference_captured is None else info.reference_captured
        )
        if recorded.operator is not None:
            stack.operator(recorded.operator)
        if recorded.observation is not None:
            stack.submit(recorded.observation)
        out = stack.tick()
        report.replayed.append(out)
        if out.decision.transition is not None:
            report.replayed_transitions.append(out.decision.transition)
        diffs = compare_decisions(k, recorded.decision, out.decision, atol_mps)
        if diffs:
            report.differing_ticks += 1
            report.differences.extend(diffs)
        report.ticks_compared += 1
    return report


def _heading_for(
    recorded: TickRecord, info: TickInfo, at_goal_fallback: bool
) -> tuple[float, bool]:
    angular = info.target_angular_radps
    if angular is None:
        angular = recorded.motion.twist.angular_radps
    at_goal = info.at_goal if info.at_goal is not None else at_goal_fallback
    return angular, at_goal


def compare_decisions(
    tick: int, recorded: Decision, replayed: Decision, atol_mps: float = 1e-9
) -> list[Difference]:
    """Field differences between two decisions (target speed within ``atol_mps``)."""
    out: list[Difference] = []

    def differ(name: str, a: Any, b: Any) -> None:
        out.append(Difference(tick, recorded.stamp_s, name, a, b))

    if recorded.mode is not replayed.mode:
        differ("mode", recorded.mode.value, replayed.mode.value)
    a, b = recorded.target_linear_mps, replayed.target_linear_mps
    if not (abs(a - b) <= atol_mps or (math.isnan(a) and math.isnan(b))):
        differ("target_linear_mps", a, b)
    for name in ("reason", "emergency", "prompt", "disable_driver"):
        if getattr(recorded, name) != getattr(replayed, name):
            differ(name, getattr(recorded, name), getattr(replayed, name))
    return out


def config_changes(recorded: dict[str, Any] | None, cfg: Config) -> list[str]:
    """Dotted keys whose value in ``cfg`` differs from the recorded configuration."""
    if recorded is None:
        return ["(the recording holds no configuration to compare with)"]
    now = config_as_dict(cfg)
    out: list[str] = []

    def walk(a: Any, b: Any, prefix: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key), b.get(key), f"{prefix}.{key}" if prefix else key)
        elif a != b and not prefix.startswith("operator."):
            out.append(f"{prefix}: {a!r} -> {b!r}")

    walk(recorded, now, "")
    return out
