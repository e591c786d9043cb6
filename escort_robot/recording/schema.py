"""The channels of a recording: topics, schemas, and the recording-only messages.

Every message is JSON encoded by :mod:`escort_robot.recording.codec` (its module doc
has the encoding rules: enums by name, non-finite floats as strings); the table
:data:`CHANNELS` is what docs/recording.md describes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from escort_robot.recording.codec import (
    NUMBER_NOTE,
    check_message,
    dataclass_schema,
    dumps,
    from_json,
    loads,
    pydantic_schema,
    to_json,
)
from escort_robot.types import (
    Command,
    Decision,
    Estimate,
    Fault,
    MotionSample,
    Observation,
    Odometry,
    OperatorCommand,
    Transition,
)

__all__ = [
    "CHANNELS",
    "FORMAT_VERSION",
    "TOPIC_TO_CHANNEL",
    "ChannelSpec",
    "Event",
    "Prompt",
    "TickInfo",
    "check_message",
    "dumps",
    "from_json",
    "loads",
    "to_json",
]

FORMAT_VERSION = "1"


# ------------------------------------------------------------ recording-only types


@dataclass(frozen=True, slots=True)
class TickInfo:
    """The parts of a tick that have no message type of their own.

    ``tick`` joins the tick's messages on the other channels (it is also their MCAP
    sequence number). ``reference_captured``, ``at_goal`` and
    ``target_angular_radps`` are None when the recorder could not see them; replay
    then falls back to what the other channels imply.
    """

    stamp_s: float
    tick: int
    accepted: bool | None
    operator: OperatorCommand | None
    reference_captured: bool | None
    motion: MotionSample
    at_goal: bool | None = None
    target_angular_radps: float | None = None
    target_linear_mps: float | None = None
    last_ack_s: float | None = None


@dataclass(frozen=True, slots=True)
class Prompt:
    stamp_s: float
    text: str


@dataclass(frozen=True, slots=True)
class Event:
    """A free-form timestamped note: start/stop of a run, operator actions, warnings."""

    stamp_s: float
    kind: str
    text: str


# --------------------------------------------------------------------- channels


@dataclass(frozen=True)
class ChannelSpec:
    topic: str
    schema_name: str
    schema: dict[str, Any]
    description: str


def _channel(topic: str, cls: type, description: str) -> ChannelSpec:
    schema = dataclass_schema(cls)
    schema["description"] = f"{description}; {NUMBER_NOTE}"
    return ChannelSpec(topic, f"escort_robot.{cls.__name__}", schema, description)


COMPRESSED_IMAGE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.CompressedImage",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


def _config_spec() -> ChannelSpec:
    from escort_robot.config import Config

    return ChannelSpec(
        "/escort/config",
        "escort_robot.Config",
        pydantic_schema(Config),
        "the merged configuration the run used (operator.token masked), once at start",
    )


CHANNELS: dict[str, ChannelSpec] = {
    "tick": _channel(
        "/escort/tick",
        TickInfo,
        "one per control tick, written after the tick's other messages; joins them by 'tick'",
    ),
    "observation": _channel(
        "/escort/observation", Observation, "the observation the tick consumed (stamp_s: capture)"
    ),
    "estimate": _channel("/escort/estimate", Estimate, "the tracker's estimate at the tick"),
    "decision": _channel(
        "/escort/decision", Decision, "the state machine's decision, with its reason"
    ),
    "command": _channel("/escort/command", Command, "the twist sent to the base"),
    "odometry": _channel("/escort/odometry", Odometry, "the base's odometry read at the tick"),
    "transition": _channel("/escort/transition", Transition, "mode changes, with their reasons"),
    "prompt": _channel("/escort/prompt", Prompt, "what the robot said to the escortee"),
    "fault": _channel("/escort/fault", Fault, "faults raised during a tick"),
    "reported_fault": _channel(
        "/escort/reported_fault",
        Fault,
        "faults reported from outside the tick (camera, perception); act on the next tick",
    ),
    "event": _channel("/escort/event", Event, "free-form run events (start, stop, notes)"),
    "config": _config_spec(),
    "frame": ChannelSpec(
        "/escort/camera/rear",
        "foxglove.CompressedImage",
        COMPRESSED_IMAGE_SCHEMA,
        "downscaled JPEG frames of the rear camera",
    ),
}
TOPIC_TO_CHANNEL: dict[str, str] = {spec.topic: name for name, spec in CHANNELS.items()}
