"""What every recording file shares: its header's library, compression and channel ids.

A recorder registers the channels of :data:`~escort_robot.recording.schema.CHANNELS`
in that order, so their ids are the same in every file; a reader falls back on that
numbering when the chunk declaring the channels is damaged (:func:`default_channel_ids`).
"""

from __future__ import annotations

import functools
import io
import json

from mcap.writer import CompressionType, Writer

from escort_robot.recording.schema import CHANNELS

LIBRARY_PREFIX = "escort-robot/"  # the MCAP header's library: "escort-robot/0.1.0"


def compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return CompressionType.NONE
    return CompressionType.ZSTD


def register_channels(writer: Writer) -> dict[str, int]:
    """Every channel of :data:`CHANNELS`, in that order: name -> channel id."""
    ids: dict[str, int] = {}
    for name, spec in CHANNELS.items():
        schema_id = writer.register_schema(
            spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
        )
        ids[name] = writer.register_channel(
            spec.topic, "json", schema_id, metadata={"description": spec.description}
        )
    return ids


@functools.cache
def default_channel_ids() -> dict[int, str]:
    """Channel id -> channel name as every recorder assigns them (the same calls in the
    same order): a reader's fallback when the chunk declaring the channels is damaged."""
    writer = Writer(io.BytesIO())
    writer.start()
    return {cid: name for name, cid in register_channels(writer).items()}
