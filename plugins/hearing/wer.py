"""Word error rate, for checking speech-to-text against human transcripts."""

from __future__ import annotations

import re

_WORD = re.compile(r"[a-z0-9']+")


def words(text: str) -> list[str]:
    """Lower-case words without punctuation ("Oh, hello." -> ["oh", "hello"])."""
    return _WORD.findall(text.lower().replace("\u2019", "'"))


def edit_distance(ref: list[str], hyp: list[str]) -> int:
    """Word-level Levenshtein distance: substitutions + deletions + insertions."""
    prev = list(range(len(hyp) + 1))
    for i, r in enumerate(ref, 1):
        cur = [i] + [0] * len(hyp)
        for j, h in enumerate(hyp, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (r != h))
        prev = cur
    return prev[-1]


def wer(reference: str, hypothesis: str) -> float:
    """Edit distance over the number of reference words (can exceed 1 with many insertions)."""
    ref = words(reference)
    if not ref:
        raise ValueError("the reference transcript has no words")
    return edit_distance(ref, words(hypothesis)) / len(ref)
