"""Text a user typed or the record holds, as the command line, the apps and the PDF report show it:
on the line it belongs to, in the order it was typed, nothing hidden.

A name, a note, a protocol description or an argument can hold a newline, a carriage return or
a terminal escape sequence; printed as they are, one message becomes several lines, or rewrites
the screen. It can also hold an invisible format character: a bidi override (U+202E) shows the
rest of the line backwards, so "Ann" and a name that only looks like it read the same; a
zero-width space (U+200B) makes two IDs that look alike differ. Every such character is shown
escaped, as Python writes it in a string (`\\n`, `\\x1b`, `\\u202e`, `\\u200b`), so what was typed
stays readable, a clinician sees that something odd is there, and nothing else changes.

Here in protocols, the one package the command line (app) and the record's exports (db) both import.
"""

from __future__ import annotations

import unicodedata

#: Unicode categories shown escaped: controls (C0, DEL, C1), format characters (bidi marks,
#: overrides and isolates, zero-width spaces and joiners, the BOM, the soft hyphen, tags),
#: surrogates (a file name's bytes that are not UTF-8, which no terminal encoding can print: shown
#: as the byte, `\\xff`), and line and paragraph separators.
_ESCAPED = frozenset({"Cc", "Cf", "Cs", "Zl", "Zp"})


def printable(text: object) -> str:
    """`text` (or its str()) with every control, format or line-separator character escaped."""
    text = str(text)
    if text.isprintable():  # the usual case, at C speed (a space is printable; a tab is not)
        return text
    return "".join(_escaped(ch) if unicodedata.category(ch) in _ESCAPED else ch for ch in text)


def _escaped(ch: str) -> str:
    if "\udc80" <= ch <= "\udcff":  # a byte of a file name or an argument that is not UTF-8 (surrogateescape)
        return f"\\x{ord(ch) - 0xDC00:02x}"
    return repr(ch)[1:-1]
