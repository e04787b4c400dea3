"""Text a user typed or the record holds, as the command line prints it: on the line it belongs to.

A name, a note, a protocol description or an argument can hold a newline, a carriage return or
a terminal escape sequence; printed as they are, one message becomes several lines, or rewrites
the screen. Every such character is shown escaped, as Python writes it in a string (`\\n`,
`\\x1b`, `\\u2028`), so what was typed stays readable and nothing else changes.
"""

from __future__ import annotations

import unicodedata

#: Unicode categories that break or rewrite a line: controls (C0, DEL, C1), line and paragraph separators.
_LINE_BREAKING = frozenset({"Cc", "Zl", "Zp"})


def printable(text: object) -> str:
    """`text` (or its str()) with every control or line-separator character escaped."""
    text = str(text)
    if text.isprintable():  # the usual case, at C speed (a space is printable; a tab is not)
        return text
    return "".join(repr(ch)[1:-1] if unicodedata.category(ch) in _LINE_BREAKING else ch for ch in text)
