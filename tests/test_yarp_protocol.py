"""The YARP client against YARP's documented formats and a loopback YARP network (tests/yarp_fake_server.py)."""

from __future__ import annotations

import asyncio
import struct

import numpy as np
import pytest
from yarp_fake_server import FakeYarp, image_blocks, sound_blocks, vector_blocks
from yarp_helpers import Log

from robot_runtime.clock import RealClock
from robot_runtime_plugins.icub.bottle import BottleError, Vocab, decode, encode, from_text, to_text, vocab_code
from robot_runtime_plugins.icub.input_port import InputPort
from robot_runtime_plugins.icub.names import NameClient, YarpError
from robot_runtime_plugins.icub.text_port import TextPort
from robot_runtime_plugins.icub.yarp_types import decode_image, decode_sound, decode_vector


# -- Bottles: text ---------------------------------------------------------------------------------------------------
def test_text_bottles_are_written_as_yarp_text() -> None:
    assert to_text(["set", "mou", "hap"]) == "set mou hap"
    assert to_text(["look", "ang", ["abs", -10.0, 5, 0.0]]) == "look ang (abs -10.0 5 0.0)"
    assert to_text(["hello world"]) == '"hello world"'
    assert to_text(['say "hi"\n']) == r'"say \"hi\"\n"'
    assert to_text([Vocab("get"), Vocab("axes")]) == "[get] [axes]"
    assert to_text([1e-9, 2.5, b"\x01\xff"]) == "0.0 2.5 {1 255}"
    assert to_text(["42"]) == '"42"'  # a number-looking string stays a string


def test_text_bottles_parse_like_the_yarp_without_yarp_examples() -> None:
    assert from_text("[is] [axes] 5 [ok]") == [Vocab("is"), Vocab("axes"), 5, Vocab("ok")]
    assert from_text("[set] [poss] (10 10 -10 -10 5)") == [Vocab("set"), Vocab("poss"), [10, 10, -10, -10, 5]]
    assert from_text('0 "hello world"') == [0, "hello world"]
    assert from_text('(91 92 93) (this is a "good list")') == [[91, 92, 93], ["this", "is", "a", "good list"]]
    assert from_text("1.5 .5 0xfa {1 10 255}") == [1.5, 0.5, 250, b"\x01\x0a\xff"]
    with pytest.raises(BottleError):
        from_text("(unbalanced")


# -- Bottles: binary -------------------------------------------------------------------------------------------------
def test_binary_examples_from_the_data_representation_page() -> None:
    primes = struct.pack("<10i", 257, 8, 2, 3, 5, 7, 11, 13, 17, 19)
    items, end = decode(primes)
    assert end == len(primes) and list(items) == [2, 3, 5, 7, 11, 13, 17, 19]
    # text: (91 92 93) (this is a "good list")
    doc = (struct.pack("<7i", 256, 2, 257, 3, 91, 92, 93) + struct.pack("<2i", 260, 4)
           + struct.pack("<i", 5) + b"this\0" + struct.pack("<i", 3) + b"is\0" + struct.pack("<i", 2) + b"a\0"
           + struct.pack("<i", 10) + b"good list\0")
    items, end = decode(doc)
    assert end == len(doc)
    assert list(items[0]) == [91, 92, 93] and items[1] == ["this", "is", "a", "good list"]


def test_binary_encoding_is_tagged_little_endian() -> None:
    data = encode([Vocab("ok"), 7, 2.5, "hi", [1]])
    assert data == (struct.pack("<ii", 256, 5) + struct.pack("<ii", 9, vocab_code("ok")) + struct.pack("<ii", 1, 7)
                    + struct.pack("<id", 10, 2.5) + struct.pack("<ii", 4, 3) + b"hi\0"
                    + struct.pack("<iiii", 256, 1, 1, 1))
    assert vocab_code("ok") == ord("o") + (ord("k") << 8)
    items, _ = decode(data)
    assert items == [Vocab("ok"), 7, 2.5, "hi", [1]]
    with pytest.raises(BottleError):
        decode(data[:-3])


# -- the data types ------------------------------------------------------------------------------------------------
def _payload(blocks: list[bytes]) -> memoryview:
    return memoryview(b"".join(blocks))


@pytest.mark.parametrize("code", ["rgb", "bgr"])
def test_images_decode_from_the_image_network_header(code: str) -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (7, 5, 3), dtype=np.uint8)  # 15-byte rows: padded to 16 by quantum 8
    sent = rgb[:, :, ::-1] if code == "bgr" else rgb
    out = decode_image(_payload(image_blocks(np.ascontiguousarray(sent), code, quantum=8)))
    assert out.shape == (7, 5, 3) and out.dtype == np.uint8 and out.flags.writeable
    assert np.array_equal(out, rgb)


def test_mono_images_become_grey_rgb_and_bad_headers_are_errors() -> None:
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4, 1)
    out = decode_image(_payload(image_blocks(grey, "mono", quantum=1)))
    assert out.shape == (3, 4, 3) and np.array_equal(out[:, :, 1], grey[:, :, 0])
    header, raw = image_blocks(np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(BottleError):
        decode_image(memoryview(header + raw[:-1]))


def test_sound_and_vector_decode() -> None:
    samples = np.stack([np.arange(100), -np.arange(100)], axis=1).astype(np.int16)
    snd = decode_sound(_payload(sound_blocks(samples, 48000)))
    assert snd.rate == 48000 and np.array_equal(snd.samples, samples)
    assert list(decode_vector(_payload(vector_blocks([1.5, -2.0, 3.0])))) == [1.5, -2.0, 3.0]


# -- the network ---------------------------------------------------------------------------------------------------
async def test_name_server_query_register_unregister() -> None:
    net = await FakeYarp().start()
    try:
        names = NameClient("127.0.0.1", net.port, timeout=1.0)
        assert await names.query("/nobody") is None
        c = await names.register("/robot_runtime/x:i", "127.0.0.1", 12345)
        assert (c.name, c.host, c.port, c.carrier) == ("/robot_runtime/x:i", "127.0.0.1", 12345, "tcp")
        assert await names.query("/robot_runtime/x:i") == c
        await names.unregister("/robot_runtime/x:i")
        assert await names.query("/robot_runtime/x:i") is None
        assert net.name_log[:2] == ["query /nobody", "register /robot_runtime/x:i tcp 127.0.0.1 12345"]
    finally:
        await net.stop()
    with pytest.raises(YarpError, match=r"name server not reachable at 127\.0\.0\.1:\d+"):
        await NameClient("127.0.0.1", net.port, timeout=0.5).query("/x")


@pytest.mark.parametrize("acks", [True, False])
async def test_input_port_keeps_the_newest_message_only(acks: bool) -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        cam = await net.add_output("/cam", acks=acks)
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/cam:i", "/cam", RealClock(), log)
        await port.open()
        assert cam.commands == ["/me/cam:i"] and "/me/cam:i" in cam.readers
        for i in range(10):
            await cam.write(vector_blocks([float(i)]), envelope=f"{i} {100.0 + i}")
        for _ in range(100):
            if port.received == 10:
                break
            await asyncio.sleep(0.01)
        msg = await port.next()
        assert port.received == 10 and port.dropped == 9
        assert list(decode_vector(msg.payload)) == [9.0] and msg.envelope == "9 109.0"
        await port.close()
        assert "!/me/cam:i" in cam.commands and "/me/cam:i" not in net.registry
    finally:
        await net.stop()


async def test_input_port_missing_source_names_it() -> None:
    net = await FakeYarp().start()
    try:
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/cam:i", "/icub/cam/left", RealClock(), Log())
        with pytest.raises(YarpError, match="YARP port /icub/cam/left is not registered"):
            await port.open()
    finally:
        await net.stop()


async def test_input_port_reconnects_after_the_stream_is_cut() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        cam = await net.add_output("/cam")
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/cam:i", "/cam", RealClock(), log,
                         backoff=(0.02, 0.1))
        await port.open()
        cam.drop_readers()
        for _ in range(200):
            if cam.readers:
                break
            await asyncio.sleep(0.01)
        assert cam.readers, "the client did not ask for the connection again"
        assert "yarp_connection_lost" in log.names() and port.reconnects == 1
        await cam.write(vector_blocks([1.0]))
        msg = await asyncio.wait_for(port.next(), 2.0)
        assert list(decode_vector(msg.payload)) == [1.0]
        await port.close()
    finally:
        await net.stop()


async def test_commands_arrive_in_order_byte_for_byte() -> None:
    net = await FakeYarp().start()
    try:
        face = await net.add_input("/face", reply=lambda line: "[ok]")
        port = TextPort(NameClient("127.0.0.1", net.port), "/face", "/me/face:o", RealClock(), Log())
        await port.open()
        futures = [port.send(["set", "mou", "hap" if i % 2 else "neu"]) for i in range(50)]
        replies = await asyncio.gather(*futures)
        assert replies == [[Vocab("ok")]] * 50
        port.send('"no reply wanted"', reply=False)
        await port.flush()
        await face.wait_lines(51)
        expected = b"CONNECT /me/face:o\n" + b"".join(
            b"d\nset mou " + (b"hap" if i % 2 else b"neu") + b"\n" for i in range(50)) + b'do\n"no reply wanted"\n'
        assert bytes(face.raw[0]) == expected
        await port.close()
    finally:
        await net.stop()


async def test_commands_survive_a_restart_of_the_port() -> None:
    """The robot-side module restarts on a new socket port: the queued command is retried, none is lost."""
    net = await FakeYarp().start()
    log = Log()
    try:
        face = await net.add_input("/face", reply=lambda line: "[ok]")
        port = TextPort(NameClient("127.0.0.1", net.port), "/face", "/me/face:o", RealClock(), log,
                        reply_timeout=0.5, backoff=(0.02, 0.1))
        await port.open()
        assert await port.call("set all neu") == [Vocab("ok")]
        await face.stop()
        first = port.send("set mou hap")
        second = port.send("set mou sad")
        await asyncio.sleep(0.1)  # fails, backs off, retries against a missing port
        face2 = await net.add_input("/face", reply=lambda line: "[ok]")
        assert await asyncio.wait_for(first, 3.0) == [Vocab("ok")]
        assert await asyncio.wait_for(second, 3.0) == [Vocab("ok")]
        assert face2.lines == ["set mou hap", "set mou sad"]
        assert "yarp_connection_lost" in log.names() and "yarp_reconnected" in log.names()
        await port.close()
    finally:
        await net.stop()


async def test_missing_command_port_names_it() -> None:
    net = await FakeYarp().start()
    try:
        port = TextPort(NameClient("127.0.0.1", net.port), "/iSpeak", "/me/speech:o", RealClock(), Log())
        with pytest.raises(YarpError, match="YARP port /iSpeak is not registered"):
            await port.open()
    finally:
        await net.stop()


async def test_refused_commands_are_logged_and_the_queue_goes_on() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        gaze = await net.add_input("/gaze", reply=lambda line: "[nack]" if "999" in line else "[ack]")
        port = TextPort(NameClient("127.0.0.1", net.port), "/gaze", "/me/gaze:rpc", RealClock(), log)
        await port.open()
        assert await port.call("look ang (abs 999.0 0.0 5.0)") == [Vocab("nack")]
        assert await port.call("look ang (abs 1.0 0.0 5.0)") == [Vocab("ack")]
        refused = [kw for _, e, kw in log.events if e == "yarp_command_refused"]
        assert refused == [{"port": "/gaze", "command": "look ang (abs 999.0 0.0 5.0)", "reply": "[nack]"}]
        await port.close()
    finally:
        await net.stop()


async def test_audio_queue_keeps_every_packet_up_to_its_bound() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        mic = await net.add_output("/mic")
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/mic:i", "/mic", RealClock(), log, keep="all",
                         max_queue=5)
        await port.open()
        for i in range(8):
            await mic.write(vector_blocks([float(i)]))
        for _ in range(100):
            if port.received == 8:
                break
            await asyncio.sleep(0.01)
        got = [float(decode_vector((await port.next()).payload)[0]) for _ in range(5)]
        assert got == [3.0, 4.0, 5.0, 6.0, 7.0] and port.dropped == 3
        assert "yarp_queue_full" in log.names()
        await port.close()
    finally:
        await net.stop()


async def test_reconnection_backoff_runs_on_the_injected_clock() -> None:
    """On a fake clock the retry waits for fake time: the backoff is the runtime's, not the wall clock's."""
    from robot_runtime.clock import FakeClock

    net = await FakeYarp().start()
    log = Log()
    clock = FakeClock()
    try:
        await net.add_input("/face", reply=lambda line: "[ok]")
        port = TextPort(NameClient("127.0.0.1", net.port), "/face", "/me/face:o", clock, log, reply_timeout=0.5,
                        backoff=(0.25, 1.0))
        await port.open()
        await net.ports["/face"].stop()
        fut = port.send("set mou hap")
        for _ in range(100):
            if "yarp_connection_lost" in log.names():
                break
            await asyncio.sleep(0.01)
        face2 = await net.add_input("/face", reply=lambda line: "[ok]")
        await asyncio.sleep(0.2)  # real time passes, fake time does not: no retry yet
        assert not fut.done() and face2.lines == []
        assert [kw["retry_in_s"] for _, e, kw in log.events if e == "yarp_connection_lost"] == [0.25]
        await clock.advance(0.25)
        assert await asyncio.wait_for(fut, 2.0) == [Vocab("ok")] and face2.lines == ["set mou hap"]
        await port.close()
    finally:
        await net.stop()


async def test_a_restarted_source_is_found_again() -> None:
    """The camera module restarts: a new socket port, a new registration; the stream comes back by itself."""
    net = await FakeYarp().start()
    log = Log()
    try:
        cam = await net.add_output("/cam")
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/cam:i", "/cam", RealClock(), log,
                         backoff=(0.02, 0.05))
        await port.open()
        await cam.stop()
        await asyncio.sleep(0.1)  # retries fail meanwhile: /cam is not registered
        assert "yarp_reconnect_failed" in log.names()
        cam2 = await net.add_output("/cam")
        for _ in range(200):
            if cam2.readers:
                break
            await asyncio.sleep(0.01)
        await cam2.write(vector_blocks([2.0]))
        assert list(decode_vector((await asyncio.wait_for(port.next(), 2.0)).payload)) == [2.0]
        await port.close()
    finally:
        await net.stop()


async def test_a_port_that_never_replies_costs_one_timeout_then_gets_data_only() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        face = await net.add_input("/face", reply=None)  # a plain input port: reads, never answers
        port = TextPort(NameClient("127.0.0.1", net.port), "/face", "/me/face:o", RealClock(), log,
                        reply_timeout=0.2, replies_optional=True)
        await port.open()
        for cmd in ("set mou hap", "set leb sur", "set reb neu"):
            port.send(cmd)
        await asyncio.wait_for(port.flush(), 2.0)
        await face.wait_lines(3)
        assert bytes(face.raw[0]) == b"CONNECT /me/face:o\nd\nset mou hap\ndo\nset leb sur\ndo\nset reb neu\n"
        assert [e for e in log.names() if e == "yarp_no_reply"] == ["yarp_no_reply"]
        await port.close()
    finally:
        await net.stop()


async def test_closing_with_the_robot_gone_is_bounded() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        await net.add_input("/face", reply=lambda line: "[ok]")
        port = TextPort(NameClient("127.0.0.1", net.port), "/face", "/me/face:o", RealClock(), log,
                        backoff=(0.02, 0.05))
        await port.open()
        await net.ports["/face"].stop()
        port.send("set mou hap")
        await asyncio.wait_for(port.close(flush_timeout=0.2), 1.0)
        assert [kw["count"] for _, e, kw in log.events if e == "yarp_unsent_commands"] == [1]
    finally:
        await net.stop()


async def test_an_unsupported_carrier_is_refused_and_logged() -> None:
    net = await FakeYarp().start()
    log = Log()
    try:
        await net.add_output("/cam")
        port = InputPort(NameClient("127.0.0.1", net.port), "/me/cam:i", "/cam", RealClock(), log)
        await port.open()
        contact = await NameClient("127.0.0.1", net.port).query("/me/cam:i")
        assert contact is not None
        r, w = await asyncio.open_connection(contact.host, contact.port)
        w.write(bytes([0x59, 0x41, 0x61, 0x1E, 0, 0, 0x52, 0x50]))  # udp: not supported
        assert await asyncio.wait_for(r.read(), 2.0) == b""  # closed without a header reply
        w.close()
        assert [kw["header"] for _, e, kw in log.events if e == "yarp_unsupported_carrier"] == ["5941611e00005250"]
        await port.close()
    finally:
        await net.stop()
