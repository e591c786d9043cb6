"""Device spec strings: ``scheme://path?key=value&key=value``.

One string names a device and its options, on the command line and in config::

    mock://?latency_ms=20&noise=0.01&watchdog_ms=500
    roboclaw:///dev/ttyACM0?baud=38400&address=128
    v4l2:///dev/video0?width=1280&height=720&fps=30
    file://clips/walk.mp4?realtime=1
    folder://frames?fps=30
    rtsp://cam.local:554/stream

Everything after ``://`` up to the first ``?`` is the path (``/dev/ttyACM0``,
``clips/walk.mp4``, ``cam.local:554/stream``); the path and the values are
percent-decoded (``my%20clip.mp4``). The scheme is case-insensitive. Options are
strings until a typed getter reads them; each getter checks the type and the range and
raises a :class:`SpecError` naming the spec, the option, the value and what is allowed.
A driver calls :meth:`Spec.check_known` with the options it understands, so a typo
(``latncy_ms``) is an error rather than silently ignored.

A source whose own URL carries a query (some RTSP servers) reads :attr:`Spec.raw`.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import overload
from urllib.parse import unquote

from .errors import SpecError

_SCHEME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*$")
_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
# An integer option with no range of its own (a seed, a frame number, a history length)
# still stays within 32 bits: beyond that no device option means anything, and Python
# ints that large overflow C sizes (deque maxlen, array lengths) far from the spec.
INT_OPTION_MIN = -(2**31)
INT_OPTION_MAX = 2**31 - 1
_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"0", "false", "no", "off"})


def _fmt(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"  # 2147483647, not 2.14748e+09


def _range_text(lo: float | None, hi: float | None) -> str:
    if lo is not None and hi is not None:
        return f"in [{_fmt(lo)}, {_fmt(hi)}]"
    if lo is not None:
        return f">= {_fmt(lo)}"
    if hi is not None:
        return f"<= {_fmt(hi)}"
    return "any value"


@dataclass(frozen=True)
class Spec:
    """A parsed device spec. Build with :func:`parse_spec` (or :meth:`Spec.parse`)."""

    scheme: str  # lower case, e.g. "mock", "roboclaw"
    path: str  # percent-decoded, may be empty
    options: Mapping[str, str] = field(default_factory=dict, hash=False)
    raw: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        # Read-only view, so a Spec stays immutable even though dicts are not.
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))
        if not self.raw:
            object.__setattr__(self, "raw", self.unparse())

    @classmethod
    def parse(cls, text: str) -> Spec:
        return parse_spec(text)

    def unparse(self) -> str:
        query = "&".join(f"{k}={v}" for k, v in self.options.items())
        return f"{self.scheme}://{self.path}" + (f"?{query}" if query else "")

    def __str__(self) -> str:
        return self.raw

    # ------------------------------------------------------------------ errors

    def error(self, name: str, value: str, allowed: str) -> SpecError:
        """A SpecError naming this spec, the option, its value and what is allowed."""
        return SpecError(f"{self.raw}: option {name}={value!r} is not valid; expected {allowed}")

    def check_known(self, names: Iterable[str]) -> None:
        """Raise SpecError if an option is not one of ``names`` (with a suggestion)."""
        known = sorted(set(names))
        unknown = [k for k in self.options if k not in known]
        if not unknown:
            return
        parts = []
        for key in unknown:
            close = difflib.get_close_matches(key, known, n=1)
            parts.append(f"{key!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        allowed = ", ".join(known) if known else "none"
        raise SpecError(
            f"{self.raw}: unknown option{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(parts)} for {self.scheme}://; known options: {allowed}"
        )

    # ----------------------------------------------------------------- getters

    def has(self, name: str) -> bool:
        return name in self.options

    @overload
    def get_str(self, name: str, default: str, *, choices: Iterable[str] | None = None) -> str: ...
    @overload
    def get_str(
        self, name: str, default: None = None, *, choices: Iterable[str] | None = None
    ) -> str | None: ...
    def get_str(
        self, name: str, default: str | None = None, *, choices: Iterable[str] | None = None
    ) -> str | None:
        if name not in self.options:
            return default
        value = self.options[name]
        if choices is not None:
            allowed = sorted(choices)
            if value not in allowed:
                raise self.error(name, value, "one of " + ", ".join(allowed))
        return value

    @overload
    def get_float(
        self, name: str, default: float, *, min: float | None = None, max: float | None = None
    ) -> float: ...
    @overload
    def get_float(
        self, name: str, default: None, *, min: float | None = None, max: float | None = None
    ) -> float | None: ...
    def get_float(
        self,
        name: str,
        default: float | None,
        *,
        min: float | None = None,
        max: float | None = None,
    ) -> float | None:
        """The option as a finite float in [min, max] (inclusive), or ``default`` if absent."""
        if name not in self.options:
            return default
        text = self.options[name]
        allowed = f"a number {_range_text(min, max)}"
        try:
            value = float(text)
        except ValueError:
            raise self.error(name, text, allowed) from None
        if not math.isfinite(value):
            raise self.error(name, text, f"a finite number {_range_text(min, max)}")
        if (min is not None and value < min) or (max is not None and value > max):
            raise self.error(name, text, allowed)
        return value

    @overload
    def get_int(
        self, name: str, default: int, *, min: int | None = None, max: int | None = None
    ) -> int: ...
    @overload
    def get_int(
        self, name: str, default: None, *, min: int | None = None, max: int | None = None
    ) -> int | None: ...
    def get_int(
        self,
        name: str,
        default: int | None,
        *,
        min: int | None = None,
        max: int | None = None,
    ) -> int | None:
        """The option as an int (decimal, or 0x.. hex) in [min, max], or ``default``.

        An absent bound is :data:`INT_OPTION_MIN` / :data:`INT_OPTION_MAX`."""
        if name not in self.options:
            return default
        min = INT_OPTION_MIN if min is None else min
        max = INT_OPTION_MAX if max is None else max
        text = self.options[name]
        allowed = f"an integer {_range_text(min, max)}"
        try:
            value = int(text, 10)
        except ValueError:
            try:
                value = int(text, 0)  # 0x80, 0o17, 0b101
            except ValueError:
                raise self.error(name, text, allowed) from None
        if (min is not None and value < min) or (max is not None and value > max):
            raise self.error(name, text, allowed)
        return value

    @overload
    def get_bool(self, name: str, default: bool) -> bool: ...
    @overload
    def get_bool(self, name: str, default: None) -> bool | None: ...
    def get_bool(self, name: str, default: bool | None) -> bool | None:
        """1/true/yes/on or 0/false/no/off (any case), or ``default`` if absent."""
        if name not in self.options:
            return default
        text = self.options[name]
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise self.error(name, text, "a boolean: 1/true/yes/on or 0/false/no/off")

    @overload
    def get_duration_s(
        self, stem: str, default: float, *, min_s: float | None = None, max_s: float | None = None
    ) -> float: ...
    @overload
    def get_duration_s(
        self, stem: str, default: None, *, min_s: float | None = None, max_s: float | None = None
    ) -> float | None: ...
    def get_duration_s(
        self,
        stem: str,
        default: float | None,
        *,
        min_s: float | None = None,
        max_s: float | None = None,
    ) -> float | None:
        """A duration given as ``{stem}_s`` or ``{stem}_ms`` (not both), in seconds."""
        name_s, name_ms = f"{stem}_s", f"{stem}_ms"
        if name_s in self.options and name_ms in self.options:
            raise SpecError(f"{self.raw}: give {name_s} or {name_ms}, not both")
        if name_ms in self.options:
            ms = self.get_float(
                name_ms,
                None,
                min=None if min_s is None else min_s * 1e3,
                max=None if max_s is None else max_s * 1e3,
            )
            assert ms is not None  # present, checked above
            return ms * 1e-3
        return self.get_float(name_s, default, min=min_s, max=max_s)


def is_valid_scheme(scheme: str) -> bool:
    """A letter followed by letters, digits, '+', '.' or '-' (RFC 3986)."""
    return bool(_SCHEME_RE.match(scheme))


def duration_option_names(*stems: str) -> list[str]:
    """The option names :meth:`Spec.get_duration_s` accepts for ``stems``."""
    return [f"{s}{suffix}" for s in stems for suffix in ("_s", "_ms")]


def parse_spec(text: str) -> Spec:
    """Parse ``scheme://path?k=v&...``; raise SpecError naming what is wrong."""
    if not isinstance(text, str) or not text.strip():
        raise SpecError(f"empty device spec {text!r}; expected scheme://path?key=value")
    raw = text.strip()
    scheme, sep, rest = raw.partition("://")
    if not sep:
        raise SpecError(
            f"device spec {raw!r} has no scheme; expected scheme://path?key=value "
            f"(for example mock:// or v4l2:///dev/video0)"
        )
    if not _SCHEME_RE.match(scheme):
        raise SpecError(
            f"device spec {raw!r}: scheme {scheme!r} is not valid; expected a letter "
            f"followed by letters, digits, '+', '.' or '-'"
        )
    path_text, qsep, query = rest.partition("?")
    options: dict[str, str] = {}
    if qsep:
        if not query:
            raise SpecError(f"device spec {raw!r}: '?' with no options after it")
        for item in query.split("&"):
            key, eq, value = item.partition("=")
            if not item:
                raise SpecError(f"device spec {raw!r}: empty option between '&'s")
            if not eq:
                raise SpecError(f"device spec {raw!r}: option {key!r} has no value; write {key}=1")
            key = unquote(key)
            if not _KEY_RE.match(key):
                raise SpecError(
                    f"device spec {raw!r}: option name {key!r} is not valid; expected "
                    f"letters, digits and '_'"
                )
            if key in options:
                raise SpecError(f"device spec {raw!r}: option {key!r} is given twice")
            options[key] = unquote(value)
    return Spec(scheme=scheme.lower(), path=unquote(path_text), options=options, raw=raw)
