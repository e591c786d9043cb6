"""Damage in the middle of a recording costs the damaged chunk, not everything after it.

An outside probe overwrote 200 bytes at 46 % of a recording: the reader then stopped
there (599 -> 249 ticks). Here it resynchronises at the next CRC-checked chunk and
says what it skipped. And ``recording recover`` turns a cut or damaged file into one
that mcap's standard readers open.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader, make_reader

from escort_robot import cli
from escort_robot.config import RecordingConfig
from escort_robot.recording import Recorder, read_recording, to_json
from escort_robot.recording.schema import CHANNELS
from escort_robot.runtime.control_stack import TickRecord

from .test_recording_sigkill import _ticks

N_TICKS = 600


@pytest.fixture
def main() -> Any:
    return cli.main


def _write(path: Path, ticks: list[TickRecord]) -> Path:
    """600 ticks at 100 Hz, a chunk every 0.1 s: ~60 chunks."""
    clock = [0.0]
    rec = Recorder(
        path,
        RecordingConfig(flush_interval_s=0.1),
        background=False,
        now_s=lambda: clock[0],
        fsync=False,
    )
    rec.record_event("start", "damage test", 0.0)
    for t in ticks:
        rec.record_tick(t)
        clock[0] += 0.01
    rec.close()
    return path


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[TickRecord]]:
    ticks = _ticks(N_TICKS)
    return _write(tmp_path_factory.mktemp("damage") / "whole.mcap", ticks), ticks


def _summary_start(data: bytes) -> int:
    """Where the summary section begins (the footer's first field; footer + magic = 37 B)."""
    return int.from_bytes(data[-37 + 9 : -37 + 17], "little")


def _damaged(whole: Path, out: Path, at: float, n: int, kind: str, seed: int = 1) -> Path:
    """``n`` bytes overwritten at ``at`` of the data section (the chunks)."""
    data = bytearray(whole.read_bytes())
    start = int(_summary_start(data) * at)
    rng = random.Random(seed)
    fill = {
        "random": bytes(rng.randrange(256) for _ in range(n)),
        "zeros": bytes(n),
        "ones": b"\xff" * n,
    }[kind]
    data[start : start + n] = fill
    out.write_bytes(bytes(data))
    return out


CASES = [
    (at, n, kind)
    for at in (0.12, 0.46, 0.81)
    for n, kind in ((200, "random"), (200, "zeros"), (200, "ones"), (3, "random"))
]


@pytest.mark.parametrize(("at", "n", "kind"), CASES)
def test_damage_in_the_middle_loses_only_what_it_touched(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path, at: float, n: int, kind: str
) -> None:
    path, ticks = whole
    bad = _damaged(path, tmp_path / "bad.mcap", at, n, kind)
    back = read_recording(bad)
    assert back.truncated is None  # the end of the file, footer included, was reached
    read = [i.tick for i in back.tick_infos]
    # Everything after the damage is back: the last tick, and all but a chunk or two.
    assert read[-1] == N_TICKS - 1
    assert len(read) >= N_TICKS - 25, f"{N_TICKS - len(read)} ticks lost"
    assert back.ticks_missing == N_TICKS - len(read)
    by_index = {k: t for k, t in zip(read, back.ticks, strict=True)}
    assert all(to_json(by_index[k]) == to_json(ticks[k]) for k in read)  # nothing garbled
    if len(read) == N_TICKS:  # the bytes fell in a message index: nothing to lose
        assert len(back.damage) <= 1
        return
    (loss,) = back.damage
    assert loss.skipped_bytes >= n and loss.resumed_at is not None
    damage_at = int(_summary_start(path.read_bytes()) * at)
    # The loss starts inside the damaged bytes or before them (the record they broke);
    # bytes that fell first in a message index cost nothing, so it may start later.
    assert loss.offset < damage_at + n and damage_at < loss.resumed_at
    lines = back.loss_lines()
    assert any(f"{loss.skipped_bytes} unreadable bytes skipped" in line for line in lines)
    assert any(f"{back.ticks_missing} ticks missing" in line for line in lines)


def test_damage_in_the_summary_keeps_every_tick(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path
) -> None:
    # Past the last chunk only the summary (indexes, repeated schemas) is hit.
    path, _ = whole
    data = bytearray(path.read_bytes())
    at = _summary_start(data) + 100
    data[at : at + 200] = random.Random(4).randbytes(200)
    bad = tmp_path / "summary.mcap"
    bad.write_bytes(bytes(data))
    back = read_recording(bad)
    assert len(back.ticks) == N_TICKS and back.ticks_missing == 0
    # (Bytes inside a schema's text in the summary read as a schema: no loss to report.)


def test_two_damaged_places_are_two_losses(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path
) -> None:
    path, _ = whole
    once = _damaged(path, tmp_path / "once.mcap", 0.3, 200, "random", seed=2)
    twice = _damaged(once, tmp_path / "twice.mcap", 0.7, 200, "random", seed=3)
    back = read_recording(twice)
    assert len(back.damage) == 2 and back.tick_infos[-1].tick == N_TICKS - 1


def _chunk_offsets(data: bytes) -> list[int]:
    """Offsets of the chunks, walking the file's records by their lengths."""
    pos, out = 8, []
    while pos < len(data) - 8:
        opcode, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if opcode == 0x06:
            out.append(pos)
        if opcode == 0x0F:  # data end
            break
        pos += 9 + length
    return out


def test_a_damaged_length_field_does_not_jump_over_good_chunks(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path
) -> None:
    # The first message index after the fifth chunk (it has no CRC) claims a length
    # that lands inside a later chunk: the walk must come back to the very next chunk.
    path, _ = whole
    data = bytearray(path.read_bytes())
    chunks = _chunk_offsets(bytes(data))
    fifth = chunks[4]
    index_at = fifth + 9 + int.from_bytes(data[fifth + 1 : fifth + 9], "little")
    assert data[index_at] == 0x07
    data[index_at + 1 : index_at + 9] = (chunks[30] - index_at + 100).to_bytes(8, "little")
    bad = tmp_path / "length.mcap"
    bad.write_bytes(bytes(data))
    back = read_recording(bad)
    assert len(back.ticks) == N_TICKS  # no chunk was damaged, so none is lost


def test_the_chunk_declaring_the_channels_can_be_lost(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path, main: Any
) -> None:
    path, _ = whole
    data = bytearray(path.read_bytes())
    first = _chunk_offsets(bytes(data))[0]
    data[first + 60 : first + 260] = bytes(200)  # the schemas and channels are in it
    bad = tmp_path / "first.mcap"
    bad.write_bytes(bytes(data))
    back = read_recording(bad)
    assert back.unknown_channel_messages == 0
    assert len(back.ticks) >= N_TICKS - 25 and back.tick_infos[-1].tick == N_TICKS - 1
    assert main(["recording", "recover", str(bad)]) == 0
    indexed, streamed = _standard_ticks(tmp_path / "first.recovered.mcap")
    assert indexed == streamed == len(back.ticks)


def test_cli_report_and_replay_say_what_was_lost(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = whole
    data = bytearray(path.read_bytes())
    inside = min(_chunk_offsets(bytes(data)), key=lambda c: abs(c - 0.46 * len(data))) + 80
    data[inside : inside + 200] = random.Random(5).randbytes(200)  # inside a chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert cli.main(["report", str(bad), "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "note: damaged:" in out and "unreadable bytes skipped" in out
    assert "ticks missing" in out
    assert cli.main(["replay", str(bad), "--venue", "airport"]) in (0, 1)
    assert "note: damaged:" in capsys.readouterr().out


# ------------------------------------------------------------------ recover


def _standard_ticks(path: Path) -> tuple[int, int]:
    """Tick messages read by mcap's indexed reader, and by its stream reader in
    log-time order (the two readers the probe found failing on a cut file)."""
    topic = CHANNELS["tick"].topic
    with open(path, "rb") as f:
        indexed = sum(ch.topic == topic for _, ch, _ in make_reader(f).iter_messages())
    with open(path, "rb") as f:
        streamed = sum(
            ch.topic == topic for _, ch, _ in NonSeekingReader(f).iter_messages(log_time_order=True)
        )
    return indexed, streamed


@pytest.mark.parametrize("cut_at", [0.35, 0.5, 0.93])
def test_recover_makes_a_cut_file_open_in_mcaps_readers(
    whole: tuple[Path, list[TickRecord]], tmp_path: Path, cut_at: float, main: Any
) -> None:
    path, ticks = whole
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * cut_at)])
    with pytest.raises(Exception):  # noqa: B017 - whatever mcap raises: no footer
        _standard_ticks(cut)
    kept = read_recording(cut)
    assert main(["recording", "recover", str(cut)]) == 0
    fixed = tmp_path / "cut.recovered.mcap"
    assert _standard_ticks(fixed) == (len(kept.ticks), len(kept.ticks))
    back = read_recording(fixed)
    assert back.truncated is None and back.damage == []
    assert [to_json(t) for t in back.ticks] == [to_json(t) for t in ticks[: len(back.ticks)]]
    assert back.events and back.events[0].text == "damage test"
    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes  # indexed: seekable in viewers
    assert "escort_robot_recovery" in back.metadata
    assert json.loads(back.metadata["escort_robot_recovery"]["report"])["losses"]


def test_recover_skips_damage_and_refuses_to_overwrite(
    whole: tuple[Path, list[TickRecord]],
    tmp_path: Path,
    main: Any,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path, _ = whole
    bad = _damaged(path, tmp_path / "bad.mcap", 0.46, 200, "random")
    out = tmp_path / "fixed.mcap"
    assert main(["recording", "recover", str(bad), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"into {out}" in printed and "lost:" in printed and "unreadable bytes" in printed
    indexed, streamed = _standard_ticks(out)
    assert indexed == streamed == len(read_recording(bad).ticks) > N_TICKS - 25
    before = out.read_bytes()
    assert main(["recording", "recover", str(bad), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "no such file"), (b"", "not an MCAP file"), (b"hello world, no mcap", "not an MCAP")],
)
def test_recover_refuses_what_is_no_recording(
    tmp_path: Path,
    main: Any,
    capsys: pytest.CaptureFixture[str],
    content: bytes | None,
    message: str,
) -> None:
    src = tmp_path / "in.mcap"
    if content is not None:
        src.write_bytes(content)
    assert main(["recording", "recover", str(src)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
