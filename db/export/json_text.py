"""A JSON document written piece by piece, byte for byte as json.dumps would write it whole.

The exports' JSON has sorted keys and an indent of one space. A member whose value is a
`StreamedArray` is written one piece of items at a time, so a document of any size needs the
memory of one piece; every other member is json.dumps'd whole and indented to its depth (json
never writes a newline inside a string, so indenting each line is exact).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, BinaryIO

#: Items of a member of the document are this deep: the document is 0, its members' values 1.
ITEM_DEPTH = 2


@dataclass(frozen=True)
class StreamedArray:
    """An array member's items as text, each piece one or more items already indented as items of a
    member (`ITEM_DEPTH`), the items within a piece separated by ",\\n"."""

    pieces: Iterable[str]


def dumps(value: Any, depth: int, default: Callable[[Any], Any] | None = None) -> str:
    """`value` as json.dumps writes it in the exports, for a place `depth` levels deep (its first
    line not indented: that is the caller's)."""
    text = json.dumps(value, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False, default=default)
    return text.replace("\n", "\n" + " " * depth)


def items(values: Iterable[Any], default: Callable[[Any], Any] | None = None) -> Iterator[str]:
    """Each value as an item of a member's array: a piece of one item each."""
    indent = " " * ITEM_DEPTH
    for value in values:
        yield indent + dumps(value, ITEM_DEPTH, default)


def write_document(out: BinaryIO, members: Mapping[str, Any], default: Callable[[Any], Any] | None = None) -> None:
    """The object `members` (keys sorted) and a newline, as json.dumps of it would write them."""
    if not members:
        out.write(b"{}\n")
        return
    for n, key in enumerate(sorted(members)):
        out.write(("{\n " if n == 0 else ",\n ").encode() + json.dumps(key, ensure_ascii=False).encode("utf-8") + b": ")
        value = members[key]
        if isinstance(value, StreamedArray):
            _write_array(out, value.pieces)
        else:
            out.write(dumps(value, 1, default).encode("utf-8"))
    out.write(b"\n}\n")


def _write_array(out: BinaryIO, pieces: Iterable[str]) -> None:
    empty = True
    for piece in pieces:
        if not piece:
            continue
        out.write(("[\n" if empty else ",\n").encode() + piece.encode("utf-8"))
        empty = False
    out.write(b"[]" if empty else b"\n ]")
