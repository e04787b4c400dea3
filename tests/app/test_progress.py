"""The commands' progress bar (app/progress.py) as a person at a terminal sees it."""

import io
import re
import sys

import pytest

from app.progress import progress_bar
from tests.app.terminal_screen import ClosedTerminal, Terminal, at_a_terminal, screen


def test_the_bar_shows_its_label_and_percentage_and_leaves_an_empty_line(monkeypatch):
    terminal = at_a_terminal(monkeypatch)
    with progress_bar("export csv") as show:
        show(1, 4)
        during = screen(terminal.getvalue())
    assert re.fullmatch(r"export csv \S{30}  25%", during[-1])
    assert screen(terminal.getvalue()) == [""]  # what the command prints next starts on a clean line


def test_a_count_shows_done_of_total_its_unit_and_a_note(monkeypatch):
    terminal = at_a_terminal(monkeypatch)
    with progress_bar(unit="experiments of 2 trials") as show:
        show(3, 36, note="12.5 s")
        line = screen(terminal.getvalue())[-1]
    assert re.fullmatch(r"\S{30}  3/36 experiments of 2 trials 12.5 s", line)


def test_words_are_shown_as_they_are(monkeypatch):
    terminal = at_a_terminal(monkeypatch)
    with progress_bar("[bold]{task}", unit="{x} [red]y") as show:
        show(1, 2)
        assert screen(terminal.getvalue())[-1].startswith("[bold]{task} ")
        assert screen(terminal.getvalue())[-1].endswith(" 1/2 {x} [red]y")


@pytest.mark.parametrize(
    "stream, shown, term",
    [(io.StringIO(), True, "xterm"), (Terminal(), False, "xterm"), (Terminal(), True, "dumb")],
    ids=["a pipe or file", "the command prints JSON", "a dumb terminal"],
)
def test_nothing_is_drawn_but_at_a_terminal_that_can_redraw_a_line(monkeypatch, stream, shown, term):
    monkeypatch.setattr(sys, "stderr", stream)
    monkeypatch.setenv("TERM", term)
    with progress_bar("backup", shown=shown) as show:
        show(1, 2)
    assert stream.getvalue() == ""


def test_a_terminal_closed_midway_ends_the_bar_not_the_work(monkeypatch):
    at_a_terminal(monkeypatch, ClosedTerminal(lasts=2))
    done = []
    with progress_bar("backup") as show:
        for step in range(1, 51):
            show(step, 50)
            done.append(step)
    assert done[-1] == 50
