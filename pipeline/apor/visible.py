"""Text made visible: control and invisible formatting characters written as escapes.

The ground floor (standard library only), so that every layer can use it: apor.errors keeps an
InputError on one line with it, apor.llm.untrusted makes a server's text safe with it.
"""

from __future__ import annotations

import re

# C0 and C1 controls, DEL, zero-width and bidi formatting marks, line/paragraph separators, BOM,
# and surrogates (alone they are no character: a JSON `\\ud800` no file or terminal takes).
_CONTROLS = re.compile("[\x00-\x1f\x7f-\x9f\u200b-\u200f\u2028-\u202e\u2060-\u2069\ufeff\ud800-\udfff]")


def escape_controls(text: str, keep: str = "") -> str:
    """`text` with every control or invisible formatting character (except those in `keep`)
    written as a visible escape: ESC becomes `\\x1b`, a newline `\\x0a`, U+202E `\\u202e`."""

    def visible(match: re.Match[str]) -> str:
        char = match.group()
        if char in keep:
            return char
        code = ord(char)
        return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"

    return _CONTROLS.sub(visible, text)
