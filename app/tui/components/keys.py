"""The line of keys at the bottom of a patient screen: every action's key, large and plain."""

from __future__ import annotations

from rich.text import Text
from textual.binding import Binding
from textual.widgets import Static


def letter_binding(letter: str, action: str) -> Binding:
    """A letter key bound as the key bar shows it: in capitals too (Caps Lock on, or Shift held),
    which a terminal sends as another key."""
    return Binding(f"{letter},{letter.upper()}", action, show=False)


def key_text(keys: list[tuple[str, str]]) -> Text:
    text = Text()
    for index, (key, label) in enumerate(keys):
        if index:
            text.append("    ")
        text.append(f" {key} ", style="bold black on bright_yellow")
        text.append(f" {label}", style="bold bright_white")
    return text


class KeyBar(Static):
    """Shows the keys of the screen's actions; update it when they change."""

    def __init__(self, keys: list[tuple[str, str]], **kwargs) -> None:
        super().__init__(key_text(keys), **kwargs)
        self.keys = keys

    def show(self, keys: list[tuple[str, str]]) -> None:
        self.keys = keys
        self.update(key_text(keys))
