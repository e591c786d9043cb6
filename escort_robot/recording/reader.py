"""Read a recording back into typed records, also one cut short by a crash.

The file is read front to back with mcap's stream reader, which needs neither the
summary nor the footer; chunks are CRC-checked, and the first record that cannot be
read (a chunk cut by SIGKILL or a full disk) ends the data: everything before it is
returned and :attr:`Recording.truncated` says why the rest was not.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from escort_robot.config import Config
from escort_robot.recording.frames import Frame
from escort_robot.recording.schema import (
    TOPIC_TO_CHANNEL,
    Event,
    Prompt,
    TickInfo,
    from_json,
)
from escort_robot.runtime.control_stack import TickRecord
from escort_robot.types import (
    Command,
    Decision,
    Estimate,
    Fault,
    Observation,
    Odometry,
    Transition,
    Twist,
)

_TICK_PARTS: dict[str, type] = {
    "observation": Observation,
    "odometry": Odometry,
    "estimate": Estimate,
    "decision": Decision,
    "command": Command,
    "fault": Fault,
}


class RecordingReadError(Exception):
    """The file is missing, unreadable or not an escort-robot MCAP recording."""


@dataclass
class Recording:
    path: Path
    ticks: list[TickRecord] = field(default_factory=list)
    tick_infos: list[TickInfo] = field(default_factory=list)  # parallel to ``ticks``
    config: Config | None = None
    config_data: dict[str, Any] | None = None
    frames: list[Frame] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    reported_faults: list[Fault] = field(default_factory=list)
    prompts: list[Prompt] = field(default_factory=list)
    transitions: list[Transition] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)
    truncated: str | None = None  # why reading stopped early; None: the file is complete
    config_error: str | None = None  # the recorded config did not validate

    @property
    def duration_s(self) -> float:
        return self.ticks[-1].stamp_s - self.ticks[0].stamp_s if self.ticks else 0.0


def iter_raw(path: str | Path) -> Iterator[tuple[str, Message]]:
    """(channel name, message) in file order; stops quietly at an unreadable tail.

    Raises :class:`RecordingReadError` when the file is not an MCAP file at all.
    Unknown topics are yielded with their topic as the name.
    """
    yield from _Scan(Path(path)).messages()


class _Scan:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.truncated: str | None = None
        self.metadata: dict[str, dict[str, str]] = {}

    def messages(self) -> Iterator[tuple[str, Message]]:
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise RecordingReadError(f"{self.path}: {exc.strerror or exc}") from None
        with f:
            if self.path.stat().st_size == 0:
                raise RecordingReadError(f"{self.path}: empty file")
            channels: dict[int, Channel] = {}
            records = StreamReader(f, validate_crcs=True).records
            first = True
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except InvalidMagic:
                    raise RecordingReadError(f"{self.path}: not an MCAP file") from None
                except Exception as exc:  # a cut or corrupt tail: keep what came before
                    if first:
                        raise RecordingReadError(
                            f"{self.path}: not a readable MCAP file ({_why(exc)})"
                        ) from None
                    self.truncated = f"unreadable after {f.tell()} bytes: {_why(exc)}"
                    return
                first = False
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    topic = ch.topic if ch is not None else f"<channel {record.channel_id}>"
                    yield TOPIC_TO_CHANNEL.get(topic, topic), record


def _why(exc: Exception) -> str:
    text = str(exc)
    name = type(exc).__name__
    return f"{name}: {text}" if text else name


def read_recording(path: str | Path, *, frames: bool = True) -> Recording:
    """Everything in the file, ticks reassembled into :class:`TickRecord`."""
    path = Path(path)
    rec = Recording(path)
    scan = _Scan(path)
    parts: dict[int, dict[str, Any]] = {}
    counts: dict[str, int] = {}
    for name, msg in scan.messages():
        counts[name] = counts.get(name, 0) + 1
        try:
            _take(rec, parts, name, msg, frames)
        except (ValueError, KeyError, TypeError) as exc:
            raise RecordingReadError(
                f"{path}: bad {name} message at log time {msg.log_time} ns: {_why(exc)}"
            ) from None
    rec.truncated = scan.truncated
    rec.metadata = scan.metadata
    rec.message_counts = counts
    if not counts and rec.truncated is None and not rec.metadata:
        raise RecordingReadError(f"{path}: holds no escort-robot messages")
    return rec


def _take(
    rec: Recording, parts: dict[int, dict[str, Any]], name: str, msg: Message, frames: bool
) -> None:
    if name == "frame":
        if frames:
            rec.frames.append(Frame.from_message(json.loads(msg.data)))
        return
    if name.startswith("/"):
        return  # another encoding's channel (the ROS 2 CDR ones): not this reader's
    data = json.loads(msg.data)
    if name in _TICK_PARTS:
        group = parts.setdefault(msg.sequence, {})
        value: Any = from_json(_TICK_PARTS[name], data)
        if name == "fault":
            group.setdefault("faults", []).append(value)
        else:
            group[name] = value
    elif name == "tick":
        info = from_json(TickInfo, data)
        group = parts.pop(msg.sequence, {})
        rec.ticks.append(
            TickRecord(
                stamp_s=info.stamp_s,
                odometry=group.get("odometry"),
                observation=group.get("observation"),
                accepted=info.accepted,
                estimate=group.get("estimate"),
                decision=group["decision"],
                motion=info.motion,
                command=group["command"],
                faults=tuple(group.get("faults", ())),
                operator=info.operator,
                reference_captured=info.reference_captured,
                at_goal=info.at_goal,
                target=None
                if info.target_linear_mps is None or info.target_angular_radps is None
                else Twist(info.target_linear_mps, info.target_angular_radps),
                last_ack_s=info.last_ack_s,
            )
        )
        rec.tick_infos.append(info)
    elif name == "transition":
        rec.transitions.append(from_json(Transition, data))
    elif name == "prompt":
        rec.prompts.append(from_json(Prompt, data))
    elif name == "event":
        rec.events.append(from_json(Event, data))
    elif name == "reported_fault":
        rec.reported_faults.append(from_json(Fault, data))
    elif name == "config":
        rec.config_data = data
        rec.config, rec.config_error = _config(data)


def _config(data: dict[str, Any]) -> tuple[Config | None, str | None]:
    from pydantic import ValidationError

    clean = json.loads(json.dumps(data))
    op = clean.get("operator")
    if isinstance(op, dict) and op.get("token") == "***":
        op["token"] = None  # masked when recorded; replay has no operator view
    try:
        return Config.model_validate_json(json.dumps(clean)), None
    except ValidationError as exc:
        return None, f"{exc.error_count()} problem(s): {exc.errors()[0]['msg']}"
