"""The commands' progress bar: one line on standard error (rich.progress), cleared when the work ends.

Only at a terminal: a pipe, a log file or a test capturing the output gets none of it, and the
command does not even import rich. A terminal that goes away meanwhile (a closed window) ends
the bar, not the command.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress

#: show(done, total, note=""): how far the work is, and a short note after the figures.
Show = Callable[..., None]


def _nothing(done: float, total: float, note: str = "") -> None:
    """What `show` is away from a terminal."""


@contextmanager
def progress_bar(label: str = "", *, unit: str | None = None, shown: bool = True) -> Iterator[Show]:
    """Yields `show(done, total, note="")`, which draws `label`, a bar, and then `done/total unit`
    when a unit is given, else the percentage. The bar appears at the first `show` and is
    erased when the block ends. `shown=False` (a command asked for JSON) draws nothing."""
    if not (shown and sys.stderr.isatty()):
        yield _nothing
        return
    from rich.console import Console  # rich loads only where a bar is drawn

    console = Console(file=_Terminal(sys.stderr), force_terminal=True)
    if not console.is_interactive:  # TERM=dumb: no cursor to move back over the line
        yield _nothing
        return
    bar = _rich_progress(console, bool(label), unit)
    task = bar.add_task(label, total=None, unit=unit, note="")

    def show(done: float, total: float, note: str = "") -> None:
        bar.update(task, completed=done, total=total, note=note)
        bar.start()  # the first call draws it; later ones leave the redrawing to rich's thread

    try:
        yield show
    finally:
        if bar.live.is_started:
            bar.stop()


def _rich_progress(console: Console, labelled: bool, unit: str | None) -> Progress:
    """[label] bar figures note, erased at the end. Nothing else's output passes through rich
    (no redirection), so a worker process forked mid-redraw never waits on a lock of this one."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn

    def text(field: str) -> TextColumn:  # the words are shown as they are, never read as markup
        return TextColumn(f"{{task.{field}}}", markup=False)

    figures = [MofNCompleteColumn(), text("fields[unit]")] if unit else [TaskProgressColumn()]
    columns = [*([text("description")] if labelled else []), BarColumn(bar_width=30), *figures, text("fields[note]")]
    return Progress(
        *columns, console=console, transient=True, refresh_per_second=5, redirect_stdout=False, redirect_stderr=False
    )


class _Terminal:
    """Standard error for rich until writing to it fails: then the rest is dropped, so a closed
    terminal window stops the bar (in whichever thread draws it) and never the command."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self.gone = False
        self.encoding = getattr(stream, "encoding", None) or "utf-8"

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        self._try(lambda: self.stream.write(text))
        return len(text)

    def flush(self) -> None:
        self._try(self.stream.flush)

    def _try(self, action: Callable[[], object]) -> None:
        if self.gone:
            return
        try:
            action()
        except OSError:
            self.gone = True
