"""Text on the apps' screens as it was typed: never read as markup, no character that rewrites
the terminal or reorders the line.

Textual reads a str given to a Static, a Label, a table's cell, an option, a toast or a
question as markup: a patient named "Ann [/]" fails the screen's drawing, "[@click=app.quit]z"
is a link that quits, "[link=file:///etc]" opens a file. And what it draws goes to the terminal
as it is: an ESC in a name rewrites the screen, a U+202E shows the line backwards. So every line
that holds record text (names, notes, labels, messages) or what someone typed (and every error
that may quote it) reaches a widget as `plain(...)`, a rich Text, which nothing reads as
markup; and each such value in it is `as_typed(...)`, escaped as the command line escapes it
(app/printable.py). The apps use no markup of their own.
"""

from __future__ import annotations

from rich.style import Style
from rich.text import Text

from app.printable import printable


def as_typed(value: object) -> str:
    """A value of the record or a form, for a line of a screen: its control and format
    characters (a newline too) escaped, `\\x1b`, `\\u202e`, `\\n`."""
    return printable(value)


def plain(text: object, style: str | Style = "") -> Text:
    """A line, or lines, for a widget: never markup; a control or format character in it is
    escaped, but for the line breaks the screen's own words are laid out with."""
    return Text("\n".join(printable(line) for line in str(text).split("\n")), style=style)


def kept(typed: str, original: str | None) -> str | None:
    """What a form field holds, to store: the record's own value when the field still shows it
    as `as_typed` put it there (a name with an escape stays as it was); else what was typed."""
    if original is not None and typed == as_typed(original):
        return original
    return typed
