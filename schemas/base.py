"""Message base: typed dataclasses, validated when built and when decoded, msgpack on the wire.

Every message is a frozen-by-convention dataclass deriving from :class:`Message`, with a
``SCHEMA`` name and a ``VERSION``. On the wire it is a msgpack map holding the fields plus
``schema`` and ``v``. Validation happens in ``__post_init__`` (so a message that exists is
valid) and again on decode; every error names the field and says expected vs actual.

Supported field types: ``int``, ``float`` (finite only: an unknown value is ``None``, never
NaN), ``str``, ``bool``, ``bytes``, ``Literal[...]``, ``list[T]``, ``dict[str, T]``,
``T | None`` and nested :class:`Message` subclasses.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, ClassVar, Literal, get_args, get_origin, get_type_hints

import msgpack

from wayguide.errors import SchemaError

#: Keys the envelope adds to every encoded message.
SCHEMA_KEY = "schema"
VERSION_KEY = "v"

_HINTS_CACHE: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    hints = _HINTS_CACHE.get(cls)
    if hints is None:
        hints = {f.name: get_type_hints(cls)[f.name] for f in dataclasses.fields(cls)}
        _HINTS_CACHE[cls] = hints
    return hints


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _check(path: str, tp: Any, value: Any, decoding: bool) -> Any:
    """Check ``value`` against ``tp``; return the value (converted where lossless)."""
    origin = get_origin(tp)
    if origin is typing.Union or origin is types.UnionType:
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _check(path, inner[0], value, decoding)
        raise SchemaError(f"{path}: unsupported union {tp}")
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise SchemaError(f"{path}: expected one of {list(allowed)}, got {value!r}")
        return value
    if origin is list:
        if not isinstance(value, (list, tuple)):
            raise SchemaError(f"{path}: expected list, got {type(value).__name__}")
        (item_tp,) = get_args(tp)
        return [_check(f"{path}[{i}]", item_tp, v, decoding) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise SchemaError(f"{path}: expected dict, got {type(value).__name__}")
        _, val_tp = get_args(tp)
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise SchemaError(f"{path}: expected str keys, got {type(k).__name__}")
            out[k] = _check(f"{path}.{k}", val_tp, v, decoding)
        return out
    if tp is Any:
        return value
    if isinstance(tp, type) and issubclass(tp, Message):
        if isinstance(value, tp):
            return value
        if decoding and isinstance(value, dict):
            return tp.from_dict(value, path=path)
        raise SchemaError(f"{path}: expected {tp.__name__}, got {type(value).__name__}")
    if tp is bool:
        if not isinstance(value, bool):
            raise SchemaError(f"{path}: expected bool, got {type(value).__name__} {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if hasattr(value, "dtype") and getattr(value.dtype, "kind", "") in "iu":
                return int(value)
            raise SchemaError(f"{path}: expected int, got {type(value).__name__} {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool):
            raise SchemaError(f"{path}: expected float, got bool")
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise SchemaError(f"{path}: expected float, got {type(value).__name__} {value!r}") from None
        if not isinstance(value, (int, float)) and not hasattr(value, "dtype"):
            raise SchemaError(f"{path}: expected float, got {type(value).__name__}")
        if not math.isfinite(as_float):
            raise SchemaError(f"{path}: expected a finite float, got {as_float} (use None for unknown)")
        return as_float
    if tp is str:
        if not isinstance(value, str):
            raise SchemaError(f"{path}: expected str, got {type(value).__name__} {value!r}")
        return value
    if tp is bytes:
        if isinstance(value, (bytearray, memoryview)):
            return bytes(value)
        if not isinstance(value, bytes):
            raise SchemaError(f"{path}: expected bytes, got {type(value).__name__}")
        return value
    raise SchemaError(f"{path}: unsupported field type {_type_name(tp)}")


@dataclasses.dataclass
class Message:
    """Base of every wire message."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    def __post_init__(self) -> None:
        self._validate(decoding=False)
        self.check()

    def check(self) -> None:
        """Cross-field checks of a subclass (shapes, ranges). Raise SchemaError."""

    def _validate(self, decoding: bool) -> None:
        for name, tp in _hints(type(self)).items():
            value = getattr(self, name)
            object.__setattr__(self, name, _check(f"{self.SCHEMA}.{name}", tp, value, decoding))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            out[f.name] = _to_plain(getattr(self, f.name))
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], path: str | None = None) -> "Message":
        where = path or cls.SCHEMA
        if not isinstance(data, dict):
            raise SchemaError(f"{where}: expected a map, got {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names - {SCHEMA_KEY, VERSION_KEY}
        if unknown:
            raise SchemaError(f"{where}: unexpected field(s) {sorted(unknown)}; expected only {sorted(names)}")
        kwargs = {}
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            if f.name in data:
                kwargs[f.name] = _check(f"{where}.{f.name}", hints[f.name], data[f.name], True)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise SchemaError(f"{where}.{f.name}: missing (expected {_type_name(hints[f.name])})")
        return cls(**kwargs)

    def encode(self) -> bytes:
        body = self.to_dict()
        body[SCHEMA_KEY] = self.SCHEMA
        body[VERSION_KEY] = self.VERSION
        return msgpack.packb(body, use_bin_type=True)

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> "Message":
        try:
            data = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
        except Exception as exc:  # msgpack raises several unrelated types
            raise SchemaError(f"{cls.SCHEMA}: payload is not valid msgpack ({type(exc).__name__}: {exc})") from None
        if not isinstance(data, dict):
            raise SchemaError(f"{cls.SCHEMA}: expected a msgpack map, got {type(data).__name__}")
        schema = data.get(SCHEMA_KEY)
        if schema != cls.SCHEMA:
            raise SchemaError(f"schema: expected {cls.SCHEMA!r}, got {schema!r}")
        version = data.get(VERSION_KEY)
        if version != cls.VERSION:
            raise SchemaError(f"{cls.SCHEMA}.v: expected version {cls.VERSION}, got {version!r}")
        return cls.from_dict(data)


def _to_plain(value: Any) -> Any:
    if isinstance(value, Message):
        return value.to_dict()
    if isinstance(value, list):
        return [_to_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _to_plain(v) for k, v in value.items()}
    return value


def peek_schema(payload: bytes) -> tuple[str | None, int | None]:
    """Read the schema name and version of a payload without validating it."""
    try:
        data = msgpack.unpackb(bytes(payload), raw=False)
    except Exception:  # any msgpack failure means: not one of ours
        return None, None
    if not isinstance(data, dict):
        return None, None
    return data.get(SCHEMA_KEY), data.get(VERSION_KEY)
