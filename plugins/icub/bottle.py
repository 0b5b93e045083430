"""YARP Bottles in their two documented forms (YARP docs, "Standard data representation format").

Text: ``set mou hap``, ``look ang (abs -10.0 5.0 0.0)``, ``"hello world"``, ``[ack]``. Binary: little-endian 32-bit
type tags and counts. The binary decoder is what reads images, sounds and vectors: a homogeneous list and a blob come
back as numpy views of the received bytes, so a 640x480 frame is never copied element by element.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

# Type codes (data_rep page; the 8/16-bit and float32 codes are YARP 3's extensions used by Sound and Vector).
TAG_INT32 = 1
TAG_VOCAB = 9
TAG_FLOAT64 = 10
TAG_STRING = 4
TAG_BLOB = 12
TAG_INT8 = 32
TAG_INT16 = 64
TAG_INT64 = 17
TAG_FLOAT32 = 128
TAG_LIST = 256

_NUMPY = {TAG_INT8: "<i1", TAG_INT16: "<i2", TAG_INT32: "<i4", TAG_VOCAB: "<i4", TAG_INT64: "<i8",
          TAG_FLOAT32: "<f4", TAG_FLOAT64: "<f8"}


class BottleError(ValueError):
    """Bytes or text that are not a Bottle."""


@dataclass(frozen=True)
class Vocab:
    """A NetVocab: up to 4 characters packed into an int32, written ``[abc]`` in text."""

    name: str

    def code(self) -> int:
        return vocab_code(self.name)

    def __str__(self) -> str:
        return f"[{self.name}]"


def vocab_code(name: str) -> int:
    """Lowest byte is the first character (data_rep page)."""
    b = name.encode("ascii")
    if not 0 < len(b) <= 4:
        raise BottleError(f"a vocab has 1 to 4 characters, got {name!r}")
    return int.from_bytes(b.ljust(4, b"\0"), "little")


def vocab_name(code: int) -> str:
    return (code & 0xFFFFFFFF).to_bytes(4, "little").rstrip(b"\0").decode("ascii", "replace")


# -- text form ---------------------------------------------------------------------------------------------------------
_BARE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.:/\-]*$")


def _float_text(x: float) -> str:
    """A float with the period YARP's text format requires (``10.0``, not ``10``), rounded to 1e-4."""
    r = round(float(x), 4)
    if r == 0:
        r = 0.0  # no "-0.0"
    s = repr(r)
    if "e" in s or "n" in s:  # 1e+16, inf, nan: spell out
        s = f"{r:.4f}"
    return s if "." in s else s + ".0"


def quote(s: str) -> str:
    """A string as a quoted Bottle string, C-style escapes."""
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_text(values: Any) -> str:
    """One Bottle (a list or tuple of items) as YARP text. Strings that are single words stay unquoted."""
    return " ".join(_item_text(v) for v in values)


def _item_text(v: Any) -> str:
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, Vocab):
        return str(v)
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        return _float_text(float(v))
    if isinstance(v, str):
        return v if _BARE.match(v) else quote(v)
    if isinstance(v, bytes):
        return "{" + " ".join(str(b) for b in v) + "}"
    if isinstance(v, list | tuple):
        return "(" + to_text(v) + ")"
    raise BottleError(f"cannot write {type(v).__name__} into a Bottle")


_TOKEN = re.compile(r'\s*(?:(\()|(\))|"((?:[^"\\]|\\.)*)"|\[([^\]\s]{1,4})\]|\{([^}]*)\}|([^\s()"]+))')
_INT = re.compile(r"^[-+]?(0x[0-9a-fA-F]+|\d+)$")
_FLT = re.compile(r"^[-+]?(\d+\.\d*|\.\d+|\d+\.?\d*[eE][-+]?\d+|inf|nan)$")
_ESC = {"n": "\n", "t": "\t", "r": "\r", "\\": "\\", '"': '"'}


def from_text(text: str) -> list[Any]:
    """Parse YARP text into Python values: int, float, str, Vocab, bytes (blob) and nested lists."""
    stack: list[list[Any]] = [[]]
    pos, text = 0, text.rstrip("\r\n")
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            if text[pos:].strip() == "":
                break
            raise BottleError(f"cannot parse Bottle text at {text[pos:pos + 20]!r}")
        pos = m.end()
        opened, closed, quoted, vocab, blob, word = m.groups()
        if opened:
            stack.append([])
        elif closed:
            if len(stack) == 1:
                raise BottleError(f"unbalanced ')' in {text!r}")
            inner = stack.pop()
            stack[-1].append(inner)
        elif quoted is not None:
            stack[-1].append(re.sub(r"\\(.)", lambda e: _ESC.get(e.group(1), e.group(1)), quoted))
        elif vocab is not None:
            stack[-1].append(Vocab(vocab))
        elif blob is not None:
            stack[-1].append(bytes(int(b) for b in blob.split()))
        elif word is not None:
            if _INT.match(word):
                stack[-1].append(int(word, 0))
            elif _FLT.match(word):
                stack[-1].append(float(word))
            else:
                stack[-1].append(word)
    if len(stack) != 1:
        raise BottleError(f"unbalanced '(' in {text!r}")
    return stack[0]


# -- binary form -------------------------------------------------------------------------------------------------------
def decode(buf: bytes | bytearray | memoryview, offset: int = 0) -> tuple[list[Any], int]:
    """Decode one binary Bottle (a list) at ``offset``; returns (items, offset after it)."""
    mv = memoryview(buf)
    tag, off = _i32(mv, offset)
    if not tag & TAG_LIST:
        raise BottleError(f"a binary Bottle starts with a list tag (256 + type), got {tag}")
    value, off = _list_body(mv, tag & ~TAG_LIST, off)
    return value, off


def _i32(mv: memoryview, off: int) -> tuple[int, int]:
    if off + 4 > len(mv):
        raise BottleError("binary Bottle truncated")
    return struct.unpack_from("<i", mv, off)[0], off + 4


def _list_body(mv: memoryview, sub: int, off: int) -> tuple[Any, int]:
    n, off = _i32(mv, off)
    if n < 0:
        raise BottleError(f"negative list length {n}")
    if sub in _NUMPY and sub != TAG_VOCAB:  # homogeneous numbers: one numpy view
        dt = np.dtype(_NUMPY[sub])
        end = off + n * dt.itemsize
        if end > len(mv):
            raise BottleError("binary Bottle truncated")
        return np.frombuffer(mv[off:end], dtype=dt), end
    out: list[Any] = []
    for _ in range(n):
        tag = sub
        if sub == 0:
            tag, off = _i32(mv, off)
        v, off = _item(mv, tag, off)
        out.append(v)
    return out, off


def _item(mv: memoryview, tag: int, off: int) -> tuple[Any, int]:
    if tag & TAG_LIST:
        return _list_body(mv, tag & ~TAG_LIST, off)
    if tag == TAG_VOCAB:
        v, off = _i32(mv, off)
        return Vocab(vocab_name(v)), off
    if tag in _NUMPY:
        dt = np.dtype(_NUMPY[tag])
        if off + dt.itemsize > len(mv):
            raise BottleError("binary Bottle truncated")
        v = np.frombuffer(mv[off:off + dt.itemsize], dtype=dt)[0].item()
        return v, off + dt.itemsize
    if tag in (TAG_STRING, TAG_BLOB):
        n, off = _i32(mv, off)
        if n < 0 or off + n > len(mv):
            raise BottleError("binary Bottle truncated")
        raw = mv[off:off + n]
        if tag == TAG_BLOB:
            return raw, off + n  # a zero-copy view: images are blobs
        return bytes(raw).rstrip(b"\0").decode("utf-8", "replace"), off + n
    raise BottleError(f"unknown Bottle type tag {tag}")


def encode(values: list[Any] | tuple[Any, ...]) -> bytes:
    """A heterogeneous binary Bottle (tag 256, count, tagged items). Used for tests and the bindings-free writer."""
    return struct.pack("<ii", TAG_LIST, len(values)) + b"".join(_encode_item(v) for v in values)


def _encode_item(v: Any) -> bytes:
    if isinstance(v, Vocab):
        return struct.pack("<ii", TAG_VOCAB, v.code())
    if isinstance(v, bool | int | np.integer):
        return struct.pack("<ii", TAG_INT32, int(v))
    if isinstance(v, float | np.floating):
        return struct.pack("<id", TAG_FLOAT64, float(v))
    if isinstance(v, str):
        b = v.encode() + b"\0"
        return struct.pack("<ii", TAG_STRING, len(b)) + b
    if isinstance(v, bytes | bytearray | memoryview):
        return struct.pack("<ii", TAG_BLOB, len(v)) + bytes(v)
    if isinstance(v, list | tuple):
        return encode(v)  # nested: the list tag doubles as the item's type tag
    raise BottleError(f"cannot write {type(v).__name__} into a Bottle")
