"""Values read from files or flags, fit to repeat in a one-line message: control characters
escaped (apor.llm.untrusted.escape_controls), so a hostile value cannot drive the terminal, and
capped, so a 50 MB id cannot flood it."""

from __future__ import annotations

from apor.llm.untrusted import escape_controls

#: Characters of a value that a message repeats.
ECHO_CHARS = 80


def shown(value: object, quote: str = "", limit: int = ECHO_CHARS) -> str:
    """`value` as text within `quote`s: at most `limit` characters of it, then how long it was."""
    text = str(value)
    more = f"... ({len(text):,} characters)" if len(text) > limit else ""
    return f"{quote}{escape_controls(text[:limit])}{quote}{more}"


def quoted(value: object) -> str:
    """`shown` within single quotes: a value among others on a message's line."""
    return shown(value, "'")


def reason(exc: Exception) -> str:
    """A library's error about a file, on one line and within bounds (it may quote the file)."""
    return shown(" ".join(str(exc).split()), limit=4 * ECHO_CHARS)
