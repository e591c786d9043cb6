"""Saying things to the escortee: console, log, espeak-ng, or a recorder for tests.

``say`` never blocks the control loop: the espeak-ng prompter starts a subprocess and
returns; a newer prompt cuts off one still being spoken (a termination announcement
must not wait behind "Please follow me."). Choose one with :func:`open_prompter`:
``log``, ``console``, ``espeak`` (falls back to log, with a warning, where espeak-ng is
not installed), ``auto`` (espeak where installed, else log, silently) or ``record``.

A prompt nobody heard is a fault the operator must learn of: espeak-ng that exits
non-zero or writes to stderr (no sound device, a bad voice) is logged at ERROR with
what it said, and counted in :attr:`Prompter.failures` (the run's counters show it as
``prompt_failures``). A prompt cut off by a newer one is not a failure.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
import threading
from abc import ABC, abstractmethod
from types import TracebackType
from typing import Self, TextIO

log = logging.getLogger(__name__)

PROMPTER_KINDS = ("log", "console", "espeak", "auto", "record")


class Prompter(ABC):
    #: prompts that were not said (espeak-ng failed); 0 for prompters that cannot fail
    failures: int = 0

    @abstractmethod
    def say(self, text: str, stamp_s: float) -> None:
        """Announce ``text`` (``stamp_s``: controller-clock time, for logs). Never blocks."""

    def close(self) -> None:
        """Stop anything still being said (default: nothing is ever in progress)."""
        return None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class LogPrompter(Prompter):
    """Logs each prompt at INFO on ``escort_robot.hardware.prompters.prompter``."""

    def say(self, text: str, stamp_s: float) -> None:
        log.info("prompt at %.3f s: %s", stamp_s, text)


class ConsolePrompter(Prompter):
    """Prints ``[  12.345 s] SAY: text`` to a stream (stdout by default)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self._stream = stream

    def say(self, text: str, stamp_s: float) -> None:
        stream = self._stream or sys.stdout
        print(f"[{stamp_s:9.3f} s] SAY: {text}", file=stream, flush=True)


class RecordingPrompter(Prompter):
    """Keeps every prompt as ``(stamp_s, text)`` so tests can assert what was said when."""

    def __init__(self) -> None:
        self.records: list[tuple[float, str]] = []

    def say(self, text: str, stamp_s: float) -> None:
        self.records.append((stamp_s, text))

    @property
    def texts(self) -> list[str]:
        return [t for _, t in self.records]


class EspeakPrompter(Prompter):
    """Speaks through ``espeak-ng`` in a background process; logs where it is missing."""

    EXECUTABLE = "espeak-ng"

    def __init__(
        self, voice: str = "en", speed_wpm: int = 150, *, warn_if_missing: bool = True
    ) -> None:
        if not 80 <= speed_wpm <= 450:
            raise ValueError(f"EspeakPrompter: speed_wpm={speed_wpm}: expected 80..450")
        self.voice = voice
        self.speed_wpm = speed_wpm
        self._fallback = LogPrompter()
        self._proc: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()
        self._cut: set[int] = set()  # pids this prompter terminated: not failures
        self._watchers: list[threading.Thread] = []
        self.failures = 0
        self.last_failure: str | None = None
        self.executable: str | None = shutil.which(self.EXECUTABLE)
        if self.executable is None and warn_if_missing:
            log.warning("%s is not installed: prompts go to the log only", self.EXECUTABLE)

    @property
    def available(self) -> bool:
        """True when prompts are spoken, False when they fall back to the log."""
        return self.executable is not None

    @property
    def speaking(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def say(self, text: str, stamp_s: float) -> None:
        self._fallback.say(text, stamp_s)  # the log always has the prompt
        if self.executable is None:
            return
        self._cut_off(wait=False)
        cmd = [self.executable, "-v", self.voice, "-s", str(self.speed_wpm), "--", text]
        try:
            proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            )
        except OSError as exc:
            self._failed(text, f"cannot run {self.executable}: {exc}")
            log.warning("cannot run %s (%s): prompts go to the log only", self.executable, exc)
            self.executable = None
            return
        self._proc = proc
        # A watcher per prompt reads stderr and the exit status as soon as it ends, so
        # say() never blocks and a failure is reported when it happens, not at the next
        # prompt. Prompts are seconds apart: a thread each is cheap.
        watcher = threading.Thread(
            target=self._watch, args=(proc, text), name="espeak-watch", daemon=True
        )
        self._watchers = [w for w in self._watchers if w.is_alive()] + [watcher]
        watcher.start()

    def _watch(self, proc: subprocess.Popen[bytes], text: str) -> None:
        _, err = proc.communicate()
        said = err.decode("utf-8", "replace").strip()
        with self._lock:
            cut = proc.pid in self._cut
            self._cut.discard(proc.pid)
        if cut:
            return
        if proc.returncode != 0:
            self._failed(
                text, f"{self.EXECUTABLE} exited {proc.returncode}: {said or 'no message'}"
            )
        elif said:
            self._failed(text, f"{self.EXECUTABLE} wrote to stderr: {said}")

    def _failed(self, text: str, why: str) -> None:
        with self._lock:
            self.failures += 1
            self.last_failure = why
        log.error("prompt not said (%s): %r", why[:500], text)

    def close(self) -> None:
        self._cut_off(wait=True)
        for watcher in self._watchers:
            watcher.join(timeout=1.0)
        self._watchers = []

    def _cut_off(self, *, wait: bool) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            with self._lock:
                self._cut.add(proc.pid)
            proc.terminate()
        if not wait:
            return  # say() must not block; the watcher reaps the child
        try:
            proc.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def open_prompter(kind: str = "auto") -> Prompter:
    """A prompter by name: one of :data:`PROMPTER_KINDS`."""
    if kind == "log":
        return LogPrompter()
    if kind == "console":
        return ConsolePrompter()
    if kind == "record":
        return RecordingPrompter()
    if kind in ("espeak", "auto"):
        espeak = EspeakPrompter(warn_if_missing=kind == "espeak")
        return espeak if espeak.available or kind == "espeak" else LogPrompter()
    raise ValueError(f"unknown prompter {kind!r}; expected one of {', '.join(PROMPTER_KINDS)}")
