"""Dataclasses <-> JSON, and JSON schemas for them, driven by the type hints.

Every message is UTF-8 JSON (MCAP message encoding ``json``) with a JSON schema
(schema encoding ``jsonschema``, draft 2020-12) that the messages validate against
under a standard validator. The converters are driven by the dataclasses' type hints,
so a new field in :mod:`escort_robot.types` is recorded, schema'd and read back
without edits here.

Encoding rules (the same in every channel, both directions):

- dataclass -> object with one key per field; ``None`` -> ``null``.
- enum -> its *name* (``"ESCORTING"``, ``"FOLLOWING"``, ``"START"``).
- tuple -> array; ``dict[str, str]`` -> object.
- float -> JSON number when finite. JSON has no inf/nan, so a non-finite float is
  ``null`` in its place, and the message's top-level ``non_finite`` object says which
  it was, by path: ``{"gap_m": "nan", "measurement_age_s": "inf", "action_probs.1":
  "nan"}`` (dots between keys, array indices as numbers). A ``null`` without an entry
  there is a None. ``non_finite`` is left out when every float is finite.
  Finite floats are written with ``repr`` precision and read back bit-identical.
- Recordings of format 1 wrote the strings ``"nan"``/``"inf"``/``"-inf"`` in place;
  the reader still accepts them.

The schemas: every float is ``{"type": ["number", "null"]}``; an ``X | None`` field
has ``[X's type, "null"]`` (an enum lists ``null`` among its values). Type unions of one
type and ``"null"`` are what Foxglove's and Lichtblick's current JSON-schema readers
reduce to the one type (plots show a gap at the nulls); no ``anyOf``/``$ref``, objects
always with ``properties``, arrays with one ``items`` schema.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import types
import typing
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel

NON_FINITE: dict[str, float] = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}
NON_FINITE_KEY = "non_finite"
NUMBER_NOTE = (
    f"a non-finite float is null, its kind in '{NON_FINITE_KEY}' under its path "
    "(a null without an entry there is None)"
)
NON_FINITE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {},
    "additionalProperties": {"type": "string", "enum": sorted(NON_FINITE)},
    "description": "path of each non-finite float -> nan, inf or -inf; absent when none",
}


class _NonFinite(str):
    """A non-finite float on its way out: :func:`to_json` turns it into null and an
    entry of ``non_finite`` (a subclass, so that a str field "nan" is never mistaken)."""

    __slots__ = ()


class SchemaError(TypeError):
    """A type the recording cannot encode (a programming error, found at import)."""


# ------------------------------------------------------------------- converters

_Encoder = Callable[[Any], Any]


def encode_float(x: float) -> float | str:
    x = float(x)
    if math.isfinite(x):
        return x
    return _NonFinite("nan" if math.isnan(x) else ("inf" if x > 0 else "-inf"))


def decode_float(v: Any) -> float:
    if isinstance(v, str):
        try:
            return NON_FINITE[v]
        except KeyError:
            raise ValueError(
                f"expected a number or one of {sorted(NON_FINITE)}, got {v!r}"
            ) from None
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ValueError(f"expected a number, got {v!r}")
    return float(v)


def _optional_arg(hint: Any) -> Any | None:
    """X for ``X | None``; None for a hint that is not a union."""
    if typing.get_origin(hint) not in (types.UnionType, typing.Union):
        return None
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if len(args) != 1 or len(typing.get_args(hint)) != 2:
        raise SchemaError(f"only 'X | None' unions can be recorded, not {hint}")
    return args[0]


def _tuple_args(hint: Any) -> tuple[Any, ...] | None:
    return typing.get_args(hint) if typing.get_origin(hint) is tuple else None


_ENCODERS: dict[Any, _Encoder] = {}
_DECODERS: dict[Any, _Encoder] = {}


def _hints(cls: type) -> list[tuple[str, Any]]:
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name]) for f in dataclasses.fields(cls)]


def _build_encoder(hint: Any) -> _Encoder:
    inner = _optional_arg(hint)
    if inner is not None:
        enc = encoder_for(inner)
        return lambda v: None if v is None else enc(v)
    targs = _tuple_args(hint)
    if targs is not None:
        if len(targs) == 2 and targs[1] is Ellipsis:
            item = encoder_for(targs[0])
            return lambda v: [item(x) for x in v]
        encs = [encoder_for(a) for a in targs]
        return lambda v: [e(x) for e, x in zip(encs, v, strict=True)]
    if typing.get_origin(hint) is dict:
        return lambda v: {str(k): str(x) for k, x in v.items()}
    if hint is float:
        return encode_float
    if hint is bool:
        return bool
    if hint is int:
        return int
    if hint is str:
        return str
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return lambda v: v.name
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        fields = [(name, encoder_for(h)) for name, h in _hints(hint)]
        return lambda v: {name: enc(getattr(v, name)) for name, enc in fields}
    raise SchemaError(f"cannot record values of type {hint}")


def _build_decoder(hint: Any) -> _Encoder:
    inner = _optional_arg(hint)
    if inner is not None:
        dec = decoder_for(inner)
        return lambda v: None if v is None else dec(v)
    targs = _tuple_args(hint)
    if targs is not None:
        if len(targs) == 2 and targs[1] is Ellipsis:
            item = decoder_for(targs[0])
            return lambda v: tuple(item(x) for x in v)
        decs = [decoder_for(a) for a in targs]
        return lambda v: tuple(d(x) for d, x in zip(decs, v, strict=True))
    if typing.get_origin(hint) is dict:
        return lambda v: {str(k): str(x) for k, x in v.items()}
    if hint is float:
        return decode_float
    if hint in (bool, int, str):
        return _exact(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        members = hint.__members__
        return lambda v: members[v]
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        cls = hint
        fields = [(name, decoder_for(h)) for name, h in _hints(cls)]
        # A key missing from an older recording takes the field's default, if any.
        return lambda v: cls(**{name: dec(v[name]) for name, dec in fields if name in v})
    raise SchemaError(f"cannot read values of type {hint}")


def _exact(kind: type) -> _Encoder:
    def check(v: Any) -> Any:
        if type(v) is not kind:
            raise ValueError(f"expected {kind.__name__}, got {v!r}")
        return v

    return check


def encoder_for(hint: Any) -> _Encoder:
    enc = _ENCODERS.get(hint)
    if enc is None:
        enc = _ENCODERS[hint] = _build_encoder(hint)
    return enc


def decoder_for(hint: Any) -> _Encoder:
    dec = _DECODERS.get(hint)
    if dec is None:
        dec = _DECODERS[hint] = _build_decoder(hint)
    return dec


def to_json(obj: Any) -> dict[str, Any]:
    """A dataclass instance as a JSON-ready dict (see the module doc for the rules)."""
    result: dict[str, Any] = encoder_for(type(obj))(obj)
    found: dict[str, str] = {}
    result = _pull_non_finite(result, "", found)
    if found:
        result[NON_FINITE_KEY] = found
    return result


def _pull_non_finite(value: Any, path: str, found: dict[str, str]) -> Any:
    """``value`` with every :class:`_NonFinite` replaced by None, noted in ``found``."""
    if isinstance(value, _NonFinite):
        found[path] = str(value)
        return None
    if isinstance(value, dict):
        return {
            k: _pull_non_finite(v, f"{path}.{k}" if path else k, found) for k, v in value.items()
        }
    if isinstance(value, list):
        return [
            _pull_non_finite(v, f"{path}.{i}" if path else str(i), found)
            for i, v in enumerate(value)
        ]
    return value


def _push_non_finite(data: dict[str, Any]) -> dict[str, Any]:
    """The inverse: the kinds listed in ``non_finite`` put back in place (as the
    strings :func:`decode_float` reads)."""
    marks = data.get(NON_FINITE_KEY)
    if marks is None:
        return data
    if not isinstance(marks, dict):
        raise ValueError(f"{NON_FINITE_KEY} must be an object, got {marks!r}")
    out = json.loads(json.dumps({k: v for k, v in data.items() if k != NON_FINITE_KEY}))
    for path, kind in marks.items():
        if kind not in NON_FINITE:
            raise ValueError(
                f"{NON_FINITE_KEY}[{path!r}] = {kind!r}: not one of {sorted(NON_FINITE)}"
            )
        *parents, last = str(path).split(".")
        node: Any = out
        try:
            for part in parents:
                node = node[int(part)] if isinstance(node, list) else node[part]
            key: Any = int(last) if isinstance(node, list) else last
            if node[key] is not None:
                raise ValueError(f"{NON_FINITE_KEY}[{path!r}]: the value there is not null")
            node[key] = kind
        except (KeyError, IndexError, TypeError) as exc:
            raise ValueError(f"{NON_FINITE_KEY}[{path!r}]: no such place ({exc})") from None
    return out


T = typing.TypeVar("T")


def from_json(cls: type[T], data: Any) -> T:
    """The inverse of :func:`to_json`; raises ValueError/KeyError on malformed data."""
    if isinstance(data, dict):
        data = _push_non_finite(data)
    result: T = decoder_for(cls)(data)
    return result


def dumps(obj: Any) -> bytes:
    # allow_nan=False: a non-finite float that slipped past the encoder is a bug here,
    # not a file Foxglove cannot parse.
    return json.dumps(to_json(obj), separators=(",", ":"), allow_nan=False).encode()


def loads(cls: type[T], data: bytes) -> T:
    return from_json(cls, json.loads(data))


# ---------------------------------------------------------------------- schemas


def _nullable(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` that also admits null: ``"type": [T, "null"]`` (and null among an
    enum's values)."""
    out = dict(schema)
    kind = out["type"]
    out["type"] = [*kind, "null"] if isinstance(kind, list) else [kind, "null"]
    if "enum" in out:
        out["enum"] = [*out["enum"], None]
    return out


def _schema_for(hint: Any, description: str = "") -> dict[str, Any]:
    inner = _optional_arg(hint)
    if inner is not None:
        note = "null when absent"
        schema = _schema_for(inner, f"{description}; {note}" if description else note)
        return schema if inner is float else _nullable(schema)  # float: nullable already
    out: dict[str, Any]
    targs = _tuple_args(hint)
    if targs is not None:
        if len(targs) == 2 and targs[1] is Ellipsis:
            out = {"type": "array", "items": _schema_for(targs[0])}
        else:
            if len(set(targs)) != 1:
                raise SchemaError(f"fixed tuples must hold one type, not {hint}")
            out = {
                "type": "array",
                "items": _schema_for(targs[0]),
                "minItems": len(targs),
                "maxItems": len(targs),
            }
    elif typing.get_origin(hint) is dict:
        out = {"type": "object", "properties": {}, "additionalProperties": {"type": "string"}}
    elif hint is float:
        out = {"type": ["number", "null"]}  # null: non-finite (see non_finite) or None
    elif hint is bool:
        out = {"type": "boolean"}
    elif hint is int:
        out = {"type": "integer"}
    elif hint is str:
        out = {"type": "string"}
    elif isinstance(hint, type) and issubclass(hint, enum.Enum):
        out = {"type": "string", "enum": list(hint.__members__)}
    elif dataclasses.is_dataclass(hint) and isinstance(hint, type):
        out = dataclass_schema(hint)
    else:
        raise SchemaError(f"no schema for type {hint}")
    if description:
        out["description"] = description
    return out


def dataclass_schema(cls: type) -> dict[str, Any]:
    props = {name: _schema_for(h) for name, h in _hints(cls)}
    required = [
        f.name
        for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    out: dict[str, Any] = {"type": "object", "title": cls.__name__, "properties": props}
    if required:
        out["required"] = required
    return out


def pydantic_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The model's own JSON schema (pydantic's, draft 2020-12, serialization mode) in
    the form the viewers read: ``$ref`` inlined, ``anyOf: [X, null]`` as ``"type": [X,
    "null"]``, ``const`` as a one-value ``enum``; its constraints (ranges, lengths,
    ``additionalProperties: false``) are kept, so the recorded config validates."""
    full = model.model_json_schema(mode="serialization")
    out = _inline(full, full.get("$defs", {}))
    out["title"] = model.__name__
    return out


def _inline(schema: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        merged = {**defs[name], **{k: v for k, v in schema.items() if k != "$ref"}}
        return _inline(merged, defs)
    if "anyOf" in schema:
        options = [_inline(o, defs) for o in schema["anyOf"]]
        rest = [o for o in options if o.get("type") != "null"]
        if len(rest) != 1 or len(rest) == len(options):
            raise SchemaError(f"only 'X | None' unions can be recorded, not {schema['anyOf']}")
        base = {k: v for k, v in schema.items() if k != "anyOf"}
        return _nullable({**rest[0], **base})
    out: dict[str, Any] = {}
    for key, value in schema.items():
        if key in ("$defs", "default", "title"):
            continue
        if key == "const":
            out["enum"] = [value]
        elif key == "properties":
            out[key] = {name: _inline(sub, defs) for name, sub in value.items()}
        elif key in ("items", "additionalProperties") and isinstance(value, dict):
            out[key] = _inline(value, defs)
        else:
            out[key] = value
    if out.get("type") == "object":
        out.setdefault("properties", {})
    return out
