"""Walk an MCAP file record by record, and carry on past damage.

mcap's own readers stop at the first record they cannot read (a stream reader) or
refuse a file without its footer (an indexed reader). A recording damaged in the
middle — a bad sector, a bit flip, a copy gone wrong — would then lose everything
after the damage. This walker instead:

- reads each record from its opcode and length (MCAP's framing: 1-byte opcode,
  little-endian u64 length, body), bounded by the file's size;
- accepts a chunk only when it decompresses, its CRC-32 matches (the recorder always
  writes one) and every record inside parses;
- on anything unreadable, searches forward for the next chunk that passes those
  checks and resumes there, keeping a :class:`Damage` entry (where, how many bytes
  were skipped); with none found, the rest is a cut tail (SIGKILL, a full disk).

Resynchronising only on CRC-checked chunks is what keeps random bytes from being
taken for records: a false match needs a 1-in-2^32 CRC collision after passing the
framing checks. The search restarts from the end of the last *checked* chunk, so a
corrupted length field of an unchecked record (a message index) cannot make it jump
over a good chunk.
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
_FRAME = struct.Struct("<BQ")  # opcode, body length
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression len
_COMPRESSIONS = ("", "zstd", "lz4")
# Larger than any record the recorder writes (chunks end at ~1 MB): a length beyond
# this is damage, not a record to allocate for; and no chunk may claim to decompress
# to more (a damaged or hostile size field would otherwise allocate it).
MAX_RECORD_BYTES = 1 << 30
MAX_CHUNK_BYTES = 1 << 28

_READERS: dict[int, Callable[[ReadDataStream], McapRecord]] = {
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read,
    Opcode.HEADER: Header.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
}


class NotMcapError(Exception):
    """The file does not start with the MCAP magic."""


class _Bad(Exception):
    """A record that cannot be read where it claims to be."""


@dataclass(frozen=True)
class Damage:
    """Bytes the walker could not read. ``resumed_at``: where reading went on (None:
    nowhere — the rest of the file, from ``offset``, is unreadable)."""

    offset: int
    skipped_bytes: int
    reason: str
    resumed_at: int | None

    def describe(self) -> str:
        if self.resumed_at is None:
            return f"unreadable after {self.offset} bytes: {self.reason}"
        return (
            f"{self.skipped_bytes} unreadable bytes skipped at offset {self.offset} "
            f"({self.reason}); reading resumed at {self.resumed_at}"
        )


@dataclass
class Walk:
    """The records of one file in file order (chunks opened), and what was skipped."""

    path: Path
    damage: list[Damage] = field(default_factory=list)
    footer_seen: bool = False
    size_bytes: int = 0

    @property
    def cut(self) -> Damage | None:
        """The unreadable tail, if the file ends in one."""
        last = self.damage[-1] if self.damage else None
        return last if last is not None and last.resumed_at is None else None

    @property
    def skipped(self) -> list[Damage]:
        """Damage in the middle: bytes skipped with good records after them."""
        return [d for d in self.damage if d.resumed_at is not None]

    def records(self) -> Iterator[McapRecord]:
        """Header, Schema, Channel, Message, Metadata, Attachment... in file order.

        Raises OSError when the file cannot be opened, :class:`NotMcapError` when it
        is not MCAP at all.
        """
        with open(self.path, "rb") as f:
            self.size_bytes = size = self.path.stat().st_size
            if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
                raise NotMcapError(f"{self.path}: not an MCAP file")
            if size == len(MAGIC):
                self.damage.append(Damage(size, 0, "nothing after the magic", None))
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                yield from self._walk(mm, size)

    def _walk(self, mm: mmap.mmap, size: int) -> Iterator[McapRecord]:
        pos = len(MAGIC)
        checked_end = pos  # end of the last CRC-checked chunk (or of the magic)
        while pos < size:
            try:
                end, records = _read_at(mm, pos, size)
            except _Bad as exc:
                # From the last checked chunk: an unchecked record's bad length may have
                # carried the walk past a good chunk (never the failed record itself).
                resume = _next_chunk(mm, checked_end if checked_end < pos else pos + 1, size)
                if resume is None:
                    self.damage.append(Damage(pos, size - pos, str(exc), None))
                    return
                self.damage.append(Damage(pos, max(resume - pos, 0), str(exc), resume))
                pos = resume  # a checked chunk: the next round reads it
                continue
            if mm[pos] == Opcode.CHUNK:
                checked_end = end
            for record in records:
                yield record
                if isinstance(record, Footer):
                    self.footer_seen = True
                    return
            pos = end
        # Every record read, but no footer: cut at a record boundary.
        self.damage.append(Damage(size, 0, "the file ends without its footer", None))


def _read_at(mm: mmap.mmap, pos: int, size: int) -> tuple[int, list[McapRecord]]:
    """(end offset, records) of the record at ``pos``; raises _Bad when unreadable."""
    if pos + _FRAME.size > size:
        raise _Bad("a record cut short")
    opcode, length = _FRAME.unpack_from(mm, pos)
    start, end = pos + _FRAME.size, pos + _FRAME.size + length
    if length > MAX_RECORD_BYTES:
        raise _Bad(f"a record length of {length} bytes")
    if end > size:
        raise _Bad("a record cut short")
    body = mm[start:end]
    if opcode == Opcode.CHUNK:
        return end, _chunk_records(body)
    if opcode == Opcode.MESSAGE:
        return end, [_parse(_message_reader(length), body, opcode)]
    reader = _READERS.get(opcode)
    if reader is None:
        raise _Bad(f"unknown opcode 0x{opcode:02x}")
    return end, [_parse(reader, body, opcode)]


def _parse(read: Callable[[ReadDataStream], McapRecord], body: bytes, opcode: int) -> McapRecord:
    stream = ReadDataStream(io.BytesIO(body))
    try:
        record = read(stream)
    except Exception as exc:  # struct.error, EndOfFile, UnicodeDecodeError...
        raise _Bad(f"a malformed record (opcode 0x{opcode:02x}): {type(exc).__name__}") from None
    if stream.count > len(body):
        raise _Bad(f"a record longer than its length (opcode 0x{opcode:02x})")
    return record


def _message_reader(length: int) -> Callable[[ReadDataStream], McapRecord]:
    """A Message's data fills the rest of its record: its reader needs the length."""
    return lambda stream: Message.read(stream, length)


def _chunk_records(body: bytes) -> list[McapRecord]:
    """The records of a chunk, only if it decompresses and its CRC matches."""
    chunk = _parse(Chunk.read, body, Opcode.CHUNK)
    assert isinstance(chunk, Chunk)
    if chunk.uncompressed_size > MAX_CHUNK_BYTES:
        raise _Bad(f"a chunk claiming {chunk.uncompressed_size} bytes")
    if chunk.compression not in _COMPRESSIONS:
        raise _Bad(f"a chunk compressed with unknown {chunk.compression!r}")
    try:
        if chunk.compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(chunk.data)
        else:
            data = chunk.data
    except Exception as exc:  # zstd.ZstdError on damaged data
        raise _Bad(f"a chunk that does not decompress ({type(exc).__name__})") from None
    if len(data) != chunk.uncompressed_size:
        raise _Bad("a chunk of the wrong size")
    if chunk.uncompressed_crc == 0:
        raise _Bad("a chunk without a CRC")  # cannot be checked: not trusted
    if zlib.crc32(data) != chunk.uncompressed_crc:
        raise _Bad("a chunk whose CRC does not match")
    records: list[McapRecord] = []
    pos = 0
    while pos < len(data):
        if pos + _FRAME.size > len(data):
            raise _Bad("a chunk whose records do not add up")
        opcode, length = _FRAME.unpack_from(data, pos)
        body_start, body_end = pos + _FRAME.size, pos + _FRAME.size + length
        if body_end > len(data):
            raise _Bad("a chunk whose records do not add up")
        inner = data[body_start:body_end]
        if opcode == Opcode.MESSAGE:
            records.append(_parse(_message_reader(length), inner, opcode))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            records.append(_parse(_READERS[opcode], inner, opcode))
        pos = body_end
    return records


def _next_chunk(mm: mmap.mmap, start: int, size: int) -> int | None:
    """Offset of the next chunk at or after ``start`` that passes every check."""
    pos = start
    while True:
        pos = mm.find(b"\x06", pos, size)
        if pos < 0:
            return None
        if _plausible_chunk(mm, pos, size):
            try:
                _read_at(mm, pos, size)
                return pos
            except _Bad:
                pass
        pos += 1


def _plausible_chunk(mm: mmap.mmap, pos: int, size: int) -> bool:
    """Cheap framing checks before the decompression and the CRC."""
    if pos + _FRAME.size + _CHUNK_FIXED.size > size:
        return False
    _, length = _FRAME.unpack_from(mm, pos)
    if not _CHUNK_FIXED.size + 8 <= length <= min(MAX_RECORD_BYTES, size - pos - _FRAME.size):
        return False
    t0, t1, _, crc, comp_len = _CHUNK_FIXED.unpack_from(mm, pos + _FRAME.size)
    return t0 <= t1 and crc != 0 and comp_len <= 4
