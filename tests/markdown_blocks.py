"""Fenced code blocks of the Markdown docs, for the tests that run them (tests/docs/)."""

from __future__ import annotations

import re
from pathlib import Path

FENCE = re.compile(r"^```(?P<lang>\w+)(?P<info>[^\n`]*)$")


def fenced_blocks(path: Path) -> list[tuple[int, str, list[str], str]]:
    """``(first line, language, info words, text)`` of every fenced block of a Markdown file that names a
    language (```python notest -> ``"python"``, ``["notest"]``); the first line is 1-based, the code's own."""
    blocks, lines, i = [], path.read_text(encoding="utf-8").splitlines(), 0
    while i < len(lines):
        match = FENCE.match(lines[i].strip())
        if match:
            start, body = i + 1, []
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                body.append(lines[i])
                i += 1
            blocks.append((start + 1, match["lang"], match["info"].split(), "\n".join(body) + "\n"))
        i += 1
    return blocks
