"""The progress of `exo-session run` and `safety campaign` as a person at a terminal sees it: the
figures on one line of standard error while the work goes on, the line empty when it ends."""

import re
import threading
from types import SimpleNamespace

import pytest

from app.cli import main
from app.commands.run import run_with_progress
from exo_driver.runtime.clock import SyntheticClock
from protocols import protocol_to_toml, resolve_protocol, validate_protocol
from tests.app.terminal_screen import ClosedTerminal, at_a_terminal, lines_seen, screen


class _HalfwayExecutor:
    """Stands in for an executor halfway through its plan at 12.5 s of session time; its loop
    ends once the progress has been read (so it is drawn at least once)."""

    latest = SimpleNamespace(t_s=12.5)

    def __init__(self) -> None:
        self.clock = SyntheticClock()
        self.read = threading.Event()

    @property
    def progress(self) -> float:
        self.read.set()
        return 0.5

    def run(self) -> str:
        self.read.wait(60)
        return "ended"


def test_a_session_shows_how_far_it_is_and_its_time_then_empties_the_line(monkeypatch):
    terminal = at_a_terminal(monkeypatch)
    assert run_with_progress(_HalfwayExecutor()) == "ended"
    seen = lines_seen(terminal.getvalue())
    assert seen and all(re.fullmatch(r"\S{30}  50%   12.5 s", line) for line in seen), seen
    assert screen(terminal.getvalue()) == [""]


def test_a_session_asked_for_json_draws_no_progress(monkeypatch):
    terminal = at_a_terminal(monkeypatch)
    assert run_with_progress(_HalfwayExecutor(), shown=False) == "ended"
    assert terminal.getvalue() == ""


@pytest.fixture(scope="module")
def short_protocol(tmp_path_factory):
    """One repetition without warm-up: a campaign session that takes little time."""
    data = resolve_protocol("tendon-glide-standard").model_dump(mode="json")
    data.update(name="tendon-glide-short", repetitions=1, warmup_cycles=0, rest_s=2)
    path = tmp_path_factory.mktemp("protocols") / "short.toml"
    path.write_text(protocol_to_toml(validate_protocol(data, "test")))
    return path


def test_the_campaign_counts_its_sessions_then_empties_the_line(monkeypatch, capsys, short_protocol):
    terminal = at_a_terminal(monkeypatch)
    assert main(["safety", "campaign", "--sessions", "9", "--protocol", str(short_protocol)]) == 0
    seen = lines_seen(terminal.getvalue())
    assert re.fullmatch(r"\S{30} 1/9 sessions", seen[0]) and re.fullmatch(r"\S{30} 9/9 sessions", seen[-1]), seen
    assert screen(terminal.getvalue()) == [""]
    assert "Campaign PASSED: 9 sessions" in capsys.readouterr().out


def test_a_campaign_whose_terminal_closed_still_prints_its_table(monkeypatch, capsys, short_protocol):
    at_a_terminal(monkeypatch, ClosedTerminal(lasts=1))
    assert main(["safety", "campaign", "--sessions", "9", "--protocol", str(short_protocol)]) == 0
    assert "Campaign PASSED: 9 sessions" in capsys.readouterr().out
