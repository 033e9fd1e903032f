"""Text from outside (an FMU's log messages, names and descriptions in a model
description) made harmless for a terminal.

An FMU can send any bytes through the FMI logger: ESC sequences that recolour the
terminal, OSC sequences that set its title or write to the clipboard, bare carriage
returns that overwrite the line before, bidirectional overrides that reorder what is
shown. :func:`escape_controls` writes every such character as a Python-style escape
(``\\x1b``, ``\\r``, ``\\u202e``), so the text is shown, not obeyed. Standard library only.
"""

from __future__ import annotations

import re

_FORMATTING = "\u061c\u200e\u200f\u2028\u2029\u202a-\u202e\u2066-\u2069"
"""Bidirectional marks, embeddings, overrides and isolates; line and paragraph separators."""
_CONTROLS = re.compile(f"[\x00-\x1f\x7f-\x9f{_FORMATTING}]")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape(match: re.Match) -> str:
    char = match.group()
    if char in _NAMED:
        return _NAMED[char]
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def has_controls(text: str) -> bool:
    """True when ``text`` holds a control or bidirectional formatting character (what
    :func:`escape_controls` escapes)."""
    return _CONTROLS.search(text) is not None


def escape_controls(text: str, keep: str = "") -> str:
    """``text`` with every control and bidirectional formatting character escaped,
    except the characters in ``keep`` (e.g. ``"\\n"`` for text of several lines)."""
    if keep:
        return "".join(_CONTROLS.sub(_escape, part) if part not in keep else part
                       for part in re.split(f"([{re.escape(keep)}])", text))
    return _CONTROLS.sub(_escape, text)


def shorten(text: str, limit: int) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"
