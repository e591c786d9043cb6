"""Prompters: recording, console, log, and espeak-ng (real subprocess or fallback)."""

from __future__ import annotations

import io
import logging
import shutil
import stat
import time
from pathlib import Path

import pytest

from escort_robot.hardware import (
    ConsolePrompter,
    EspeakPrompter,
    LogPrompter,
    RecordingPrompter,
    open_prompter,
)


def test_recording_prompter_records_stamp_and_text() -> None:
    p = RecordingPrompter()
    p.say("Please follow me.", 3.5)
    p.say("I can't see you.", 9.0)
    assert p.records == [(3.5, "Please follow me."), (9.0, "I can't see you.")]
    assert p.texts == ["Please follow me.", "I can't see you."]


def test_console_and_log_prompters(caplog: pytest.LogCaptureFixture) -> None:
    out = io.StringIO()
    ConsolePrompter(out).say("Please follow me.", 12.345)
    assert out.getvalue() == "[   12.345 s] SAY: Please follow me.\n"
    with caplog.at_level(logging.INFO, logger="escort_robot.hardware.prompters.prompter"):
        LogPrompter().say("Hello", 1.0)
    assert "Hello" in caplog.text


def test_espeak_falls_back_to_the_log_when_missing(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(shutil, "which", lambda name: None)
    spawned: list[object] = []
    monkeypatch.setattr("subprocess.Popen", lambda *a, **k: spawned.append(a))
    with caplog.at_level(logging.INFO, logger="escort_robot.hardware.prompters.prompter"):
        p = EspeakPrompter()
        p.say("Please follow me.", 2.0)
        p.close()
    assert not p.available and not p.speaking
    assert spawned == []
    assert "espeak-ng is not installed" in caplog.text
    assert "Please follow me." in caplog.text
    assert isinstance(open_prompter("auto"), LogPrompter)  # auto: silent fallback


def fake_espeak(tmp_path: Path) -> tuple[Path, Path]:
    """An 'espeak-ng' that writes its arguments to a file, then talks for 5 s."""
    out = tmp_path / "spoken.txt"
    script = tmp_path / "espeak-ng"
    script.write_text(f'#!/bin/sh\necho "$@" > "{out}"\nexec sleep 5\n')
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script, out


def wait_for(path: Path) -> str:
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if path.exists() and path.read_text():
            return path.read_text()
        time.sleep(0.01)
    raise AssertionError(f"{path} never written")


def test_espeak_speaks_in_the_background_and_cuts_off_old_prompts(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    script, out = fake_espeak(tmp_path)
    monkeypatch.setattr(shutil, "which", lambda name: str(script) if name == "espeak-ng" else None)
    with EspeakPrompter(voice="en", speed_wpm=140) as p:
        assert p.available
        p.say("Please follow me.", 1.0)
        assert p.speaking  # say() returned while the 5 s utterance goes on
        assert wait_for(out).split() == ["-v", "en", "-s", "140", "--", "Please", "follow", "me."]
        first = p._proc
        out.unlink()
        p.say("I am stopping the escort.", 2.0)
        assert first is not None and first.wait(timeout=5.0) != 0  # cut off
        assert "I am stopping the escort." in wait_for(out)
    assert not p.speaking
    assert p.failures == 0  # prompts cut off by a newer one, or by close(), did not fail


def test_open_prompter_rejects_unknown_kinds() -> None:
    assert isinstance(open_prompter("record"), RecordingPrompter)
    with pytest.raises(ValueError, match="expected one of log, console, espeak, auto, record"):
        open_prompter("speaker")


def finish(p: EspeakPrompter) -> None:
    """Let the utterance end by itself (close() would cut it off), then close."""
    deadline = time.monotonic() + 5.0
    while p.speaking and time.monotonic() < deadline:
        time.sleep(0.01)
    p.close()  # joins the watcher


def scripted_espeak(tmp_path: Path, body: str) -> Path:
    script = tmp_path / "espeak-ng"
    script.write_text("#!/bin/sh\n" + body + "\n")
    script.chmod(script.stat().st_mode | stat.S_IEXEC)
    return script


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        # What espeak-ng says where the unit closed the sound devices.
        (
            'echo "ALSA lib pcm.c: Unknown PCM default" >&2\n'
            'echo "espeak-ng: audio output failed" >&2\nexit 1',
            "exited 1: ALSA lib pcm.c: Unknown PCM default",
        ),
        ("exit 3", "exited 3: no message"),
        ('echo "voice not found: xx" >&2', "wrote to stderr: voice not found: xx"),
    ],
)
def test_a_prompt_espeak_failed_to_say_is_an_error_counted(
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    body: str,
    expected: str,
) -> None:
    script = scripted_espeak(tmp_path, body)
    monkeypatch.setattr(shutil, "which", lambda name: str(script) if name == "espeak-ng" else None)
    with caplog.at_level(logging.INFO, logger="escort_robot.hardware.prompters.prompter"):
        p = EspeakPrompter()
        p.say("Please follow me.", 1.0)
        finish(p)
    assert p.failures == 1
    assert p.last_failure is not None and expected in p.last_failure
    (error,) = [r for r in caplog.records if r.levelname == "ERROR"]
    assert expected in error.getMessage() and "Please follow me." in error.getMessage()


def test_a_prompt_said_without_complaint_is_no_failure(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    script = scripted_espeak(tmp_path, "exit 0")
    monkeypatch.setattr(shutil, "which", lambda name: str(script) if name == "espeak-ng" else None)
    p = EspeakPrompter()
    p.say("Please follow me.", 1.0)
    finish(p)
    assert p.failures == 0 and p.last_failure is None
    assert not [r for r in caplog.records if r.levelname == "ERROR"]


def test_prompters_that_cannot_fail_count_no_failures() -> None:
    assert LogPrompter().failures == RecordingPrompter().failures == 0
