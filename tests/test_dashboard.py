"""The dashboard without a browser: encoding, fan-out, graph, panels, the HTTP endpoints and the module on a fake clock."""

from __future__ import annotations

import asyncio
import base64
import json
import types
from pathlib import Path

import aiohttp
import cv2
import numpy as np
import pluggy
import pytest

from robot_runtime import Module, hookimpl
from robot_runtime import topics as T
from robot_runtime.hookspec import PROJECT
from robot_runtime_plugins.dashboard import Panel, PanelError, collect_panels, encode, plugin
from robot_runtime_plugins.dashboard.graph import graph_of
from robot_runtime_plugins.dashboard.hub import Hub
from robot_runtime_plugins.dashboard.server import is_loopback

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
needs_data = pytest.mark.skipif(not TESTDATA.is_dir(), reason=f"test data folder {TESTDATA} is absent")


def real_image() -> np.ndarray:
    bgr = cv2.imread(str(TESTDATA / "images" / "face_recognition_two_people.jpg"))
    assert bgr is not None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_data_url(url: str) -> np.ndarray:
    assert url.startswith("data:image/jpeg;base64,")
    buf = np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    assert img is not None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


# -- encoding ------------------------------------------------------------------------------------------------------
@needs_data
def test_jpeg_round_trip_keeps_the_picture_and_downscales():
    img = real_image()
    url, w, h = encode.jpeg_data_url(img, quality=85, max_width=560)
    assert (w, h) == (560, round(661 * 560 / 1126))
    back = decode_data_url(url)
    assert back.shape == (h, w, 3)
    ref = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(back.astype(float) - ref).mean() < 6  # same picture, colours in RGB order (not swapped)


def test_jpeg_rejects_a_non_image():
    with pytest.raises(ValueError, match="uint8 RGB"):
        encode.jpeg_data_url(np.zeros((10, 10), np.float32))


def test_attention_overlay_is_hot_where_the_map_is_high():
    crop = np.full((50, 50, 3), 128, np.uint8)
    sal = np.zeros((50, 50), np.float32)
    sal[5:15, 30:45] = 1.0  # top right
    out = encode.attention_overlay(crop, sal, size=200)
    assert out.shape == (200, 200, 3)
    hot, cold = out[40, 150], out[170, 40]
    assert hot[0] > hot[2] + 60  # jet: red where high
    assert cold[2] > cold[0] + 60  # blue where low


def test_modality_weights_are_the_mean_over_frames():
    ex = T.Explanation(sentence="", modality_weights=np.array([[0.8, 0.2], [0.6, 0.4]]))
    assert encode.modality_weights(ex) == pytest.approx((0.7, 0.3))
    assert encode.modality_weights(T.Explanation(sentence="")) is None


def test_jsonable_keeps_small_arrays_and_summarises_big_ones():
    msg = T.Perception(frame_index=3, frame_time=0.1, image_size=(640, 480), faces=(T.Box(1, 2, 3, 4),),
                       people=(T.Person(1, T.Box(1, 2, 3, 4), pose=np.zeros(54), crop=np.zeros((50, 50, 3), np.uint8)),))
    data = json.loads(encode.dumps(encode.jsonable(msg)))
    assert data["faces"][0]["x2"] == 3
    assert data["people"][0]["pose"] == [0.0] * 54
    assert data["people"][0]["crop"] == {"shape": [50, 50, 3], "dtype": "uint8"}
    assert json.loads(encode.dumps(encode.jsonable(float("nan")))) is None


# -- fan-out -------------------------------------------------------------------------------------------------------
async def test_hub_keeps_only_the_newest_per_slot_and_bounds_the_log():
    hub = Hub(log_size=10)
    sent: list[str] = []
    gate = asyncio.Event()

    async def send(text: str) -> None:
        await gate.wait()  # a page that does not read until the gate opens
        sent.append(text)

    c = hub.attach(send)
    task = asyncio.create_task(c.run())
    await asyncio.sleep(0)
    for i in range(1000):
        hub.publish("frame", f"f{i}")
        hub.log(f"l{i}")
    assert c.pending <= 1 + 10  # one frame slot, ten log lines: nothing else is held for this page
    gate.set()
    for _ in range(50):
        await asyncio.sleep(0)
    task.cancel()
    frames = [s for s in sent if s.startswith("f")]
    assert frames[-1] == "f999" and len(frames) <= 2  # the one in flight and the newest
    logs = [s for s in sent if s.startswith("l")]
    assert logs[-10:] == [f"l{i}" for i in range(990, 1000)]
    assert c.stats.replaced >= 997 and c.stats.log_dropped >= 989


def test_a_new_page_gets_the_history_then_the_current_views():
    hub = Hub(log_size=3)
    for i in range(5):
        hub.log(f"l{i}")
    hub.publish("memory", "m-old")
    hub.publish("memory", "m-new")
    got: list[str] = []

    async def send(text: str) -> None:
        got.append(text)
        if len(got) == 4:
            c.close()

    async def go() -> None:
        await c.run()

    c = hub.attach(send)
    asyncio.run(go())
    assert got == ["l2", "l3", "l4", "m-new"]


# -- graph and panels ----------------------------------------------------------------------------------------------
class Cam(Module):
    name = "camera"
    publishes = (T.FRAME,)
    is_source = True


class Vision(Module):
    name = "vision"
    subscribes = (T.FRAME,)
    publishes = (T.PERCEPTION,)


class Estimator(Module):
    name = "addressee"
    subscribes = (T.PERCEPTION, T.UTTERANCE_STARTED)
    publishes = (T.ESTIMATE,)


def test_graph_links_publishers_to_subscribers_in_columns():
    g = graph_of([Estimator, Vision, Cam])
    cols = {n["id"]: n["col"] for n in g["nodes"]}
    assert cols == {"camera": 0, "vision": 1, "addressee": 2}
    assert g["edges"] == [{"source": "camera", "target": "vision", "topics": ["camera.frame"]},
                          {"source": "vision", "target": "addressee", "topics": ["perception"]}]


def _hook(*plugins: object) -> object:
    from robot_runtime import hookspec

    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(hookspec)
    for i, p in enumerate(plugins):
        pm.register(p, name=f"p{i}")
    return pm.hook


def _panel_plugin(*panels: object) -> object:
    ns = types.SimpleNamespace()

    @hookimpl
    def robot_runtime_dashboard_panels():
        return list(panels)

    ns.robot_runtime_dashboard_panels = robot_runtime_dashboard_panels
    return ns


def test_collect_panels_from_the_hook():
    a = Panel("battery", "Battery", "<b data-role=v></b>", "", ("transcript",))
    b = Panel("extra", "Extra")
    assert collect_panels(_hook(_panel_plugin(a), _panel_plugin(b), types.SimpleNamespace())) in ([a, b], [b, a])
    assert a.topics == (T.TRANSCRIPT,)  # names of standard topics become Topic objects
    with pytest.raises(PanelError, match="offered twice"):
        collect_panels(_hook(_panel_plugin(a), _panel_plugin(a)))
    with pytest.raises(PanelError, match="expected a dashboard Panel"):
        collect_panels(_hook(_panel_plugin("not a panel")))


@pytest.mark.parametrize("bad", ["Camera", "x y", "", "camera", "a" * 41])
def test_panel_ids_are_checked(bad):
    with pytest.raises(PanelError):
        Panel(bad, "t")


def test_panel_topics_must_be_known():
    with pytest.raises(PanelError, match="not a standard topic"):
        Panel("p", "t", topics=("no.such.topic",))


def test_loopback_detection():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")


# -- the module on a fake clock ------------------------------------------------------------------------------------
async def _drain(ws: aiohttp.ClientWebSocketResponse, timeout: float = 0.2) -> list[dict]:
    out = []
    while True:
        try:
            m = await ws.receive(timeout=timeout)
        except TimeoutError:
            return out
        if m.type != aiohttp.WSMsgType.TEXT:
            return out
        out.append(json.loads(m.data))


async def test_pages_get_frames_at_most_max_fps_and_newest(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0, "max_fps": 10}}) as h:
        d = h.module("dashboard")
        img = np.zeros((120, 160, 3), np.uint8)
        async with aiohttp.ClientSession() as s, s.ws_connect(d.url + "ws") as ws:
            await _drain(ws)
            got = []
            for i in range(60):  # 60 frames in 1 s of clock time
                await h.publish(T.FRAME, T.Frame(index=i, frame_time=i / 60, image=img))
                await h.advance(1 / 60)
                got += [m for m in await _drain(ws, 0.01) if m["type"] == "frame"]
            await h.advance(0.2)
            got += [m for m in await _drain(ws) if m["type"] == "frame"]
        indexes = [m["index"] for m in got]
        assert 8 <= len(indexes) <= 12, indexes  # 10 fps, give or take the edges
        assert indexes == sorted(indexes) and indexes[-1] == 59  # in order, ending with the newest


async def test_a_page_that_reconnects_resumes_and_two_pages_see_the_same(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0}}) as h:
        d = h.module("dashboard")
        async with aiohttp.ClientSession() as s:
            a = await s.ws_connect(d.url + "ws")
            b = await s.ws_connect(d.url + "ws")
            await h.publish(T.TRANSCRIPT, T.Transcript(utterance_id=1, onset=0.0, end=1.0, text="hello robot"))
            await h.publish(T.MEMORY, T.MemoryState(people=(T.Remembered(4, 20.0, 0.0, "left", 0.0, "speaker"),)))
            for ws in (a, b):
                got = await _drain(ws)
                assert any(m.get("text") == "hello robot" for m in got)
                assert any(m["type"] == "memory" and m["people"][0]["track_id"] == 4 for m in got)
            await a.close()
            c = await s.ws_connect(d.url + "ws")  # the same page, back after a disconnect
            got = await _drain(c)
            kinds = [m["type"] for m in got]
            assert "graph" in kinds and "memory" in kinds
            assert [m["text"] for m in got if m.get("kind") == "transcript"] == ["hello robot"]
            await b.close()
            await c.close()


async def test_estimate_gives_attention_inputs_and_a_log_line(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0}}) as h:
        d = h.module("dashboard")
        crop = np.full((50, 50, 3), 100, np.uint8)
        sal = np.zeros((50, 50), np.float32)
        sal[20:30, 20:30] = 1
        ex = T.Explanation(sentence="Based on the end of the utterance, the addressee is on the left (87 %).",
                           cue="end", saliency=sal, modality_weights=np.tile([0.75, 0.25], (10, 1)), crop=crop)
        async with aiohttp.ClientSession() as s, s.ws_connect(d.url + "ws") as ws:
            await h.publish(T.ESTIMATE, T.Estimate(utterance_id=2, final=True, probs=(0.03, 0.87, 0.10), n_frames=10,
                                                   estimator="xae", explanation=ex))
            got = {m["type"]: m for m in await _drain(ws)}
        assert decode_data_url(got["attention"]["jpeg"]).shape == (200, 200, 3)
        assert got["inputs"]["weights"] == pytest.approx([0.75, 0.25])
        assert got["log"]["sentence"].startswith("Based on the end") and got["log"]["label"] == "LEFT"


async def test_operator_label_is_the_only_state_change(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0}}) as h:
        d = h.module("dashboard")
        await h.publish(T.UTTERANCE_STARTED, T.UtteranceStarted(utterance_id=7, onset=1.0))
        async with aiohttp.ClientSession() as s:
            r = await s.post(d.url + "api/label", json={"addressee": "RIGHT"})
            assert r.status == 200 and (await r.json())["utterance_id"] == 7
            r = await s.post(d.url + "api/label", json={"addressee": "LEFT", "utterance_id": 3})
            assert (await r.json())["utterance_id"] == 3
            for bad in ({"addressee": "SOMEONE"}, {"addressee": "LEFT", "utterance_id": "3"}, [1]):
                assert (await s.post(d.url + "api/label", json=bad)).status == 400
            assert (await s.post(d.url + "api/label", data="addressee=LEFT",
                                 headers={"Content-Type": "application/x-www-form-urlencoded"})).status == 415
            r = await s.post(d.url + "api/label", json={"addressee": "LEFT"}, headers={"Origin": "http://evil.example"})
            assert r.status == 403
            for path in ("", "ws", "api/label"):  # DNS rebinding: another name that resolves to 127.0.0.1
                r = await s.request("POST" if path == "api/label" else "GET", d.url + path,
                                    json={"addressee": "LEFT"}, headers={"Host": "evil.example:8765"})
                assert r.status == 403, path
            for path in ("", "ws", "panels.js", "static/app.js"):
                assert (await s.post(d.url + path, json={})).status in (405, 404)
            assert (await s.get(d.url + "api/label")).status == 405
            assert (await s.get(d.url + "static/../module.py")).status in (403, 404)
        await h.settle()
        labels = h.recorder.of(T.OPERATOR_LABEL)
        assert [(m.utterance_id, m.addressee) for m in labels] == [(7, "RIGHT"), (3, "LEFT")]


async def test_off_loopback_needs_the_token(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"host": "0.0.0.0", "port": 0}}) as h:
        d = h.module("dashboard")
        token = d.server.token
        assert len(token) >= 20 and f"?token={token}" in d.url
        base = f"http://127.0.0.1:{d.server.port}/"
        async with aiohttp.ClientSession() as s:
            assert (await s.get(base)).status == 401
            assert (await s.get(base + "?token=wrong")).status == 401
            assert (await s.post(base + "api/label", json={"addressee": "LEFT"})).status == 401
            with pytest.raises(aiohttp.WSServerHandshakeError):
                await s.ws_connect(base + "ws")
            assert (await s.get(base + f"?token={token}")).status == 200
            r = await s.post(base + "api/label", json={"addressee": "LEFT"}, headers={"X-Dashboard-Token": token})
            assert r.status == 200
            async with s.ws_connect(base + f"ws?token={token}") as ws:
                assert any(m["type"] == "graph" for m in await _drain(ws))


async def test_a_busy_port_is_a_clear_error(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0}}) as h:
        port = h.module("dashboard").server.port
        async with make_runtime([plugin], config={"dashboard": {"port": port}}) as h2:
            assert h2.status("dashboard") == "failed"
            assert f"127.0.0.1:{port}" in h2.runtime.runners["dashboard"].last_error


async def test_a_malformed_explanation_is_logged_not_fatal(make_runtime):
    async with make_runtime([plugin], config={"dashboard": {"port": 0}}) as h:
        d = h.module("dashboard")
        ex = T.Explanation(sentence="?", saliency=np.zeros((3, 4, 5)), crop=np.zeros((50, 50), np.float32))
        async with aiohttp.ClientSession() as s, s.ws_connect(d.url + "ws") as ws:
            await h.publish(T.ESTIMATE, T.Estimate(utterance_id=1, final=False, probs=(1.0, 0.0, 0.0), n_frames=1,
                                                   estimator="odd", explanation=ex))
            got = {m["type"]: m for m in await _drain(ws)}
        assert got["attention"]["jpeg"] is None and got["inputs"]["crop"] is None
        assert h.status("dashboard") == "running" and h.module("dashboard") is d
