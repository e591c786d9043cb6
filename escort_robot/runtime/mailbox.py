"""Newest-wins hand-off between threads: never a queue behind a slow consumer."""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class Latest(Generic[T]):
    """Holds only the newest item; counts the ones overwritten before anyone took them."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item: T | None = None
        self._fresh = False
        self.put_count = 0
        self.dropped = 0
        self._event = threading.Event()

    def put(self, item: T) -> None:
        with self._lock:
            if self._fresh:
                self.dropped += 1
            self._item = item
            self._fresh = True
            self.put_count += 1
            self._event.set()

    def take(self) -> T | None:
        """The newest unread item, or None when nothing new arrived."""
        if not self._fresh:
            # Nothing new (most control ticks): no lock. A put racing this read is taken
            # by the next take(), as if it had come just after this one.
            return None
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            self._event.clear()
            return self._item

    @property
    def fresh(self) -> bool:
        """An item is waiting that nobody has taken yet."""
        with self._lock:
            return self._fresh

    def peek(self) -> T | None:
        """The newest item, read or not."""
        with self._lock:
            return self._item

    def wait(self, timeout_s: float) -> bool:
        """Block until a new item arrives (real threads only)."""
        return self._event.wait(timeout_s)
