"""The apps' plain parts: passphrase hashing, the patient's guidance per trip, settings, charts."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import threading
from pathlib import Path
from unittest.mock import patch

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.cli import main
from app.tui.components.review import events_text
from app.tui.guidance import THERAPIST, guidance_for, one_per_trip, what_happened
from app.tui.hand_art import POSE_TITLES, pose_art
from app.tui.live_session import APP_CLOSED, TERMINAL_LOST
from app.tui.terminal_watch import TerminalWatch
from app.tui.text_charts import bar_row, trajectory_plot
from db.passphrase import check_new_passphrase, hash_passphrase, verify_passphrase
from protocols import POSES, build_trajectory, resolve_protocol, signing
from protocols.records import SafetyAction, SafetyEvent
from tests.app import clinician_records
from tests.app.apps_support import HANG_S

jane_template, jane_record = clinician_records.jane_template, clinician_records.jane_record

ROOT = Path(__file__).resolve().parents[2]


@settings(max_examples=8, deadline=None)  # scrypt is slow on purpose
@given(st.text(min_size=1, max_size=40), st.text(min_size=1, max_size=40))
def test_a_passphrase_verifies_against_its_hash_and_no_other(passphrase, other):
    stored = hash_passphrase(passphrase)
    assert verify_passphrase(passphrase, stored)
    assert verify_passphrase(other, stored) == (other == passphrase)
    assert passphrase not in stored.split("$")[4:]


@pytest.mark.product_scrypt
def test_the_product_hashes_and_seals_at_32_mib_of_scrypt_and_an_unknown_clinician_costs_the_same():
    stored = hash_passphrase("a long passphrase")
    assert stored.split("$")[1:4] == ["32768", "8", "1"] and verify_passphrase("a long passphrase", stored)
    sealed = signing.seal(signing.new_private_key(), "a long passphrase", "ot-jane")
    assert sealed.split("$")[1:4] == ["32768", "8", "1"]
    derived = []
    with patch.object(hashlib, "scrypt", side_effect=lambda *a, **k: derived.append(k["n"]) or b"x" * 32):
        verify_passphrase("a guess", None)
    assert derived == [32768]


@pytest.mark.parametrize("stored", [None, "", "plain", "md5$x$y", "scrypt$1$8$1$!!$!!", "scrypt$a$b$c$d$e"])
def test_a_missing_or_malformed_hash_never_verifies(stored):
    assert not verify_passphrase("anything", stored)


def test_a_new_passphrase_must_be_long_enough_and_typed_twice_the_same():
    assert "8 characters" in check_new_passphrase("short", "short")
    assert "differ" in check_new_passphrase("long enough", "long enough!")
    assert check_new_passphrase("long enough", "long enough") is None


def _supervisor_reasons() -> set[str]:
    source = "\n".join(p.read_text() for p in (ROOT / "exo_driver").rglob("*.py"))
    found = set(re.findall(r'(?:_trip|escalate|_record)\(\s*[a-z_.]+,\s*"([a-z_]+)"', source))
    assert {"missing_sensor", "overshoot", "link_lost"} <= found  # the search finds the supervisor's reasons
    return found | {
        "user_stop",
        "start_refused",
        TERMINAL_LOST,
        APP_CLOSED,
    }


@pytest.mark.parametrize("reason", sorted(_supervisor_reasons()))
def test_every_trip_the_supervisor_can_make_has_its_own_plain_next_step(reason):
    guidance = guidance_for(SafetyEvent(1.0, reason, SafetyAction.HOLD, "x"))
    assert guidance.title != "The device paused"  # not the fallback
    assert not re.search(r"\b(MCP|PIP|DIP|FAM|PWM)\b", guidance.title + guidance.next_step)


def test_when_the_device_is_disabled_only_ending_is_offered():
    assert not guidance_for(SafetyEvent(1.0, "link_lost", SafetyAction.DISABLE, "x")).can_continue
    assert not guidance_for(SafetyEvent(1.0, "overshoot", SafetyAction.DISABLE, "x")).can_continue
    assert guidance_for(SafetyEvent(1.0, "reverse_on_load", SafetyAction.RELEASE, "x")).can_continue
    assert THERAPIST in guidance_for(SafetyEvent(1.0, "stale_sensor", SafetyAction.HOLD, "x")).next_step


def test_the_reviews_event_list_folds_late_ticks_and_says_actions_in_words():
    """322 late ticks of a loaded computer are one line, not 322 above the stop that matters."""
    late = [
        {
            "session_id": 7,
            "t_s": 1.0 + k,
            "reason": "deadline_overrun",
            "action": "warn",
            "message": "A control tick ran late.",
            "values": {"late_ms": 20.5 - k % 7},
        }
        for k in range(322)
    ]
    stop = {
        "session_id": 7,
        "t_s": 400.0,
        "reason": "reverse_on_load",
        "action": "release",
        "message": "Pressure rose.",
        "values": {},
    }
    events = [*late, stop]
    text = events_text(events)
    assert text == [
        "  1.0 s, warning only: 322 control ticks ran late, the worst by 20.5 ms: the computer was busy",
        "  400.0 s, released the finger: Pressure rose.",
    ]


#: Words a patient should not have to know: the joints' abbreviations, the device's parts, the checks.
JARGON = r"\b(MCP|PIP|DIP|FAM|PWM|sensors?|pump|plungers?|pistons?|glove|leak|residual|supervisor)\b"


@pytest.mark.parametrize("reason", sorted(_supervisor_reasons()))
def test_what_happened_is_said_in_everyday_words(reason):
    event = SafetyEvent(1.0, reason, SafetyAction.RELEASE, "The PIP sensor or a leak.", joint="pip")
    guidance = guidance_for(event)
    said = what_happened([event])
    assert said.endswith(".") and "{" not in said
    assert not re.search(JARGON, " ".join((said, guidance.title, guidance.next_step)), re.IGNORECASE), reason


def test_a_trip_that_names_two_joints_is_one_sentence_naming_both():
    trip = [
        SafetyEvent(
            5.0, "missing_sensor", SafetyAction.RELEASE, "The PIP sensor stopped giving readings.", joint="pip"
        ),
        SafetyEvent(
            5.0, "missing_sensor", SafetyAction.RELEASE, "The DIP sensor stopped giving readings.", joint="dip"
        ),
    ]
    assert one_per_trip([*trip, SafetyEvent(5.0, "x", SafetyAction.WARN, "w")]) == [trip]
    assert what_happened(trip) == "The device could not feel your middle joint and fingertip."


def test_every_pose_has_a_title_and_a_drawing_of_the_same_size():
    drawings = [pose_art(pose).splitlines() for pose in POSES]
    assert set(POSE_TITLES) == set(POSES)
    assert len({len(d) for d in drawings}) == 1 and len({len(line) for d in drawings for line in d}) == 1
    assert len({tuple(d) for d in drawings}) == len(POSES)


def test_bars_scale_and_show_gaps():
    assert bar_row([0.0, 55.0, 110.0, None, 500.0], 110.0) == "▁▄█·█"


def test_the_trajectory_plot_spans_the_session_with_each_joint_marked():
    trajectory = build_trajectory(resolve_protocol("tendon-glide-standard"))
    plot = trajectory_plot(trajectory.t_s, trajectory.targets_deg, width=60, height=10, top_deg=100.0)
    lines = plot.splitlines()
    assert len(lines) == 12 and all(len(line) == len(lines[0]) for line in lines[:-1])
    assert {"M", "P", "D"} <= set(plot) and lines[-1].strip().endswith("11:31")


@pytest.mark.parametrize(
    "args, words",
    [
        (["--speed", "0"], ["--speed", "0.1 to 100"]),
        (["--fault", "melt@3"], ["--fault", "unknown fault kind"]),
        (["--rig", "usb"], ["--rig", "invalid choice"]),
    ],
)
def test_bad_patient_app_options_are_one_line_and_exit_2(args, words, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and all(w in err for w in words)


def test_the_patient_app_refuses_an_unknown_patient_in_one_line(tmp_path, capsys):
    assert main(["--db", f"sqlite:///{tmp_path / 'r.db'}", "--patient", "nobody"]) == 2
    assert (
        capsys.readouterr().err.strip()
        == "exo-session: patient nobody: no such patient (see `exo-session patient list`)"
    )


def test_on_a_clinic_record_with_no_patient_the_patient_app_says_how_to_add_one(jane_record, capsys):
    """A record with a clinician is a clinic's, no fresh home install (that opens the enrolment
    screen: tests/app/test_sim_cli.py): it is told how to add a patient, in one line."""
    assert main(["--db", jane_record]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "exo-session patient add" in err and "--demo" in err


class _LoopProbe:
    """Stands in for an executor: its run() says whether its thread runs real-time."""

    progress, latest = 0.0, None

    def __init__(self, clock) -> None:
        self.clock = clock

    def run(self):
        from exo_driver.runtime.realtime import is_realtime

        return is_realtime()


@pytest.mark.wall_clock
def test_the_loop_thread_runs_real_time_on_wall_time_only(capsys):
    from app.commands.run import run_with_progress
    from exo_driver.runtime.clock import MonotonicClock, SyntheticClock
    from tests.emulated_rigs import realtime_allowed

    allowed = realtime_allowed()
    assert run_with_progress(_LoopProbe(MonotonicClock()), shown=False) is allowed
    note = capsys.readouterr().err
    assert (note == "") is allowed and ("" if allowed else "exo-session: note: real-time priority") in note
    assert (
        run_with_progress(_LoopProbe(SyntheticClock()), shown=False) is False
    )  # a simulated loop may compute flat out


# ---- the terminal watch (app/tui/terminal_watch.py) -------------------------------------------


@pytest.fixture
def sighup_restored():
    previous = signal.getsignal(signal.SIGHUP)
    yield
    signal.signal(signal.SIGHUP, previous)


def _watched_terminal():
    """A pty whose terminal end is watched; what the watch reported, and an event set when it did."""
    master, terminal = os.openpty()
    lost, reported = [], threading.Event()
    watch = TerminalWatch(lambda why: (lost.append(why), reported.set()), fd=terminal, poll_s=0.01)
    return master, terminal, watch, lost, reported


def test_the_terminal_watch_reports_a_closed_terminal_once(sighup_restored):
    master, terminal, watch, lost, reported = _watched_terminal()
    try:
        assert watch.start()
        assert not reported.wait(0.1)  # an open terminal is not lost
        os.close(master)  # the window closes: the terminal end now answers EIO, and no signal comes
        assert reported.wait(HANG_S)
        assert lost == ["the terminal was closed"]
    finally:
        os.close(terminal)


def test_sighup_is_a_lost_terminal_too(sighup_restored):
    master, terminal, watch, lost, reported = _watched_terminal()
    try:
        assert watch.start()
        os.kill(os.getpid(), signal.SIGHUP)  # would have killed the program mid-session
        assert reported.wait(HANG_S)
        assert lost == ["the terminal hung up (SIGHUP)"]
    finally:
        os.close(master)
        os.close(terminal)


def test_an_app_not_on_a_terminal_is_not_watched():
    read_end, write_end = os.pipe()
    try:
        assert not TerminalWatch(lambda why: None, fd=write_end).start()
    finally:
        os.close(read_end)
        os.close(write_end)
