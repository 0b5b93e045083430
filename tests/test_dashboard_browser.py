"""The dashboard page in headless Chromium, driven by scripted bus messages built from a real photo.

The runtime (on a fake clock) runs in the test's event loop; Selenium's blocking calls go to a worker thread so the
loop keeps serving the page. The screenshot stays in the test's temp folder (pytest keeps the last runs).
"""

from __future__ import annotations

import asyncio
import contextlib
import shutil
import tempfile
import types
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from robot_runtime import Module, hookimpl
from robot_runtime import topics as T
from robot_runtime_plugins.dashboard import Panel, plugin

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")

pytestmark = [
    pytest.mark.skipif(not TESTDATA.is_dir(), reason=f"test data folder {TESTDATA} is absent"),
    pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER),
                       reason="headless browser tests need Debian packages chromium and chromium-driver"),
]
selenium = pytest.importorskip("selenium", reason="browser tests need selenium (pip install selenium)")
from selenium import webdriver  # noqa: E402
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

ATTACK = '<script>window.__pwned = 1</script><img src=x onerror="window.__pwned = 2"> hello <b>robot</b>'


# -- stand-ins for the pipeline's modules: only their declared topics matter here (the architecture view) -------------
def _stub(name: str, subs: tuple, pubs: tuple) -> type[Module]:
    return type(name.title(), (Module,), {"name": name, "subscribes": subs, "publishes": pubs})


STUBS = [
    _stub("vision", (T.FRAME,), (T.PERCEPTION, T.SPEAKER)),
    _stub("addressee", (T.PERCEPTION, T.SPEAKER, T.UTTERANCE_STARTED), (T.ESTIMATE,)),
    _stub("memory", (T.PERCEPTION, T.HEAD_STATE), (T.MEMORY,)),
    _stub("controller", (T.ESTIMATE, T.MEMORY, T.UTTERANCE_STARTED), (T.CONTROLLER, T.DECISION)),
]


class PipelineStandIn:
    """A test plugin: the stand-in modules, and a panel through the dashboard hook that shows the last transcript."""

    name = "pipeline-stand-in"

    @hookimpl
    def robot_runtime_modules(self) -> list[type[Module]]:
        return STUBS

    @hookimpl
    def robot_runtime_dashboard_panels(self) -> list[Panel]:
        return [Panel(
            id="last-words", title="Last words (a plugin panel)",
            html='<p data-role="text">nothing yet</p>',
            script="panel.on('transcript', (m) => { panel.q('[data-role=text]').textContent = m.text; });",
            topics=(T.TRANSCRIPT,),
        )]


# -- scripted messages from a real photo -------------------------------------------------------------------------------
def scene() -> dict[str, Any]:
    bgr = cv2.imread(str(TESTDATA / "images" / "face_recognition_two_people.jpg"))
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    cascade = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    found = cascade.detectMultiScale(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), 1.1, 5, minSize=(60, 60))
    assert len(found) >= 2, "the Haar cascade should find both faces of the test photo"
    faces = sorted((tuple(map(int, f)) for f in found), key=lambda f: f[0])[:2]
    h, w = rgb.shape[:2]
    people = []
    for tid, (x, y, fw, fh) in enumerate(faces, start=1):
        crop = cv2.resize(rgb[y:y + fh, x:x + fw], (50, 50), interpolation=cv2.INTER_LINEAR)
        cx, cy = x + fw / 2, y + fh / 2
        # a plausible upright body under the face, in the pose format (x, y in [-1, 1], confidence)
        joints = [(0, 0), (0, 1.3), (-1, 1.4), (-1.4, 2.6), (-1.5, 3.7), (1, 1.4), (1.4, 2.6), (1.5, 3.7),
                  (-0.6, 3.8), (-0.6, 5.2), (-0.6, 6.6), (0.6, 3.8), (0.6, 5.2), (0.6, 6.6),
                  (-0.25, -0.2), (0.25, -0.2), (-0.5, -0.05), (0.5, -0.05)]
        pose = np.array([[(cx + jx * fw * 0.5) / w * 2 - 1, (cy + jy * fh * 0.5) / h * 2 - 1, 0.9] for jx, jy in joints])
        people.append(T.Person(tid, T.Box(x, y, x + fw, y + fh, 0.9), pose=pose.reshape(-1), crop=crop))
    yy, xx = np.mgrid[0:50, 0:50]
    saliency = np.exp(-((xx - 18) ** 2 + (yy - 20) ** 2) / 60.0) + 0.6 * np.exp(-((xx - 33) ** 2 + (yy - 20) ** 2) / 60.0)
    return {"image": rgb, "people": tuple(people), "saliency": saliency.astype(np.float32)}


def chrome(profile: str) -> Any:
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1400,1300"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def page_errors(driver: Any) -> list[str]:
    """Script errors and refused loads (a Content-Security-Policy violation shows up here too)."""
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


async def in_thread(fn: Any, *args: Any) -> Any:
    return await asyncio.to_thread(fn, *args)


async def wait_js(driver: Any, script: str, timeout: float = 20.0) -> Any:
    """Poll a JS expression until truthy (real time: the browser is outside the fake clock)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while True:
        value = await in_thread(driver.execute_script, "return " + script)
        if value:
            return value
        if loop.time() > end:
            raise AssertionError(f"page never satisfied: {script}")
        await asyncio.sleep(0.1)


CANVAS_STATS = """
const c = arguments[0]; let ctx, w, h;
if (c.tagName === 'IMG') { const k = document.createElement('canvas'); k.width = w = c.naturalWidth; k.height = h = c.naturalHeight;
  ctx = k.getContext('2d'); ctx.drawImage(c, 0, 0); } else { ctx = c.getContext('2d'); w = c.width; h = c.height; }
const d = ctx.getImageData(0, 0, w, h).data; let s = 0, s2 = 0, n = 0;
for (let i = 0; i < d.length; i += 16) { const v = (d[i] + d[i + 1] + d[i + 2]) / 3; s += v; s2 += v * v; n++; }
const m = s / n; return {w: w, h: h, mean: m, std: Math.sqrt(Math.max(0, s2 / n - m * m))};
"""


async def test_the_five_explanations_render_in_chromium(make_runtime, tmp_path):
    sc = scene()
    people = sc["people"]
    img = sc["image"]
    ex = T.Explanation(sentence="Based on the end of the utterance, the addressee is on the left (87 %).", cue="end",
                       saliency=sc["saliency"], modality_weights=np.tile([0.7, 0.3], (10, 1)), crop=people[0].crop)
    async with make_runtime([plugin, PipelineStandIn()], config={"dashboard": {"port": 0}}) as h:
        d = h.module("dashboard")
        await h.publish(T.UTTERANCE_STARTED, T.UtteranceStarted(utterance_id=3, onset=0.0))
        await h.publish(T.SPEAKER, T.Speaker(utterance_id=3, track_id=1, reason="test"))
        await h.publish(T.TRANSCRIPT, T.Transcript(utterance_id=3, onset=0.0, end=2.0, text=ATTACK))
        await h.publish(T.ESTIMATE, T.Estimate(utterance_id=3, final=True, probs=(0.03, 0.87, 0.10), n_frames=10,
                                               estimator="xae", explanation=ex))
        await h.publish(T.MEMORY, T.MemoryState(people=(
            T.Remembered(1, 25.0, 0.0, "left", 0.0, "speaker"), T.Remembered(2, -20.0, 0.0, "right", 0.0, "addressee"),
            T.Remembered(5, 2.0, 0.0, "front", 0.0, "listener", in_view=False))))
        await h.publish(T.CONTROLLER, T.ControllerState(state="estimating", active_modules=("vision", "addressee")))
        await h.publish(T.DECISION, T.Decision(utterance_id=3, estimated="LEFT", addressee="LEFT", action="turn",
                                               reason="someone is on the left"))

        async def camera() -> None:  # a 12.5 Hz camera with a tracker behind it, on the fake clock
            i = 0
            while True:
                await h.bus.publish(T.FRAME, T.Frame(index=i, frame_time=i * 0.08, image=img))
                await h.bus.publish(T.PERCEPTION, T.Perception(
                    frame_index=i, frame_time=i * 0.08, image_size=(img.shape[1], img.shape[0]),
                    faces=tuple(p.box for p in people), people=people))
                await h.advance(0.08)
                await asyncio.sleep(0.03)
                i += 1

        cam_task = asyncio.create_task(camera())
        profile = tempfile.mkdtemp(prefix="dash-chromium-")
        driver = await in_thread(chrome, profile)
        try:
            await in_thread(driver.get, d.url)
            await wait_js(driver, "document.getElementById('conn').dataset.state === 'live'")
            # 1 camera with face boxes and ids
            await wait_js(driver, "+document.getElementById('camera').dataset.frames >= 3")
            cam = await in_thread(driver.find_element, By.ID, "camera")
            assert await in_thread(cam.get_attribute, "data-boxes") == "2"
            st = await in_thread(driver.execute_script, CANVAS_STATS, cam)
            assert st["w"] == 960 and st["std"] > 20, st  # downscaled to max_width, a real picture
            b = people[0].box
            s = 960 / img.shape[1]
            edge = await in_thread(driver.execute_script,
                                   "return Array.from(arguments[0].getContext('2d').getImageData(arguments[1], arguments[2], 1, 1).data)",
                                   cam, round(b.x1 * s), round((b.y1 + b.y2) / 2 * s))
            assert edge[1] > 150 and edge[0] < 120 and edge[2] < 160, edge  # the speaker's box is drawn green
            # 2 attention map
            att = await in_thread(driver.find_element, By.ID, "attention")
            await wait_js(driver, "document.getElementById('attention').naturalWidth === 200")
            st = await in_thread(driver.execute_script, CANVAS_STATS, att)
            assert st["std"] > 20, st
            cap = await in_thread(lambda: driver.find_element(By.ID, "attention-caption").text)
            assert "LEFT 87 %" in cap and "end" in cap
            # 3 spatial memory, coloured by role
            chips = await in_thread(driver.execute_script, """return Array.from(document.querySelectorAll('.bin')).map(
                b => [b.id, Array.from(b.querySelectorAll('.person')).map(p => [p.textContent, p.dataset.role,
                getComputedStyle(p).backgroundColor, p.classList.contains('gone')])])""")
            chips = dict(chips)
            assert [c[:2] for c in chips["bin-left"]] == [["#1", "speaker"]]
            assert [c[:2] for c in chips["bin-right"]] == [["#2", "addressee"]]
            assert [(c[0], c[3]) for c in chips["bin-front"]] == [("#5", True)]
            assert chips["bin-left"][0][2] != chips["bin-right"][0][2] != chips["bin-front"][0][2]
            # 4 architecture, active modules lit
            await wait_js(driver, "document.querySelectorAll('#graph .node').length === 5")
            lit = await in_thread(driver.execute_script,
                                  "return Array.from(document.querySelectorAll('#graph .node.lit')).map(n => n.dataset.module)")
            assert sorted(lit) == ["addressee", "vision"]
            assert await in_thread(driver.execute_script, "return document.querySelectorAll('#graph .edge').length") == 4
            # 5 face and pose sized by their weights
            sizes = await in_thread(driver.execute_script, """const f = document.getElementById('input-face').getBoundingClientRect(),
                p = document.getElementById('input-pose').getBoundingClientRect(); return [f.width, p.width]""")
            assert sizes[0] / sizes[1] == pytest.approx(0.7 / 0.3, rel=0.03), sizes
            await wait_js(driver, "+document.getElementById('input-pose').dataset.joints === 18")
            st = await in_thread(driver.execute_script, CANVAS_STATS, await in_thread(driver.find_element, By.ID, "input-pose"))
            assert st["std"] > 5, st
            face = await in_thread(driver.find_element, By.ID, "input-face")
            assert (await in_thread(driver.execute_script, CANVAS_STATS, face))["std"] > 10
            wtext = await in_thread(lambda: driver.find_element(By.ID, "w-face").text + " / " + driver.find_element(By.ID, "w-pose").text)
            assert wtext == "face 70 % / pose 30 %"
            # the running log shows a hostile transcript as text
            log = await in_thread(lambda: [li.text for li in driver.find_elements(By.CSS_SELECTOR, "#log li")])
            assert any("<script>window.__pwned = 1</script>" in t and "<b>robot</b>" in t for t in log), log
            assert any("Based on the end of the utterance" in t for t in log)
            assert any("addressee LEFT, turn" in t for t in log)
            assert await in_thread(driver.execute_script, "return window.__pwned === undefined")
            assert await in_thread(driver.execute_script, "return document.querySelectorAll('#log b, #log img, #log script').length") == 0
            # a plugin's panel, fed through the hook
            words = await in_thread(lambda: driver.find_element(By.CSS_SELECTOR, "#panel-last-words [data-role=text]").text)
            assert words == ATTACK
            # the operator's click reaches the bus
            await in_thread(lambda: driver.find_element(By.CSS_SELECTOR, "button[data-addressee=RIGHT]").click())
            await wait_js(driver, "document.getElementById('operator-status').textContent.startsWith('logged RIGHT')")
            await h.settle()
            assert [(m.utterance_id, m.addressee) for m in h.recorder.of(T.OPERATOR_LABEL)] == [(3, "RIGHT")]
            # the screenshot artifact
            shot = tmp_path / "dashboard.png"
            assert await in_thread(driver.save_screenshot, str(shot))
            png = cv2.imread(str(shot))
            assert png is not None and png.shape[0] > 500 and png.std() > 25
            print(f"dashboard screenshot: {shot}")
            assert await in_thread(page_errors, driver) == []
            # reconnect: the page comes back by itself when the socket drops, with the same log (not twice)
            n_log = len(log) + 1  # and the operator's line
            for ws in list(d.server.sockets):
                await ws.close()
            await wait_js(driver, "document.getElementById('conn').dataset.state === 'reconnecting'", 5)
            frames_before = int(await in_thread(cam.get_attribute, "data-frames"))
            await wait_js(driver, "document.getElementById('conn').dataset.state === 'live'", 10)
            await wait_js(driver, f"+document.getElementById('camera').dataset.frames > {frames_before + 2}", 10)
            assert await in_thread(driver.execute_script, "return document.querySelectorAll('#log li').length") == n_log
        finally:
            cam_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await cam_task
            await in_thread(driver.quit)
            shutil.rmtree(profile, ignore_errors=True)


# -- the whole pipeline on the demo source, on the real clock ----------------------------------------------------------
PIPELINE = ("vision", "hearing", "addressee", "memory", "controller")


def demo_runtime() -> Any:
    from robot_runtime import config as cfg
    from robot_runtime.app import build_runtime
    from robot_runtime.plugins import PluginError

    names = [f"robot_runtime_plugins.{p}.plugin" for p in PIPELINE]
    config = cfg.load(data={"runtime": {"plugins": names, "clock": "real", "source": "demo", "dashboard": "off"},
                            "dashboard": {"port": 0},
                            # the packaged XAE checkpoint: its estimates carry an attention map and modality weights
                            "addressee": {"estimator": "xae"}})
    try:
        return build_runtime(config, extra=(plugin,), core=True)
    except (PluginError, ImportError) as e:
        pytest.skip(f"the demo pipeline does not load yet: {e}")


async def test_the_dashboard_on_the_demo_source(tmp_path):
    rt = demo_runtime()
    labels: list[T.OperatorLabel] = []
    estimates: list[T.Estimate] = []
    rt.bus.tap(lambda topic, m: labels.append(m) if topic is T.OPERATOR_LABEL else
               estimates.append(m) if topic is T.ESTIMATE else None)
    await rt.start()
    d = rt.runners["dashboard"].instance
    profile = tempfile.mkdtemp(prefix="dash-chromium-")
    driver = await in_thread(chrome, profile)
    try:
        await in_thread(driver.get, d.url)
        # camera with face boxes from the real detector and tracker
        await wait_js(driver, "+document.getElementById('camera').dataset.boxes >= 1", 40)
        cam = await in_thread(driver.find_element, By.ID, "camera")
        assert (await in_thread(driver.execute_script, CANVAS_STATS, cam))["std"] > 20
        # the memory fills with the scene's three people, the controller lights modules
        await wait_js(driver, "document.querySelectorAll('.bin .person').length >= 2", 30)
        await wait_js(driver, "+document.getElementById('graph').dataset.lit >= 2", 30)
        graph_nodes = await in_thread(driver.execute_script,
                                      "return Array.from(document.querySelectorAll('#graph .node')).map(n => n.dataset.module)")
        assert {"hardware", "perception", "addressee", "memory", "controller", "dashboard"} <= set(graph_nodes)
        # an estimate of the first utterance reaches the attention and input panels
        await wait_js(driver, "document.getElementById('inputs-caption').textContent.startsWith('utterance')", 40)
        est = estimates[-1]
        assert est.estimator == "xae" and est.explanation.saliency is not None
        await wait_js(driver, "document.getElementById('attention').naturalWidth === 200", 10)
        att = await in_thread(driver.find_element, By.ID, "attention")
        assert (await in_thread(driver.execute_script, CANVAS_STATS, att))["std"] > 10  # a real attention map
        assert est.explanation.modality_weights is not None
        assert "%" in await in_thread(lambda: driver.find_element(By.ID, "w-face").text)  # the face / pose weights
        await wait_js(driver, "+document.getElementById('input-pose').dataset.joints >= 5", 10)  # the speaker's real pose
        face = await in_thread(driver.find_element, By.ID, "input-face")
        assert (await in_thread(driver.execute_script, CANVAS_STATS, face))["std"] > 10  # the speaker's real face crop
        # a hostile transcript on the live bus is shown as text
        await rt.bus.publish(T.TRANSCRIPT, T.Transcript(utterance_id=99, onset=0.0, end=0.1, text=ATTACK))
        await wait_js(driver, "Array.from(document.querySelectorAll('#log li')).some(li => li.textContent.includes('<script>window.__pwned'))", 10)
        assert await in_thread(driver.execute_script, "return window.__pwned === undefined")
        await in_thread(lambda: driver.find_element(By.CSS_SELECTOR, "button[data-addressee=LEFT]").click())
        await wait_js(driver, "document.getElementById('operator-status').textContent.startsWith('logged LEFT')", 10)
        assert [m.addressee for m in labels] == ["LEFT"]
        shot = tmp_path / "dashboard-demo.png"
        assert await in_thread(driver.save_screenshot, str(shot))
        png = cv2.imread(str(shot))
        assert png is not None and png.std() > 25
        print(f"dashboard screenshot (demo source): {shot}; estimator {est.estimator}")
    finally:
        await in_thread(driver.quit)
        shutil.rmtree(profile, ignore_errors=True)
        await rt.shutdown()
