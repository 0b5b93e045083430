"""The paper's LLM-only addressee baseline: ROBOT or NOT-ROBOT from the words alone (appendix C prompt).

As in the paper's comparison, no chat history is sent: only the speaker and the sentence. Use it to compare the
vision estimator's binary ROBOT / NOT-ROBOT accuracy with a language model's on the same utterances.
"""

from __future__ import annotations

import re

from .client import ChatClient
from .prompts import ADDRESSEE_PROMPT

ROBOT, NOT_ROBOT = "ROBOT", "NOT-ROBOT"
_NOT = re.compile(r"not\s+(the\s+)?robot|another\s+person|not-robot", re.IGNORECASE)
_ROBOT = re.compile(r"myself|\brobot\b", re.IGNORECASE)


def parse_answer(answer: str) -> str | None:
    """``Addressee: [Myself, the ROBOT]`` -> ROBOT; ``... NOT THE ROBOT]`` -> NOT-ROBOT; anything else -> None."""
    tail = answer.split("Addressee:", 1)[-1] if "Addressee:" in answer else answer
    if _NOT.search(tail):
        return NOT_ROBOT
    if _ROBOT.search(tail):
        return ROBOT
    return None


def user_message(transcript: str, speaker: str = "a person") -> str:
    return f"Speaker: {speaker}\nMessage: {transcript}"


class LLMAddressee:
    """``await LLMAddressee(client).estimate("iCub, where is the bakery?")`` -> "ROBOT".

    Raises :class:`~.client.ChatError` when the endpoint fails; returns None when its answer names neither option.
    """

    name = "llm"

    def __init__(self, client: ChatClient) -> None:
        self.client = client

    async def estimate(self, transcript: str, speaker: str = "a person") -> str | None:
        answer = await self.client.complete([
            {"role": "system", "content": ADDRESSEE_PROMPT},
            {"role": "user", "content": user_message(transcript, speaker)},
        ])
        return parse_answer(answer)

    async def close(self) -> None:
        await self.client.close()
