"""Rewrite a cut or damaged recording as a complete MCAP file that any tool opens.

A recording cut by SIGKILL (or a power cut, a full disk) ends without its summary and
footer: the project's reader (:mod:`.reader`) reads it, but mcap's indexed reader
(``make_reader(f).iter_messages()``) raises and other tools may refuse it. ``recover``
walks the file with :mod:`.scan` (skipping damaged bytes to the next good chunk) and
writes every readable schema, channel, message, metadata and attachment record into a
new file with mcap's own writer, which ends it with the summary, the indexes and the
footer. The source is never modified; the target is a new file (never overwritten).
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.writer import Writer

from escort_robot.recording.layout import LIBRARY_PREFIX, compression, default_channel_ids
from escort_robot.recording.scan import Damage, NotMcapError, Walk
from escort_robot.recording.schema import CHANNELS
from escort_robot.recording.target import RecordingError, open_target


class RecoverError(Exception):
    """The source cannot be read at all (missing, not MCAP), or the target not written."""


@dataclass
class RecoverReport:
    source: Path
    target: Path
    messages: int = 0
    ticks: int = 0
    lost_messages: int = 0  # readable, but their channel record was in a damaged part
    damage: list[Damage] = field(default_factory=list)
    complete: bool = False  # the source had its footer and no damage: a plain copy

    def lines(self) -> list[str]:
        head = (
            f"recovered {self.messages} messages ({self.ticks} ticks) of {self.source} "
            f"into {self.target}"
        )
        out = [head + ("; the source was already complete" if self.complete else "")]
        out += [f"  lost: {d.describe()}" for d in self.damage]
        if self.lost_messages:
            out.append(f"  lost: {self.lost_messages} messages whose channel was unreadable")
        return out


def default_target(source: Path) -> Path:
    """``run.mcap`` -> ``run.recovered.mcap`` beside it."""
    return source.with_name(f"{source.stem}.recovered{source.suffix or '.mcap'}")


def recover(source: str | Path, target: str | Path | None = None) -> RecoverReport:
    source = Path(source)
    target = default_target(source) if target is None else Path(target)
    if not source.is_file():
        raise RecoverError(f"{source}: no such file")
    if target.exists() and target.resolve() == source.resolve():
        raise RecoverError(f"{target}: is the source; give another --out")
    walk = Walk(source)
    records = walk.records()
    try:
        first = next(records, None)
    except NotMcapError as exc:
        raise RecoverError(str(exc)) from None
    except OSError as exc:
        raise RecoverError(f"{source}: {exc.strerror or exc}") from None
    try:
        stream = open_target(target)
    except RecordingError as exc:
        raise RecoverError(str(exc)) from None
    report = RecoverReport(source, target)
    tick_topic = CHANNELS["tick"].topic
    with stream:
        writer = Writer(stream, compression=compression())
        header = first if isinstance(first, Header) else Header(profile="", library="")
        ours = header.library.startswith(LIBRARY_PREFIX)
        writer.start(profile=header.profile, library=header.library or "escort-robot recover")
        schemas: dict[int, int] = {0: 0}  # source id -> target id
        channels: dict[int, tuple[int, str]] = {}  # source id -> (target id, topic)
        seen_metadata: set[str] = set()
        pending = [] if first is None or isinstance(first, Header) else [first]
        for record in itertools.chain(pending, records):
            if isinstance(record, Schema) and record.id not in schemas:
                schemas[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channels:
                schema_id = schemas.get(record.schema_id, 0)  # lost schema: schemaless
                channels[record.id] = (
                    writer.register_channel(
                        record.topic, record.message_encoding, schema_id, record.metadata
                    ),
                    record.topic,
                )
            elif isinstance(record, Message):
                known = channels.get(record.channel_id)
                if known is None and ours and record.channel_id in default_channel_ids():
                    # Its channel record was in a damaged chunk: a recorder's channel ids
                    # are always the same, so declare it again from the table.
                    spec = CHANNELS[default_channel_ids()[record.channel_id]]
                    schema_id = writer.register_schema(
                        spec.schema_name, "jsonschema", json.dumps(spec.schema).encode()
                    )
                    known = channels[record.channel_id] = (
                        writer.register_channel(
                            spec.topic, "json", schema_id, {"description": spec.description}
                        ),
                        spec.topic,
                    )
                if known is None:
                    report.lost_messages += 1
                    continue
                writer.add_message(
                    known[0],
                    record.log_time,
                    record.data,
                    record.publish_time,
                    record.sequence,
                )
                report.messages += 1
                report.ticks += known[1] == tick_topic
            elif isinstance(record, Metadata) and record.name not in seen_metadata:
                seen_metadata.add(record.name)
                writer.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time,
                    record.log_time,
                    record.name,
                    record.media_type,
                    record.data,
                )
        report.damage = list(walk.damage)
        report.complete = walk.footer_seen and not walk.damage
        if not report.complete:
            note = {"source": str(source), "losses": [d.describe() for d in walk.damage]}
            writer.add_metadata("escort_robot_recovery", {"report": json.dumps(note)})
        writer.finish()
    return report
