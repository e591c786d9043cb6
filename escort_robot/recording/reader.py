"""Read a recording back into typed records, also one cut short or damaged.

The file is walked front to back by :mod:`.scan`, which needs neither the summary nor
the footer and CRC-checks every chunk. Damage in the middle (bytes that do not read)
is skipped to the next good chunk and listed in :attr:`Recording.damage`, with the
ticks it cost in :attr:`Recording.ticks_missing`; an unreadable tail (a chunk cut by
SIGKILL or a full disk) ends the data, and :attr:`Recording.truncated` says why.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Header, Message, Metadata

from escort_robot.config import Config
from escort_robot.recording.frames import Frame
from escort_robot.recording.layout import LIBRARY_PREFIX, default_channel_ids
from escort_robot.recording.scan import Damage, NotMcapError, Walk
from escort_robot.recording.schema import (
    TOPIC_TO_CHANNEL,
    Event,
    Prompt,
    TickInfo,
    from_json,
)
from escort_robot.records import TickRecord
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
    damage: list[Damage] = field(default_factory=list)  # skipped mid-file, then resumed
    unknown_channel_messages: int = 0  # messages whose channel record was lost

    @property
    def skipped_bytes(self) -> int:
        return sum(d.skipped_bytes for d in self.damage)

    @property
    def ticks_missing(self) -> int:
        """Ticks absent between the first and the last read (their numbers skip)."""
        ticks = [i.tick for i in self.tick_infos]
        return sum(max(b - a - 1, 0) for a, b in itertools.pairwise(ticks))

    def loss_lines(self) -> list[str]:
        """One line per loss, for a command to print (empty: nothing lost)."""
        lines = [f"damaged: {d.describe()}" for d in self.damage]
        if self.ticks_missing:
            lines.append(f"damaged: {self.ticks_missing} ticks missing between those read")
        if self.truncated:
            lines.append(f"cut short: {self.truncated}")
        if self.unknown_channel_messages:
            lines.append(
                f"damaged: {self.unknown_channel_messages} messages of unknown channels skipped"
            )
        return lines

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
        self.damage: list[Damage] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.unknown_channel_messages = 0

    def messages(self) -> Iterator[tuple[str, Message]]:
        try:
            if self.path.stat().st_size == 0:
                raise RecordingReadError(f"{self.path}: empty file")
        except OSError as exc:
            raise RecordingReadError(f"{self.path}: {exc.strerror or exc}") from None
        walk = Walk(self.path)
        channels: dict[int, Channel] = {}
        ours = False  # written by a Recorder (the header's library)
        records = walk.records()
        try:
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except NotMcapError:
                    raise RecordingReadError(f"{self.path}: not an MCAP file") from None
                except OSError as exc:
                    raise RecordingReadError(f"{self.path}: {exc.strerror or exc}") from None
                if isinstance(record, Header):
                    ours = record.library.startswith(LIBRARY_PREFIX)
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is not None:
                        yield TOPIC_TO_CHANNEL.get(ch.topic, ch.topic), record
                    elif ours and record.channel_id in default_channel_ids():
                        # The chunk declaring the channels was damaged: a recorder
                        # always numbers them the same way.
                        yield default_channel_ids()[record.channel_id], record
                    else:
                        self.unknown_channel_messages += 1
        finally:
            self.damage = walk.skipped
            cut = walk.cut
            self.truncated = None if cut is None else cut.describe()
        if cut is not None and cut.offset == len(b"\x89MCAP0\r\n") and not walk.skipped:
            raise RecordingReadError(f"{self.path}: not a readable MCAP file ({cut.reason})")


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
    rec.damage = scan.damage
    rec.unknown_channel_messages = scan.unknown_channel_messages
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
