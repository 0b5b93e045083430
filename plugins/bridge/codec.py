"""The wire format of the bridge: bus messages as compact, versioned bytes, without pickle.

A payload is a fixed prefix that every version of the codec keeps, then a body::

    magic b"RRBZ" | version u8 | sender id | topic | type name | schema hash (8 bytes) | sender t f64 | sender seq u64
    body: the message's fields (all but ``t`` and ``seq``), each a tagged value

Strings in the prefix are a u8 length then UTF-8. Values are tagged: None, bool, int, float, str, bytes, tuple,
list, dict, numpy arrays (dtype, shape and the raw C-order bytes; RGB images optionally as JPEG) and dataclasses.
Dataclasses are encoded field by field, in declaration order, as an index into the message's *schema*: the message
class and every dataclass reachable from its type hints (``Perception`` -> ``Person`` -> ``Box``). The schema hash
covers the class names, field names and field types of all of them, so a peer built from another version of a
message class is refused instead of being decoded wrongly. Decoding builds only those classes: a payload cannot
name arbitrary types, which is what makes this safe to accept from the network, unlike pickle.
"""

from __future__ import annotations

import dataclasses
import hashlib
import struct
import types
import typing
from dataclasses import dataclass
from typing import Any

import numpy as np

MAGIC = b"RRBZ"
VERSION = 1

_PREFIX = struct.Struct("<4sB")
_TAIL = struct.Struct("<8sdQ")  # schema hash, sender t, sender seq
_U8 = struct.Struct("<B")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_I32 = struct.Struct("<i")
_I64 = struct.Struct("<q")
_F64 = struct.Struct("<d")
_SKIP = ("t", "seq")  # stamped by the receiving bus
_ARRAY_KINDS = "biufc"  # numeric dtypes only: no object arrays from the network


class CodecError(ValueError):
    """A payload that cannot be decoded, or a message that cannot be encoded; the text says why."""


class Incompatible(CodecError):
    """A well-formed payload from a peer whose codec version or message schema differs from ours."""

    def __init__(self, reason: str, header: Header) -> None:
        super().__init__(reason)
        self.header = header


@dataclass(slots=True)
class Header:
    version: int
    sender: str
    topic: str
    type_name: str
    schema: bytes
    t: float
    seq: int
    body: int  # offset of the body


# -- schema ---------------------------------------------------------------------------------------------------------
def _render(tp: Any) -> str:
    """A type hint as text without module paths, so moving a class to another module keeps its schema."""
    if tp is type(None):
        return "None"
    if tp is Ellipsis:
        return "..."
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return f"Literal[{', '.join(map(repr, typing.get_args(tp)))}]"
    if origin in (typing.Union, types.UnionType):
        return " | ".join(sorted(_render(a) for a in typing.get_args(tp)))
    if origin is not None:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(_render(a) for a in typing.get_args(tp))}]"
    return getattr(tp, "__name__", str(tp))


def _dataclasses_in(tp: Any) -> list[type]:
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return [tp]
    return [c for a in typing.get_args(tp) for c in _dataclasses_in(a)]


@dataclass(frozen=True)
class Schema:
    """The classes one message type is made of, and their hash."""

    root: type
    classes: tuple[type, ...]
    fields: tuple[tuple[str, ...], ...]  # per class, the encoded field names
    digest: bytes

    @classmethod
    def of(cls, root: type) -> Schema:
        if not (dataclasses.is_dataclass(root) and isinstance(root, type)):
            raise CodecError(f"{root!r} is not a dataclass")
        order: list[type] = []
        described: list[str] = []
        todo = [root]
        while todo:
            c = todo.pop(0)
            if c in order:
                continue
            order.append(c)
            hints = typing.get_type_hints(c)
            names = [f.name for f in dataclasses.fields(c) if f.name not in _SKIP]
            described.append(c.__name__ + "(" + ", ".join(f"{n}: {_render(hints[n])}" for n in names) + ")")
            for n in names:
                todo.extend(d for d in _dataclasses_in(hints[n]) if d not in order)
        fields = tuple(tuple(f.name for f in dataclasses.fields(c) if f.name not in _SKIP) for c in order)
        digest = hashlib.sha256(f"v{VERSION};".encode() + ";".join(described).encode()).digest()[:8]
        return cls(root, tuple(order), fields, digest)


# -- encoding --------------------------------------------------------------------------------------------------------
def _short(s: str, what: str) -> bytes:
    b = s.encode()
    if len(b) > 255:
        raise CodecError(f"{what} {s[:40]!r}... is longer than 255 bytes")
    return _U8.pack(len(b)) + b


class Encoder:
    """Encodes messages of one topic. ``jpeg_quality`` > 0 sends large RGB uint8 images as JPEG."""

    def __init__(self, sender: str, topic: str, msg_type: type, jpeg_quality: int = 0,
                 jpeg_min_pixels: int = 10_000) -> None:
        self.schema = Schema.of(msg_type)
        self._index = {c: i for i, c in enumerate(self.schema.classes)}
        self._head = (_PREFIX.pack(MAGIC, VERSION) + _short(sender, "sender id") + _short(topic, "topic")
                      + _short(msg_type.__name__, "type name"))
        self.jpeg_quality = jpeg_quality
        self.jpeg_min_pixels = jpeg_min_pixels
        if jpeg_quality > 0:
            preload_jpeg()  # now, not on the first frame (importing OpenCV takes a second or more)

    def encode(self, msg: Any) -> bytes:
        if type(msg) is not self.schema.root:
            raise CodecError(f"expected {self.schema.root.__name__}, got {type(msg).__name__}")
        out: list[bytes] = [self._head, _TAIL.pack(self.schema.digest, float(msg.t), int(msg.seq))]
        self._fields(msg, 0, out)
        return b"".join(out)

    def _fields(self, obj: Any, index: int, out: list[bytes]) -> None:
        for name in self.schema.fields[index]:
            self._value(getattr(obj, name), out)

    def _value(self, v: Any, out: list[bytes]) -> None:  # noqa: C901 - one branch per tag reads best
        if v is None:
            out.append(b"N")
        elif v is True or v is False:
            out.append(b"T" if v else b"F")
        elif isinstance(v, np.ndarray):
            self._array(v, out)
        elif isinstance(v, np.generic):
            self._value(v.item(), out)
        elif isinstance(v, int):
            if -(2**31) <= v < 2**31:
                out += (b"h", _I32.pack(v))
            elif -(2**63) <= v < 2**63:
                out += (b"i", _I64.pack(v))
            else:
                s = str(v).encode()
                out += (b"L", _U32.pack(len(s)), s)
        elif isinstance(v, float):
            out += (b"f", _F64.pack(v))
        elif isinstance(v, str):
            s = v.encode()
            out += (b"S", _U8.pack(len(s)), s) if len(s) < 256 else (b"s", _U32.pack(len(s)), s)
        elif isinstance(v, bytes | bytearray | memoryview):
            b = bytes(v)
            out += (b"b", _U32.pack(len(b)), b)
        elif isinstance(v, tuple | list):
            out += (b"t" if isinstance(v, tuple) else b"l", _U32.pack(len(v)))
            for x in v:
                self._value(x, out)
        elif isinstance(v, dict):
            out += (b"d", _U32.pack(len(v)))
            for k, x in v.items():
                self._value(k, out)
                self._value(x, out)
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            i = self._index.get(type(v))
            if i is None:
                raise CodecError(f"{type(v).__name__} is not part of the schema of {self.schema.root.__name__}")
            out += (b"D", _U16.pack(i))
            self._fields(v, i, out)
        else:
            raise CodecError(f"cannot encode a value of type {type(v).__name__}")

    def _array(self, a: np.ndarray, out: list[bytes]) -> None:
        if a.dtype.kind not in _ARRAY_KINDS:
            raise CodecError(f"cannot encode arrays of dtype {a.dtype}")
        if (self.jpeg_quality > 0 and a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3
                and a.shape[0] * a.shape[1] >= self.jpeg_min_pixels):
            import cv2

            ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(a[:, :, ::-1]),
                                   [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
            if ok:
                data = jpg.tobytes()
                out += (b"j", _U32.pack(a.shape[0]), _U32.pack(a.shape[1]), _U32.pack(len(data)), data)
                return
        dt = a.dtype.str.encode()
        out += (b"a", _U8.pack(len(dt)), dt, _U8.pack(a.ndim), *(_U32.pack(n) for n in a.shape))
        out.append(np.ascontiguousarray(a).tobytes())


def preload_jpeg() -> bool:
    """Import OpenCV, which JPEG images need, ahead of the first one. False if it is not installed."""
    try:
        import cv2  # noqa: F401
    except ImportError:
        return False
    return True


# -- decoding --------------------------------------------------------------------------------------------------------
def read_header(data: bytes | bytearray) -> Header:
    """The prefix of a payload. Raises :class:`Incompatible` for another codec version, CodecError if malformed."""
    try:
        if data[:4] != MAGIC:
            raise CodecError("not a robot-runtime bridge payload (bad magic)")
        version = data[4]
        pos = 5
        strings = []
        for _ in range(3):
            n = data[pos]
            end = pos + 1 + n
            if end > len(data):
                raise CodecError("truncated header")
            strings.append(data[pos + 1:end].decode())
            pos = end
        sender, topic, type_name = strings
        if version != VERSION:
            h = Header(version, sender, topic, type_name, b"", 0.0, 0, pos)
            raise Incompatible(f"codec version {version}, this runtime speaks version {VERSION}", h)
        schema, t, seq = _TAIL.unpack_from(data, pos)
    except (struct.error, IndexError, UnicodeDecodeError) as e:
        raise CodecError(f"truncated or malformed header: {e}") from None
    return Header(version, sender, topic, type_name, bytes(schema), t, seq, pos + _TAIL.size)


class Decoder:
    """Decodes payloads of one topic into its local message type, refusing other schemas."""

    def __init__(self, msg_type: type) -> None:
        self.schema = Schema.of(msg_type)
        self._init = [tuple(f.name for f in dataclasses.fields(c) if f.init and f.name not in _SKIP)
                      for c in self.schema.classes]
        self._all_init = [init == names for init, names in zip(self._init, self.schema.fields)]

    def check(self, h: Header) -> None:
        root = self.schema.root.__name__
        if h.type_name != root:
            raise Incompatible(f"it sends {h.type_name}, this runtime expects {root}", h)
        if h.schema != self.schema.digest:
            raise Incompatible(f"its {root} has other fields or field types (schema {h.schema.hex()}, "
                               f"ours {self.schema.digest.hex()})", h)

    def decode(self, data: bytes | bytearray, header: Header | None = None) -> Any:
        """The message (not yet stamped: the local bus sets ``t`` and ``seq``). Arrays are views on ``data``."""
        h = header or read_header(data)
        self.check(h)
        self._buf = data
        try:
            msg, pos = self._object(0, h.body)
        except (struct.error, IndexError, UnicodeDecodeError, ValueError, TypeError) as e:
            raise CodecError(f"malformed {h.type_name} payload: {e}") from None
        finally:
            self._buf = None  # type: ignore[assignment]
        if pos != len(data):
            raise CodecError(f"malformed {h.type_name} payload: {len(data) - pos} trailing bytes")
        return msg

    def _object(self, index: int, pos: int) -> tuple[Any, int]:
        cls = self.schema.classes[index]
        values = {}
        for name in self.schema.fields[index]:
            values[name], pos = self._value(pos)
        if self._all_init[index]:
            return cls(**values), pos
        init = self._init[index]
        obj = cls(**{k: values[k] for k in init})
        for k, v in values.items():
            if k not in init:
                object.__setattr__(obj, k, v)
        return obj, pos

    def _value(self, pos: int) -> tuple[Any, int]:  # noqa: C901 - one branch per tag, most frequent first
        buf = self._buf
        tag = buf[pos]
        pos += 1
        if tag == 0x68:  # h
            return _I32.unpack_from(buf, pos)[0], pos + 4
        if tag == 0x53:  # S
            n = buf[pos]
            end = pos + 1 + n
            if end > len(buf):
                raise ValueError("string runs past the end")
            return buf[pos + 1:end].decode(), end
        if tag == 0x66:  # f
            return _F64.unpack_from(buf, pos)[0], pos + 8
        if tag == 0x4E:  # N
            return None, pos
        if tag == 0x54:  # T
            return True, pos
        if tag == 0x46:  # F
            return False, pos
        if tag == 0x69:  # i
            return _I64.unpack_from(buf, pos)[0], pos + 8
        if tag in (0x73, 0x62, 0x4C):  # s b L
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4
            if pos + n > len(buf):
                raise ValueError("string runs past the end")
            raw = bytes(buf[pos:pos + n])
            v: Any = raw.decode() if tag == 0x73 else int(raw) if tag == 0x4C else raw
            return v, pos + n
        if tag in (0x74, 0x6C):  # t l
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4
            items = []
            for _ in range(n):
                x, pos = self._value(pos)
                items.append(x)
            return (tuple(items) if tag == 0x74 else items), pos
        if tag == 0x64:  # d
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4
            d = {}
            for _ in range(n):
                k, pos = self._value(pos)
                d[k], pos = self._value(pos)
            return d, pos
        if tag == 0x44:  # D
            (i,) = _U16.unpack_from(buf, pos)
            if i >= len(self.schema.classes):
                raise ValueError(f"dataclass index {i} outside the schema")
            return self._object(i, pos + 2)
        if tag == 0x61:  # a
            return self._array(pos)
        if tag == 0x6A:  # j
            hgt, wid, n = struct.unpack_from("<III", buf, pos)
            pos += 12
            import cv2

            img = cv2.imdecode(np.frombuffer(buf, np.uint8, n, pos), cv2.IMREAD_COLOR)
            if img is None or img.shape != (hgt, wid, 3):
                raise ValueError("bad JPEG image")
            return np.ascontiguousarray(img[:, :, ::-1]), pos + n
        raise ValueError(f"unknown tag {tag!r} at byte {pos - 1}")

    def _array(self, pos: int) -> tuple[np.ndarray, int]:
        mv = self._buf
        (n,) = _U8.unpack_from(mv, pos)
        dtype = np.dtype(bytes(mv[pos + 1:pos + 1 + n]).decode())  # a dtype string such as '<f4', never 'O'

        if dtype.kind not in _ARRAY_KINDS:
            raise ValueError(f"refusing arrays of dtype {dtype}")
        pos += 1 + n
        (ndim,) = _U8.unpack_from(mv, pos)
        shape = struct.unpack_from(f"<{ndim}I", mv, pos + 1)
        pos += 1 + 4 * ndim
        count = int(np.prod(shape, dtype=np.int64))
        nbytes = count * dtype.itemsize
        if pos + nbytes > len(mv):
            raise ValueError("array runs past the end")
        return np.frombuffer(self._buf, dtype, count, pos).reshape(shape), pos + nbytes
