"""The command line's and the apps' `printable` (protocols/printable.py, which the PDF report shares).

Importing protocols loads pydantic and numpy, which the command line's start must not (the
parser is built before any command runs): a text with nothing to escape, the usual case, is
answered here, and protocols is imported only for one that has something.
"""

from __future__ import annotations


def printable(text: object) -> str:
    """`text` (or its str()) with every control, format or line-separator character escaped."""
    text = str(text)
    if text.isprintable():
        return text
    from protocols.printable import printable as escaped

    return escaped(text)
