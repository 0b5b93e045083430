"""What the robot answers: a chat model with a scene prompt and a short history, or a template without one."""

from __future__ import annotations

from collections import deque
from typing import Protocol

from .client import ChatClient, ChatError

NO_WORDS = "Sorry, I did not catch that. Could you say it again?"


class Responder(Protocol):
    async def reply(self, text: str | None) -> str: ...

    async def close(self) -> None: ...


class TemplateResponder:
    """No language model: say what was heard, so the loop can be tried without a server."""

    def __init__(self, template: str = "I heard you say: {text}") -> None:
        self.template = template

    async def reply(self, text: str | None) -> str:
        return self.template.replace("{text}", text) if text else NO_WORDS

    async def close(self) -> None:
        pass


class ChatResponder:
    """A chat model behind an OpenAI-compatible endpoint. Errors and timeouts give ``fallback``, never raise."""

    def __init__(self, client: ChatClient, system_prompt: str, history_turns: int = 4,
                 fallback: str = "Sorry, I cannot answer that right now.", log: object | None = None) -> None:
        self.client = client
        self.system_prompt = system_prompt
        self.history: deque[tuple[str, str]] = deque(maxlen=max(0, history_turns) or None)
        self._keep = history_turns > 0
        self.fallback = fallback
        self.log = log
        self.last_error: str | None = None

    def messages(self, text: str) -> list[dict[str, str]]:
        msgs = [{"role": "system", "content": self.system_prompt}]
        for user, robot in self.history:
            msgs += [{"role": "user", "content": user}, {"role": "assistant", "content": robot}]
        msgs.append({"role": "user", "content": text})
        return msgs

    async def reply(self, text: str | None) -> str:
        if not text:
            return NO_WORDS
        try:
            answer = await self.client.complete(self.messages(text))
        except ChatError as e:
            self.last_error = str(e)
            if self.log is not None:
                self.log.warning("reply_fallback", error=str(e))  # type: ignore[attr-defined]
            return self.fallback
        if not answer:
            return self.fallback
        self.last_error = None
        if self._keep:
            self.history.append((text, answer))
        return answer

    async def close(self) -> None:
        await self.client.close()
