"""A minimal client for the OpenAI chat-completions protocol (llama.cpp server, Ollama, vLLM, hosted APIs).

Every failure - timeout, refused connection, HTTP error, a body that is not the expected JSON - is one
:class:`ChatError` with a one-line message, so callers can fall back instead of hanging or crashing. The timeout is
wall time (aiohttp's ``ClientTimeout``): callers running on a fake clock wrap the call in ``clock.hold()``.
"""

from __future__ import annotations

import json
from typing import Any

import aiohttp


class ChatError(Exception):
    """The endpoint gave no usable answer."""


def completions_url(endpoint: str) -> str:
    """Accept a base URL (``http://host:8080/v1``) or the full ``.../chat/completions`` URL."""
    url = endpoint.rstrip("/")
    return url if url.endswith("/chat/completions") else url + "/chat/completions"


class ChatClient:
    def __init__(self, endpoint: str, model: str, *, api_key: str | None = None, timeout_s: float = 10.0,
                 temperature: float | None = None, max_tokens: int | None = None) -> None:
        if not endpoint.startswith(("http://", "https://")):
            raise ValueError(f"endpoint must be an http:// or https:// URL, got {endpoint!r}")
        self.url = completions_url(endpoint)
        self.model = model
        self.api_key = api_key
        self.timeout_s = timeout_s
        self.temperature = temperature
        self.max_tokens = max_tokens
        self._session: aiohttp.ClientSession | None = None

    async def complete(self, messages: list[dict[str, str]]) -> str:
        """The assistant's text for ``messages`` (``[{"role": ..., "content": ...}, ...]``)."""
        body: dict[str, Any] = {"model": self.model, "messages": messages, "stream": False}
        if self.temperature is not None:
            body["temperature"] = self.temperature
        if self.max_tokens is not None:
            body["max_tokens"] = self.max_tokens
        headers = {"Authorization": f"Bearer {self.api_key}"} if self.api_key else {}
        if self._session is None or self._session.closed:
            self._session = aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=self.timeout_s))
        try:
            async with self._session.post(self.url, json=body, headers=headers) as resp:
                raw = await resp.read()
                if resp.status != 200:
                    snippet = raw[:200].decode("utf-8", "replace").replace("\n", " ")
                    raise ChatError(f"{self.url}: HTTP {resp.status}: {snippet}")
        except TimeoutError:
            raise ChatError(f"{self.url}: no answer within {self.timeout_s:g} s") from None
        except aiohttp.ClientError as e:
            raise ChatError(f"{self.url}: {type(e).__name__}: {e}") from None
        try:
            data = json.loads(raw)
            text = data["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError):
            raise ChatError(f"{self.url}: not a chat-completions answer: {raw[:120]!r}") from None
        if not isinstance(text, str):
            raise ChatError(f"{self.url}: message content is not text")
        return text.strip()

    async def close(self) -> None:
        if self._session is not None:
            await self._session.close()
            self._session = None
