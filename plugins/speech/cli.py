"""``robot-runtime llm-addressee``: the paper's LLM-only addressee baseline on sentences, one JSON line each."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys

from robot_runtime.cli import positive_seconds
from robot_runtime.errors import UserError

from .client import ChatClient, ChatError
from .llm_addressee import LLMAddressee


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("text", nargs="*", help="sentences to classify (or --file)")
    p.add_argument("--file", help="a text file with one sentence per line ('-' for stdin)")
    p.add_argument("--endpoint", required=True, help="OpenAI-compatible base URL, e.g. http://127.0.0.1:8080/v1")
    p.add_argument("--model", default="default")
    p.add_argument("--api-key-env", default="OPENAI_API_KEY")
    p.add_argument("--speaker", default="a person", help="who speaks, as told to the model")
    p.add_argument("--timeout", type=positive_seconds, default=30.0, help="seconds per request")


def _sentences(a: argparse.Namespace) -> list[str]:
    lines = list(a.text)
    if a.file:
        try:
            src = sys.stdin.read() if a.file == "-" else open(a.file, encoding="utf-8").read()
        except (OSError, UnicodeDecodeError) as e:
            raise UserError(f"{a.file}: cannot read sentences: {e}") from None
        lines += [ln.strip() for ln in src.splitlines() if ln.strip()]
    if not lines:
        raise UserError("llm-addressee: give sentences as arguments or with --file")
    return lines


def run(a: argparse.Namespace) -> int:
    sentences = _sentences(a)
    try:
        client = ChatClient(a.endpoint, a.model, api_key=os.environ.get(a.api_key_env) or None, timeout_s=a.timeout)
    except ValueError as e:
        raise UserError(f"--endpoint: {e}") from None

    async def go() -> None:
        est = LLMAddressee(client)
        try:
            for s in sentences:
                print(json.dumps({"text": s, "addressee": await est.estimate(s, a.speaker)}), flush=True)
        except ChatError as e:
            raise UserError(str(e)) from None
        finally:
            await est.close()

    asyncio.run(go())
    return 0
