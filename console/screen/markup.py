"""Outside strings made inert for the console's markdown.

**The rule.** Console text is markdown, and viser's client renders markdown with raw HTML
passed through unsanitised (``<style>``, ``<iframe srcdoc>``, ``<img onerror>`` all run). So
every value that comes from outside the process (an e-stop's source and reason from a Zenoh
peer, an ack's reason from a controller, frame ids, scene and file names, audit rows, planner
worker ids, stage names and counts' labels from the planner service, error messages that quote
input) goes through :func:`inert` where it is put into the text, and rows shown verbatim go
through :func:`code_block`. The console's own f-strings around them keep their markdown.

Notifications are the exception: viser's client gives their title and body to Mantine as React
text (never parsed as markdown or HTML; ``tests/test_console_markup_browser.py`` checks it in
Chromium), so a notice takes the raw string: :func:`inert`'s escapes would show as
backslashes there. Dropdown options and widget labels are plain text too.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Iterable

MAX_CHARS = 500
"""Longest outside string shown (more is cut, with an ellipsis): one line of a panel."""

MAX_BLOCK_LINES = 200
"""Most rows a :func:`code_block` shows (the last ones are kept)."""

_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
# Every other ASCII punctuation character gets a backslash: CommonMark lets any of them be
# escaped, and an escaped one is never syntax (emphasis, links, tables, headings, lists).
_PUNCTUATION = frozenset(r"""!#$%()*+,-./:;=?@[\]^_`{|}~""")
_BREAKS = re.compile(r"\r\n|[\n\r\v\f\x85\u2028\u2029]")
# Bidirectional overrides and isolates could make a name read as something else.
_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")
_WORD_JOINER = "\u2060"
# GFM turns www.x, scheme://x and a@b.c into links after escapes are resolved, so no escape
# prevents them; an invisible word joiner inside the trigger (www|., :|//, |@) does.
_AUTOLINK = re.compile(r"(?i)(?<=www)(?=\.)|(?<=:)(?=//)|(?=@)")


def _clean(text: object, max_chars: int, strip: bool = True) -> str:
    """``text`` as one printable line of at most ``max_chars`` characters; ``strip``: without
    surrounding white space (four leading spaces would start a code block)."""
    s = _BREAKS.sub(" ", str(text)).replace("\t", " ")
    s = s.strip() if strip else s
    s = "".join("\ufffd" if c in _BIDI or unicodedata.category(c) in ("Cc", "Cs") else c for c in s)
    return s if len(s) <= max_chars else s[: max_chars - 1] + "\u2026"


def inert(text: object, max_chars: int = MAX_CHARS) -> str:
    """``text`` (any value, as ``str()`` gives it) as markdown that shows exactly that text on
    one line: ``& < > " '`` become HTML entities, every other ASCII punctuation character is
    backslash-escaped, line breaks become spaces (white space around the text is dropped),
    control and bidi-override characters become U+FFFD, URL and e-mail triggers get a word
    joiner (no autolink), and more than ``max_chars`` characters are cut with an ellipsis."""
    # The joiners go in first: they are not punctuation, so the escapes leave them alone.
    s = _AUTOLINK.sub(_WORD_JOINER, _clean(text, max_chars))
    return "".join(_ENTITIES.get(c) or ("\\" + c if c in _PUNCTUATION else c) for c in s)


def code_block(lines: Iterable[object], max_chars: int = MAX_CHARS) -> str:
    """``lines`` shown verbatim in a fenced code block: one line each (line breaks inside a
    line become spaces), the last :data:`MAX_BLOCK_LINES` kept. The fence is longer than any
    run of backticks in the text, so no line can close it; markdown and HTML inside a fenced
    block are shown as text."""
    rows = [_clean(line, max_chars, strip=False) for line in lines][-MAX_BLOCK_LINES:]
    longest = max((len(run) for row in rows for run in re.findall("`+", row)), default=0)
    fence = "`" * max(3, longest + 1)
    return "\n".join([fence, *rows, fence])


__all__ = ["MAX_BLOCK_LINES", "MAX_CHARS", "code_block", "inert"]
