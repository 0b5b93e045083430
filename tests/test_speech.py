"""Speech generation against a real HTTP server on 127.0.0.1 speaking the OpenAI chat-completions protocol:
answers, history, scene prompts, a slow server (timeout -> fallback), HTTP 500 and malformed JSON; the template
responder; and the paper's LLM-only addressee baseline."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time

import pytest
from aiohttp import web

from robot_runtime.topics import DECISION, SAY, TRANSCRIPT, Decision, Transcript
from robot_runtime_plugins.speech import plugin as speech_plugin
from robot_runtime_plugins.speech.client import ChatClient, ChatError, completions_url
from robot_runtime_plugins.speech.llm_addressee import NOT_ROBOT, ROBOT, LLMAddressee, parse_answer
from robot_runtime_plugins.speech.prompts import ADDRESSEE_PROMPT, SCENES

FALLBACK = "Sorry, I cannot answer that right now."


class ChatServer:
    """A tiny OpenAI-compatible server. ``mode``: ok | slow | error | malformed | nochoices | addressee."""

    def __init__(self, mode: str = "ok") -> None:
        self.mode = mode
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        self.release = asyncio.Event()

    async def handle(self, request: web.Request) -> web.StreamResponse:
        body = await request.json()
        self.requests.append(body)
        self.headers.append(dict(request.headers))
        last = body["messages"][-1]["content"]
        if self.mode == "slow":
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.release.wait(), 5.0)
        if self.mode == "error":
            return web.Response(status=500, text="internal error")
        if self.mode == "malformed":
            return web.Response(status=200, text="{not json", content_type="application/json")
        if self.mode == "nochoices":
            return web.json_response({"object": "chat.completion", "choices": []})
        if self.mode == "addressee":
            answer = ("Addressee: [Myself, the ROBOT]" if "icub" in last.lower()
                      else "Addressee: [Another person, NOT THE ROBOT]")
        else:
            answer = f"You said: {last.splitlines()[-1]} ({len(body['messages'])} messages)"
        return web.json_response({
            "id": "cmpl-1", "object": "chat.completion", "model": body.get("model"),
            "choices": [{"index": 0, "message": {"role": "assistant", "content": answer}, "finish_reason": "stop"}],
        })

    @contextlib.asynccontextmanager
    async def running(self):
        app = web.Application()
        app.router.add_post("/v1/chat/completions", self.handle)
        runner = web.AppRunner(app, shutdown_timeout=0.5)
        await runner.setup()
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        port = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        try:
            yield f"http://127.0.0.1:{port}/v1"
        finally:
            self.release.set()
            await runner.cleanup()


async def ask(h, uid: int, text: str | None, action: str = "reply") -> None:
    if text is not None:
        await h.publish(TRANSCRIPT, Transcript(utterance_id=uid, onset=0.0, end=1.0, text=text))
    await h.publish(DECISION, Decision(utterance_id=uid, estimated="ROBOT", addressee="ROBOT", action=action))


def test_completions_url():
    assert completions_url("http://h:8080/v1") == "http://h:8080/v1/chat/completions"
    assert completions_url("http://h/v1/chat/completions/") == "http://h/v1/chat/completions"
    with pytest.raises(ValueError, match="endpoint"):
        ChatClient("localhost:8080", "m")


async def test_client_speaks_the_protocol(monkeypatch):
    server = ChatServer()
    async with server.running() as url:
        client = ChatClient(url, "tiny", api_key="sk-test", timeout_s=5, temperature=0.2, max_tokens=50)
        text = await client.complete([{"role": "user", "content": "hello"}])
        await client.close()
    assert text == "You said: hello (1 messages)"
    body = server.requests[0]
    assert body["model"] == "tiny" and body["temperature"] == 0.2 and body["max_tokens"] == 50
    assert body["messages"] == [{"role": "user", "content": "hello"}]
    assert server.headers[0]["Authorization"] == "Bearer sk-test"


async def test_replies_with_the_scene_prompt_and_history(make_runtime, monkeypatch):
    monkeypatch.setenv("TEST_LLM_KEY", "sk-abc")
    server = ChatServer()
    async with server.running() as url:
        cfg = {"speech": {"endpoint": url, "scene": "restaurant", "history": 1, "api_key_env": "TEST_LLM_KEY"}}
        async with make_runtime([speech_plugin], config=cfg) as h:
            for uid, text in enumerate(["a table for two", "the menu please", "and water"], start=1):
                await ask(h, uid, text)
            says = h.recorder.of(SAY)
    assert [(s.kind, s.utterance_id) for s in says] == [("reply", 1), ("reply", 2), ("reply", 3)]
    assert says[0].text == "You said: a table for two (2 messages)"
    first, second, third = server.requests
    assert first["messages"][0] == {"role": "system", "content": SCENES["restaurant"]}
    assert "waiter for a restaurant" in SCENES["restaurant"]
    # history of one exchange: system, previous user + assistant, the new user message
    assert [m["role"] for m in third["messages"]] == ["system", "user", "assistant", "user"]
    assert third["messages"][1]["content"] == "the menu please"
    assert third["messages"][2]["content"] == says[1].text
    assert server.headers[0]["Authorization"] == "Bearer sk-abc"


async def test_slow_server_times_out_to_the_fallback_reply(make_runtime):
    server = ChatServer("slow")
    async with server.running() as url:
        async with make_runtime([speech_plugin], config={"speech": {"endpoint": url, "timeout_s": 0.3}}) as h:
            t0 = time.perf_counter()
            await ask(h, 1, "are you there")
            wall = time.perf_counter() - t0
            clock_t = h.clock.now()
            [say] = h.recorder.of(SAY)
    assert say.text == FALLBACK and say.kind == "reply"
    assert 0.25 < wall < 2.0  # the wall-time limit, not the server's 5 s
    assert clock_t == 0.0  # the fake clock stood still while the network was waited on


@pytest.mark.parametrize("mode", ["error", "malformed", "nochoices"])
async def test_server_errors_give_the_fallback_reply(make_runtime, mode):
    server = ChatServer(mode)
    async with server.running() as url:
        async with make_runtime([speech_plugin], config={"speech": {"endpoint": url}}) as h:
            await ask(h, 1, "hello")
            await ask(h, 2, "hello again")
            assert [s.text for s in h.recorder.of(SAY)] == [FALLBACK, FALLBACK]
            responder = h.module("speech").responder
            assert responder.history == type(responder.history)()  # failures are not remembered
            expect = {"error": "HTTP 500", "malformed": "not a chat-completions answer",
                      "nochoices": "not a chat-completions answer"}[mode]
            assert expect in responder.last_error
    assert len(server.requests) == 2


async def test_unreachable_server_gives_the_fallback_reply(make_runtime):
    server = ChatServer()
    async with server.running() as url:
        pass  # closed again: the port now refuses connections
    async with make_runtime([speech_plugin], config={"speech": {"endpoint": url, "timeout_s": 2.0}}) as h:
        await ask(h, 1, "hello")
        assert [s.text for s in h.recorder.of(SAY)] == [FALLBACK]


async def test_template_responder_and_waiting_for_the_transcript(make_runtime):
    async with make_runtime([speech_plugin], config={"speech": {"transcript_wait_s": 2.0}}) as h:
        await ask(h, 1, "one two three")
        await ask(h, 2, None, action="turn")  # not addressed: no reply
        await ask(h, 3, None)  # the transcript comes later, within the wait
        await h.advance(1.0)
        await h.publish(TRANSCRIPT, Transcript(utterance_id=3, onset=0.0, end=1.0, text="late words"))
        await ask(h, 4, None)  # no transcript at all: after 2 s of clock, ask to repeat
        await h.advance(1.9)
        assert len(h.recorder.of(SAY)) == 2
        await h.advance(0.2)
        says = h.recorder.of(SAY)
    assert [s.text for s in says] == [
        "I heard you say: one two three", "I heard you say: late words",
        "Sorry, I did not catch that. Could you say it again?"]
    assert [s.utterance_id for s in says] == [1, 3, 4]


async def test_template_is_configurable(make_runtime):
    async with make_runtime([speech_plugin], config={"speech": {"template": "Got it: {text}!"}}) as h:
        await ask(h, 1, "a {brace}")
        assert [s.text for s in h.recorder.of(SAY)] == ["Got it: a {brace}!"]


async def test_bad_endpoint_fails_at_start_with_a_clear_message(make_runtime):
    async with make_runtime([speech_plugin], config={"speech": {"endpoint": "localhost:8080"}}) as h:
        assert h.status("speech") == "failed"
        assert "[speech]" in h.runtime.runners["speech"].last_error
        assert "http://" in h.runtime.runners["speech"].last_error


def test_parse_answer():
    assert parse_answer("Addressee: [Myself, the ROBOT]") == ROBOT
    assert parse_answer("Addressee: [Another person, NOT THE ROBOT]") == NOT_ROBOT
    assert parse_answer("addressee: myself") == ROBOT
    assert parse_answer("I cannot tell.") is None


async def test_llm_addressee_baseline_against_the_server():
    server = ChatServer("addressee")
    async with server.running() as url:
        est = LLMAddressee(ChatClient(url, "tiny", timeout_s=5))
        got = [await est.estimate(t, speaker="Anna") for t in ("iCub, where is the bakery?", "Mike, look at this")]
        await est.close()
        bad = LLMAddressee(ChatClient(url.replace("/v1", "/nowhere"), "tiny", timeout_s=5))
        with pytest.raises(ChatError, match="HTTP 404"):
            await bad.estimate("hello")
        await bad.close()
    assert got == [ROBOT, NOT_ROBOT]
    msgs = server.requests[0]["messages"]
    assert msgs[0] == {"role": "system", "content": ADDRESSEE_PROMPT}
    assert msgs[1]["content"] == "Speaker: Anna\nMessage: iCub, where is the bakery?"
    assert len(msgs) == 2  # no history, as in the paper's comparison
    assert json.dumps(server.requests[1]).count("Mike") == 1


@contextlib.contextmanager
def serving_in_a_thread(server: ChatServer):
    """The server on its own event loop in a thread, for commands that run their own loop."""
    import threading

    loop = asyncio.new_event_loop()
    ready = threading.Event()
    box: dict = {}

    async def main() -> None:
        box["stop"] = asyncio.Event()
        async with server.running() as url:
            box["url"] = url
            ready.set()
            await box["stop"].wait()

    th = threading.Thread(target=loop.run_until_complete, args=(main(),), daemon=True)
    th.start()
    assert ready.wait(10)
    try:
        yield box["url"]
    finally:
        loop.call_soon_threadsafe(box["stop"].set)
        th.join(10)
        loop.close()


def test_llm_addressee_command(capsys, tmp_path):
    import argparse

    from robot_runtime.errors import UserError
    from robot_runtime_plugins.speech import cli as speech_cli

    def args(*argv: str) -> argparse.Namespace:
        p = argparse.ArgumentParser()
        speech_cli.add_arguments(p)
        return p.parse_args(list(argv))

    lines = tmp_path / "sentences.txt"
    lines.write_text("Mike, look at this\n\n")
    with serving_in_a_thread(ChatServer("addressee")) as url:
        assert speech_cli.run(args("--endpoint", url, "iCub, help me", "--file", str(lines))) == 0
        with pytest.raises(UserError, match="HTTP 404"):
            speech_cli.run(args("--endpoint", url + "/wrong", "hello"))
    out = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert out == [{"text": "iCub, help me", "addressee": ROBOT}, {"text": "Mike, look at this", "addressee": NOT_ROBOT}]
    with pytest.raises(UserError, match="give sentences"):
        speech_cli.run(args("--endpoint", "http://127.0.0.1:9"))
    with pytest.raises(UserError, match="--endpoint"):
        speech_cli.run(args("--endpoint", "127.0.0.1:9", "hi"))
    with pytest.raises(UserError, match="cannot read"):
        speech_cli.run(args("--endpoint", "http://127.0.0.1:9", "--file", str(tmp_path / "missing.txt")))


@pytest.mark.parametrize("value", ["inf", "nan", "0", "-1", "soon"])
def test_llm_addressee_timeout_must_be_finite_and_positive(value, capsys):
    from robot_runtime.cli import main

    with pytest.raises(SystemExit) as e:
        main(["llm-addressee", "--endpoint", "http://127.0.0.1:9", f"--timeout={value}", "hi"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"argument --timeout: expected a finite number of seconds > 0, got {value!r}" in err
