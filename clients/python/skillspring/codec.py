"""The codec of ``proto/WIRE.md``'s messages (``wire.py``): bincode 2 with fixed-width
little-endian integers.

Every message is a dataclass with a ``SCHEMA`` (``skillspring/<Name>/<version>``) and a
``FIELDS`` list of ``(name, type)`` in wire order, made from its fields' annotations. Types are
``U64``, ``F64``, ``BOOL``, ``STR``, an :class:`enum.IntEnum` subclass (a u32 variant index),
another message class (a nested struct), ``Vec(t)`` and ``Opt(t)``. A ``Vec(F64)`` is a 1-D
float64 numpy array, read with one ``numpy.frombuffer``; matrices travel flat and row-major with
their sizes beside them.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import operator
import reprlib
import struct
import types
import typing
from typing import Any, ClassVar, Type, TypeVar

import numpy as np

from .errors import InvalidInput, ProtocolError

ENCODING = "application/octet-stream"

U64 = "u64"
F64 = "f64"
BOOL = "bool"
STR = "str"


@dataclasses.dataclass(frozen=True)
class Vec:
    item: Any


@dataclasses.dataclass(frozen=True)
class Opt:
    item: Any


F64S = Vec(F64)


class Message:
    """Base of every wire message (a dataclass with ``SCHEMA`` and ``FIELDS``)."""

    SCHEMA: ClassVar[str] = ""
    FIELDS: ClassVar[list] = []

    @classmethod
    def encoding(cls) -> str:
        """The zenoh encoding the message travels with."""
        return f"{ENCODING};{cls.SCHEMA}"


M = TypeVar("M", bound=Message)


def _is_struct(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, Message)


def _is_enum(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, enum.IntEnum)


_U64_MAX = (1 << 64) - 1
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")
_U32 = struct.Struct("<I")


def _path(parent: str, name: str) -> str:
    """A field's path in error messages: ``demo.frames[0].a``."""
    return f"{parent}.{name}" if parent else name


def _show(v: Any) -> str:
    """A refused value in a message, kept short (str() of a huge int even raises)."""
    if isinstance(v, int) and v.bit_length() > 128:
        return f"an integer of {v.bit_length()} bits"
    return reprlib.repr(v)


def _variant(t: Type[enum.IntEnum], v: Any) -> enum.IntEnum | None:
    """``v`` as a member of ``t``: itself, or its index; another enum's member is not one,
    though its number might be."""
    if isinstance(v, t):
        return v
    if isinstance(v, enum.Enum):
        return None
    try:
        return t(operator.index(v))
    except (TypeError, ValueError):
        return None


class _Writer:
    """Appends a message's bytes. A value that does not fit its wire type is refused with an
    error naming its field, before anything is sent (never a bare struct.error)."""

    def __init__(self, schema: str):
        self.out = bytearray()
        self.schema = schema

    def fail(self, path: str, detail: str) -> InvalidInput:
        return InvalidInput(f"cannot encode {self.schema}: at {path}: {detail}")

    def write(self, t: Any, v: Any, path: str) -> None:
        out = self.out
        if t == U64:
            try:
                n = operator.index(v)  # an int, not a float silently truncated
            except TypeError:
                raise self.fail(path, f"{_show(v)} is not an integer") from None
            if not 0 <= n <= _U64_MAX:
                raise self.fail(path, f"{_show(n)} does not fit in a u64 (0 to 2**64-1)")
            out += _U64.pack(n)
        elif t == F64:
            # NaN and infinities are valid f64s; a str is refused, not parsed by float().
            try:
                x = None if isinstance(v, (str, bytes)) else float(v)
            except (TypeError, ValueError, OverflowError):
                x = None
            if x is None:
                raise self.fail(path, f"{_show(v)} is not a number")
            out += _F64.pack(x)
        elif t == BOOL:
            if not isinstance(v, (bool, np.bool_)):
                raise self.fail(path, f"{_show(v)} is not a bool")
            out += b"\x01" if v else b"\x00"
        elif t == STR:
            if not isinstance(v, str):
                raise self.fail(path, f"{_show(v)} is not a string")
            try:
                b = v.encode("utf-8")
            except UnicodeEncodeError:  # a lone surrogate
                raise self.fail(path, "cannot be encoded as UTF-8") from None
            out += _U64.pack(len(b)) + b
        elif _is_enum(t):
            variant = _variant(t, v)
            if variant is None:
                raise self.fail(path, f"{_show(v)} is not a variant of {t.__name__}")
            out += _U32.pack(int(variant))
        elif _is_struct(t):
            if not isinstance(v, t):
                raise self.fail(path, f"is a {type(v).__name__}, not a {t.__name__}")
            for name, ft in t.FIELDS:
                self.write(ft, getattr(v, name), _path(path, name))
        elif isinstance(t, Opt):
            if v is None:
                out += b"\x00"
            else:
                out += b"\x01"
                self.write(t.item, v, path)
        elif isinstance(t, Vec):
            # None and a str are "sequences" to numpy and list(); neither is meant here.
            if v is None or isinstance(v, (str, bytes)):
                raise self.fail(path, f"{_show(v)} is not a sequence")
            if t.item == F64:
                try:
                    a = np.ascontiguousarray(np.asarray(v, dtype="<f8").reshape(-1))
                except (TypeError, ValueError, OverflowError):
                    raise self.fail(path, "is not a sequence of numbers") from None
                out += _U64.pack(a.size) + a.tobytes()
            else:
                try:
                    items = list(v)
                except TypeError:
                    raise self.fail(path, f"a {type(v).__name__} is not a sequence") from None
                out += _U64.pack(len(items))
                for i, x in enumerate(items):
                    self.write(t.item, x, f"{path}[{i}]")
        else:  # pragma: no cover - a bug in a FIELDS table
            raise TypeError(f"unknown wire type {t!r}")


def encode(message: Message) -> bytes:
    """The bytes of a message; InvalidInput (a ValueError) names a field that does not fit."""
    w = _Writer(message.SCHEMA or type(message).__name__)
    w.write(type(message), message, "")
    return bytes(w.out)


@functools.lru_cache(maxsize=None)
def _min_size(t: Any) -> int:
    """The fewest bytes a value of wire type ``t`` takes: a claimed count of n items needs at
    least n times this many, which is checked before anything is allocated."""
    if t in (U64, F64, STR) or isinstance(t, Vec):  # STR and Vec: their u64 length
        return 8
    if t == BOOL or isinstance(t, Opt):  # Opt: its tag
        return 1
    if _is_enum(t):
        return 4
    if _is_struct(t):
        return sum(_min_size(ft) for _, ft in t.FIELDS)
    raise TypeError(f"unknown wire type {t!r}")  # pragma: no cover


class _Reader:
    """A cursor over untrusted bytes. Every read checks what remains before it allocates, and
    every refusal is a ProtocolError naming the field's path, in the Rust codec's words
    (``proto/src/wire/mod.rs``): ``malformed <schema> payload: at <path>: <detail>``."""

    def __init__(self, data: bytes, schema: str):
        self.data = memoryview(data).cast("B")
        self.at = 0
        self.schema = schema

    def fail(self, path: str, detail: str) -> ProtocolError:
        return ProtocolError(f"malformed {self.schema} payload: at {path}: {detail}")

    def remaining(self) -> int:
        return len(self.data) - self.at

    def take(self, n: int, path: str) -> memoryview:
        r = self.remaining()
        if n > r:
            raise self.fail(path, f"needs {n} bytes but only {r} remain")
        b = self.data[self.at : self.at + n]
        self.at += n
        return b

    def count(self, path: str, item_size: int) -> int:
        """A u64 length prefix of items of at least ``item_size`` bytes, bounded by the rest."""
        n = _U64.unpack(self.take(8, path))[0]
        r = self.remaining()
        if n * item_size > r:
            raise self.fail(path, f"claims a length of {n} but only {r} bytes remain")
        return n

    def read(self, t: Any, path: str) -> Any:
        if t == U64:
            return _U64.unpack(self.take(8, path))[0]
        if t == F64:
            return _F64.unpack(self.take(8, path))[0]
        if t == BOOL:
            b = self.take(1, path)[0]
            if b > 1:
                raise self.fail(path, f"{b} is not a bool (0 or 1)")
            return b == 1
        if t == STR:
            raw = self.take(self.count(path, 1), path)
            try:
                return str(raw, "utf-8")
            except UnicodeDecodeError:
                raise self.fail(path, "is not valid UTF-8") from None
        if _is_enum(t):
            i = _U32.unpack(self.take(4, path))[0]
            try:
                return t(i)
            except ValueError:
                raise self.fail(path, f"{i} is not a variant of {t.__name__}") from None
        if _is_struct(t):
            return t(**{name: self.read(ft, _path(path, name)) for name, ft in t.FIELDS})
        if isinstance(t, Opt):
            tag = self.take(1, path)[0]
            if tag > 1:
                raise self.fail(path, f"{tag} is not an option tag (0 or 1)")
            return self.read(t.item, path) if tag == 1 else None
        if isinstance(t, Vec):
            n = self.count(path, _min_size(t.item))
            if t.item == F64:
                raw = self.take(8 * n, path)
                return np.frombuffer(raw, dtype="<f8", count=n).astype(np.float64)
            return [self.read(t.item, f"{path}[{i}]") for i in range(n)]
        raise TypeError(f"unknown wire type {t!r}")  # pragma: no cover


def decode_bytes(cls: Type[M], data: bytes) -> M:
    """Decodes the bytes of a message whose schema is known; trailing bytes are an error.
    Any bytes either decode or raise ProtocolError, without allocating more than they hold."""
    r = _Reader(data, cls.SCHEMA)
    m = r.read(cls, "")
    if r.remaining():
        raise ProtocolError(f"malformed {cls.SCHEMA} payload: {r.remaining()} bytes after the message")
    return m


def decode(cls: Type[M], encoding: str, data: bytes) -> M:
    """Decodes a payload after checking the encoding it came with."""
    if encoding != cls.encoding():
        raise ProtocolError(
            f"expected a {cls.SCHEMA} payload (encoding `{cls.encoding()}`), got encoding "
            f"`{encoding}`"
        )
    return decode_bytes(cls, data)


# The wire types of the annotations that are not a wire type themselves (as enums and messages are).
_WIRE_TYPES = {int: U64, float: F64, bool: BOOL, str: STR, np.ndarray: F64S}


def _wire_type(annotation: Any) -> Any:
    """The wire type of a field's annotation: ``int`` a u64, ``float`` an f64, ``np.ndarray`` a
    ``Vec(F64)``, ``list[t]`` a ``Vec(t)``, ``t | None`` an ``Opt(t)``."""
    if _is_enum(annotation) or _is_struct(annotation):
        return annotation
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is list:
        return Vec(_wire_type(args[0]))
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 2 and type(None) in args:
        return Opt(_wire_type(next(a for a in args if a is not type(None))))
    if annotation in _WIRE_TYPES:
        return _WIRE_TYPES[annotation]
    raise TypeError(f"no wire type for the annotation {annotation!r}")  # pragma: no cover - a bug in a message


def _message(schema: str):
    """Class decorator, over ``@dataclasses.dataclass``: a message with its wire schema, and its
    ``FIELDS`` from the dataclass's fields, so that each field is declared once, in wire order."""

    def wrap(cls):
        annotations = typing.get_type_hints(cls)
        cls.SCHEMA = schema
        cls.FIELDS = [(f.name, _wire_type(annotations[f.name])) for f in dataclasses.fields(cls)]
        return cls

    return wrap
