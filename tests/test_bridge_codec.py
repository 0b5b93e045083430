"""The bridge's wire format: every standard message survives the trip, arrays stay compact, and a payload from
another version of a message (or of the codec) is refused with a reason rather than decoded wrongly."""

import dataclasses
import struct
from dataclasses import dataclass

import numpy as np
import pytest

from robot_runtime import Message
from robot_runtime import topics as T
from robot_runtime_plugins.bridge.codec import (
    MAGIC, CodecError, Decoder, Encoder, Incompatible, Schema, read_header,
)


def roundtrip(msg, jpeg=0):
    enc = Encoder("peer-a", "some.topic", type(msg), jpeg_quality=jpeg)
    data = enc.encode(msg)
    return Decoder(type(msg)).decode(bytearray(data)), data


def same(a, b):
    """Field-by-field equality through dataclasses, tuples and arrays (messages with eq=False included)."""
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(
            same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a) if f.name not in ("t", "seq"))
    if isinstance(a, tuple | list):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


rng = np.random.default_rng(0)
IMAGE = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
PERSON = T.Person(7, T.Box(1.0, 2.0, 30.5, 40.0, 0.9), pose=rng.random(54).astype(np.float32),
                  crop=rng.integers(0, 256, (50, 50, 3), dtype=np.uint8))
MESSAGES = [
    T.Frame(3, 0.1, IMAGE),
    T.AudioChunk(0.02, rng.integers(-3000, 3000, (320, 2), dtype=np.int16)),
    T.Perception(4, 0.133, (640, 480), faces=(T.Box(1, 2, 3, 4),), poses=(rng.random(54),), people=(PERSON,)),
    T.Estimate(12, True, (0.1, 0.7, 0.2), 10, "xae",
               T.Explanation("Based on the end of the utterance, the addressee is on the left (70 %).", "end",
                             saliency=rng.random((50, 50)), frame_weights=np.full(10, 0.1)),
               frame_times=(0.1, 0.2)),
    T.Decision(12, "LEFT", "RIGHT", "turn", corrected=True, reason="the speaker looked right"),
    T.MemoryState((T.Remembered(1, 20.5, -3.0, "left", 4.0, role="speaker"),)),
    T.ModuleStatus("vad", "crashed", "ValueError: x", {"restarts": 2, "big": 2**70, "nested": [1.5, None, "a"]}),
    T.Say("hello ünïcode", None, "reply"),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_standard_messages_round_trip(msg):
    back, _ = roundtrip(msg)
    assert same(msg, back)


def test_header_names_sender_topic_and_type():
    msg = T.Decision(1, "ROBOT", "ROBOT", "reply")
    object.__setattr__(msg, "t", 2.5)
    object.__setattr__(msg, "seq", 99)
    h = read_header(Encoder("perception-1", "decision", T.Decision).encode(msg))
    assert (h.sender, h.topic, h.type_name, h.t, h.seq) == ("perception-1", "decision", "Decision", 2.5, 99)


def test_frames_are_raw_bytes_plus_a_small_header():
    _, data = roundtrip(T.Frame(1, 0.0, IMAGE))
    assert IMAGE.nbytes < len(data) < IMAGE.nbytes + 100
    _, data = roundtrip(T.Decision(1, "ROBOT", "ROBOT", "reply"))
    assert len(data) < 100


def test_decoded_arrays_are_writable_like_local_ones():
    back, _ = roundtrip(T.Frame(1, 0.0, IMAGE))
    back.image[0, 0] = 0  # a consumer drawing on a frame must not fail because it came over the network
    assert back.image.flags.writeable


def test_jpeg_option_shrinks_frames_and_keeps_crops_exact():
    smooth = np.zeros((480, 640, 3), np.uint8)
    smooth[:, :, 0] = np.linspace(0, 255, 640, dtype=np.uint8)[None, :]
    smooth[100:200, 100:300] = (20, 200, 40)
    back, data = roundtrip(T.Frame(1, 0.0, smooth), jpeg=85)
    assert len(data) < smooth.nbytes / 10
    assert back.image.shape == smooth.shape and back.image.dtype == np.uint8
    assert np.abs(back.image.astype(int) - smooth).mean() < 3  # channel order kept (RGB in, RGB out)
    p, _ = roundtrip(T.Perception(1, 0.0, (640, 480), people=(PERSON,)), jpeg=85)
    assert np.array_equal(p.people[0].crop, PERSON.crop)  # 50x50 crops are below the JPEG threshold


@dataclass(frozen=True)
class Ping(Message):
    n: int


def other_ping():
    @dataclass(frozen=True)
    class Ping(Message):  # same name, another field: a peer running another version
        n: int
        note: str = ""

    return Ping


def test_a_changed_message_class_is_refused_with_the_reason():
    Old = other_ping()
    data = Encoder("old-peer", "test.ping", Old).encode(Old(1, "x"))
    with pytest.raises(Incompatible, match="other fields or field types") as e:
        Decoder(Ping).decode(bytearray(data))
    assert (e.value.header.sender, e.value.header.topic) == ("old-peer", "test.ping")


def test_another_message_type_is_refused():
    data = Encoder("p", "decision", T.Say).encode(T.Say("hi"))
    with pytest.raises(Incompatible, match="sends Say, this runtime expects Decision"):
        Decoder(T.Decision).decode(bytearray(data))


def test_another_codec_version_is_refused_but_names_the_peer():
    data = bytearray(Encoder("future-peer", "test.ping", Ping).encode(Ping(1)))
    data[4] = 9
    with pytest.raises(Incompatible, match="codec version 9") as e:
        read_header(data)
    assert (e.value.header.sender, e.value.header.topic) == ("future-peer", "test.ping")


def test_schema_hash_covers_nested_classes():
    s = Schema.of(T.Perception)
    assert [c.__name__ for c in s.classes] == ["Perception", "Box", "Person"]
    assert Schema.of(T.Perception).digest == s.digest
    assert Schema.of(T.Estimate).digest != s.digest


@pytest.mark.parametrize("cut", [3, 10, 40, -1])
def test_truncated_or_garbage_payloads_raise_codec_errors(cut):
    data = Encoder("p", "perception", T.Perception).encode(MESSAGES[2])
    with pytest.raises(CodecError):
        Decoder(T.Perception).decode(bytearray(data[:cut]))
    with pytest.raises(CodecError, match="bad magic"):
        read_header(b"XXXX" + data[4:])


def test_no_object_arrays_either_way():
    with pytest.raises(CodecError, match="dtype object"):
        Encoder("p", "test.ping", T.Frame).encode(T.Frame(1, 0.0, np.array([object()], dtype=object)))
    good = Encoder("p", "camera.frame", T.Frame).encode(T.Frame(1, 0.0, np.zeros((2, 2, 3), np.uint8)))
    i = good.index(b"|u1")
    evil = bytearray(good[:i] + b"|O8" + good[i + 3:])  # same length, object dtype
    with pytest.raises(CodecError, match="dtype"):
        Decoder(T.Frame).decode(evil)


def test_a_payload_cannot_name_classes_outside_the_schema():
    enc = Encoder("p", "perception", T.Perception)
    data = bytearray(enc.encode(T.Perception(1, 0.0, (1, 1), faces=(T.Box(1, 2, 3, 4),))))
    i = data.index(b"D" + struct.pack("<H", 1))  # the Box
    data[i + 1:i + 3] = struct.pack("<H", 50)
    with pytest.raises(CodecError, match="outside the schema"):
        Decoder(T.Perception).decode(data)


def test_values_outside_the_schema_are_named_when_encoding():
    msg = T.ModuleStatus("x", "started", extra={"box": T.Box(1, 2, 3, 4)})
    with pytest.raises(CodecError, match="Box is not part of the schema of ModuleStatus"):
        Encoder("p", "runtime.module", T.ModuleStatus).encode(msg)
    assert MAGIC == b"RRBZ"
