"""The ``speech`` module: when a decision says the robot was addressed, answer the utterance's transcript.

It waits for the transcript on the clock (``transcript_wait_s``; without one it asks to repeat), asks the responder,
and publishes SAY(kind="reply"). Requests to the endpoint run under ``clock.hold()``, so a fake clock stands still
while the network is waited on; their timeout is wall time.
"""

from __future__ import annotations

import asyncio
import os
from dataclasses import dataclass

from robot_runtime.clock import wait_for
from robot_runtime.config import setting
from robot_runtime.module import Module, ModuleError
from robot_runtime.topics import DECISION, SAY, TRANSCRIPT, Decision, Say, Transcript

from .client import ChatClient
from .prompts import SCENES
from .responder import ChatResponder, Responder, TemplateResponder


@dataclass(frozen=True)
class SpeechConfig:
    endpoint: str = setting("", help="OpenAI-compatible base URL, e.g. http://127.0.0.1:8080/v1; empty: template replies")
    model: str = setting("default", help="model name sent to the endpoint")
    api_key_env: str = setting("OPENAI_API_KEY", help="environment variable holding the API key (unset: no key)")
    timeout_s: float = setting(10.0, min=0.1, max=300.0, help="wall-time limit of one request")
    scene: str = setting("mall", choices=tuple(SCENES), help="the paper's scene prompt (appendix C)")
    system_prompt: str = setting("", help="a prompt of your own instead of the scene's")
    history: int = setting(4, min=0, max=50, help="previous exchanges sent with each request")
    temperature: float = setting(0.7, min=0.0, max=2.0)
    max_tokens: int = setting(120, min=1, max=4096)
    transcript_wait_s: float = setting(8.0, min=0.0, help="how long to wait for the utterance's transcript")
    template: str = setting("I heard you say: {text}", help="the reply without an endpoint; {text} is the transcript")
    fallback_reply: str = setting("Sorry, I cannot answer that right now.", help="said when the endpoint fails")


class SpeechModule(Module):
    name = "speech"
    Config = SpeechConfig
    publishes = (SAY,)
    subscribes = (DECISION, TRANSCRIPT)

    async def start(self) -> None:
        c: SpeechConfig = self.config
        self.responder: Responder
        if c.endpoint:
            try:
                client = ChatClient(c.endpoint, c.model, api_key=os.environ.get(c.api_key_env) or None,
                                    timeout_s=c.timeout_s, temperature=c.temperature, max_tokens=c.max_tokens)
            except ValueError as e:
                raise ModuleError(f"[speech] {e}") from None
            self.responder = ChatResponder(client, c.system_prompt or SCENES[c.scene], c.history, c.fallback_reply,
                                           log=self.ctx.log)
        else:
            self.responder = TemplateResponder(c.template)
        self._texts: dict[int, str] = {}
        self._waiting: dict[int, asyncio.Future[str]] = {}
        self.ctx.subscribe(TRANSCRIPT, self._on_transcript)
        self.ctx.subscribe(DECISION, self._on_decision)

    async def stop(self) -> None:
        responder = getattr(self, "responder", None)  # absent when start failed
        if responder is not None:
            await responder.close()

    def _on_transcript(self, msg: Transcript) -> None:
        self._texts[msg.utterance_id] = msg.text
        for old in sorted(self._texts)[:-16]:
            del self._texts[old]
        fut = self._waiting.pop(msg.utterance_id, None)
        if fut is not None and not fut.done():
            fut.set_result(msg.text)

    async def transcript(self, uid: int) -> str | None:
        if uid in self._texts:
            return self._texts[uid]
        fut = self._waiting.setdefault(uid, asyncio.get_running_loop().create_future())
        try:
            return await wait_for(self.ctx.clock, asyncio.shield(fut), self.config.transcript_wait_s)
        except TimeoutError:
            self.ctx.log.warning("no_transcript", utterance=uid, waited_s=self.config.transcript_wait_s)
            return None
        finally:
            self._waiting.pop(uid, None)

    async def _on_decision(self, msg: Decision) -> None:
        if msg.action != "reply":
            return
        text = await self.transcript(msg.utterance_id)
        for _ in range(3):  # yields, not time: let the actions module say this decision's explanation first
            await self.ctx.clock.sleep(0)
        async with self.ctx.clock.hold():
            answer = await self.responder.reply(text)
        self.ctx.log.info("reply", utterance=msg.utterance_id, heard=text, answer=answer)
        await self.ctx.publish(SAY, Say(text=answer, utterance_id=msg.utterance_id, kind="reply"))
