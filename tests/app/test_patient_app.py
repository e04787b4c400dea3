"""The patient app through Pilot: start, STOP, a trip explained, comfort saved, history; and no
way in it to change a protocol or a limit. Sessions run on a clock the test paces."""

from __future__ import annotations

import ast
import asyncio
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select, text

from app.tui.components.comfort import ComfortScreen
from app.tui.components.home import NOT_PRESCRIBED_MESSAGE, HomeScreen
from app.tui.components.session_screen import SessionScreen
from app.tui.components.summary import SummaryScreen
from app.tui.patient_app import make_patient_app
from app.tui.settings import AppSettings
from db.audit import record_session
from db.database import open_database
from db.models import (
    Assignment,
    AuditEntry,
    ComfortReport,
    ProtocolVersion,
    SafetyEventRow,
    StepResult,
    TherapySession,
)
from db.prescriptions import PATIENT_MESSAGE
from exo_driver.sim.faults import Fault
from protocols.records import SafetyAction
from tests.app import clinic_world, clinician_records
from tests.app.apps_support import (
    HANG_S,
    NOW,
    PacedClock,
    Rigs,
    running,
    screen_text,
    stop_and_end,
    terminal_lines,
    text_of,
)
from tests.app.clinic_world import PATIENT_A

jane_template = clinician_records.jane_template


class SpiedRigs(Rigs):
    """Rigs whose every start and command is noted in `commanded`."""

    def __init__(self) -> None:
        super().__init__()
        self.commanded: list[str] = []

    def __call__(self, clock):
        rig = super().__call__(clock)
        for name in ("start", "write"):
            real = getattr(rig, name)
            setattr(rig, name, lambda *args, real=real, name=name: (self.commanded.append(name), real(*args))[1])
        return rig


def patient_app(engine, faults=(), rigs=None):
    clock, rigs = PacedClock(), rigs or Rigs(faults)
    app = make_patient_app(
        AppSettings(patient="demo-001"), engine=engine, rig_factory=rigs, clock_factory=lambda: clock, now=lambda: NOW
    )
    return app, clock, rigs


def last_recorded(engine):
    """The newest recorded session and its safety events as (reason, action)."""
    with record_session(engine) as orm:
        session = orm.scalars(select(TherapySession).order_by(TherapySession.id.desc())).first()
        events = [
            (e.reason, e.action)
            for e in orm.scalars(
                select(SafetyEventRow).where(SafetyEventRow.session_id == session.id).order_by(SafetyEventRow.id)
            )
        ]
    return session, events


async def test_home_shows_today_the_last_session_and_the_week(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock):
        assert isinstance(app.screen, HomeScreen)
        today = text_of(app, "#today")
        assert "09:00" in today and "14:00" in today and "19:00" in today
        assert "Last session" in text_of(app, "#last") and "pain" in text_of(app, "#last")
        assert "done" in text_of(app, "#week")
        assert "Start the next session" in screen_text(app)


async def test_the_last_session_is_as_long_as_its_samples_say_as_in_the_history(demo_engine):
    """A session run faster than real time (`run --fast`) lasted 3 s by the wall clock and 11 min 31 s
    of the finger's time: the home said "3 seconds" while the history said 11.5 minutes."""
    with record_session(demo_engine, "test") as orm:
        last = orm.scalars(select(TherapySession).order_by(TherapySession.started_at.desc())).first()
        last.ended_at, last.recorded_s = last.started_at + timedelta(seconds=3), 691.0
        orm.commit()
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock):
        assert "11 minutes 31 seconds" in text_of(app, "#last"), text_of(app, "#last")


async def test_s_starts_a_session_that_moves_the_finger(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        assert isinstance(app.screen, SessionScreen)
        clock.run_to(3.0)
        await pilot.pause()
        app.screen.refresh_view()
        assert rigs.made[0].true_joint_deg[1] > 5.0  # the PIP is flexing towards the hook fist
        assert "Hook fist" in text_of(app, "#pose") and "Repetition 1 of 10" in text_of(app, "#repetition")
        assert "STOP" in screen_text(app)
        app.screen.action_stop()
        app.screen.action_end()
        clock.release()
        await app.workers.wait_for_complete()


async def test_stop_mid_pose_turns_the_motors_off_at_the_next_tick(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        screen = app.screen
        clock.run_to(4.0)  # moving into the hook fist
        rig, executor = rigs.made[0], screen.executor
        assert not rig.motors_off
        await pilot.press("space")
        clock.run_to(4.01)  # one tick
        assert rig.motors_off
        assert executor.supervisor.action is SafetyAction.HOLD
        await pilot.pause()
        assert [(e.reason, e.action) for e in screen.events] == [("user_stop", SafetyAction.HOLD)]
        screen.refresh_view()
        assert "You pressed STOP" in text_of(app, "#trip")
        clock.run_to(6.0)
        assert rig.motors_off  # and it stays off while waiting for the person
        await pilot.press("e")
        clock.release()
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert isinstance(app.screen, ComfortScreen)


async def test_a_session_whose_screen_is_lost_is_stopped_released_and_recorded(demo_engine):
    """What the terminal watch does, from its own thread, when the terminal goes away mid-move."""
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(4.0)  # moving into the hook fist
        rig = rigs.made[0]
        assert not rig.motors_off and not rig.released()
        stopper = threading.Thread(target=app.stop_unattended_session, args=("the terminal was closed",))
        stopper.start()
        controls = app.screen.executor.controls
        for _ in range(int(HANG_S / 0.001)):  # until the stopper has asked (no tick runs meanwhile)
            if controls.stop is not None:
                break
            time.sleep(0.001)
        clock.run_to(4.01)  # one tick: stopped, and ending, so the release begins at once
        assert app.screen.executor.supervisor.action is SafetyAction.HOLD
        clock.release()
        stopper.join(HANG_S)
        assert not stopper.is_alive(), "the session did not end"
        assert rig.released()  # the plungers are back: the finger is let go, not held
        session, events = last_recorded(demo_engine)
        assert session.status == "tripped" and session.sample_count > 0
        assert ("terminal_lost", "hold") in events and ("user_stop", "hold") not in events


async def test_the_app_closing_mid_session_stops_and_ends_it_but_not_as_the_persons_stop(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(4.0)
        live = app.live_session
        app.exit()  # as when the app fails (Textual's input thread dies with the terminal) or quits
        await pilot.pause()
    assert live.done.wait(HANG_S), "the session did not end"
    assert rigs.made[0].released()
    session, events = last_recorded(demo_engine)
    assert session.status == "tripped" and [r for r, a in events if a == "hold"] == ["app_closed"]


async def test_continue_after_stop_redoes_the_repetition_and_the_session_is_recorded(demo_engine):
    """STOP, C, then STOP and E later: the repetition redone holds poses already done, and the
    record keeps one result per pose (the ending failed with 'UNIQUE constraint failed')."""
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(22.0)  # repetition 1, poses done
        await pilot.press("space")
        clock.run_to(22.05)
        await pilot.press("c")
        clock.run_to(40.0)  # released, back at the start of the repetition, and through a pose again
        assert isinstance(app.screen, SessionScreen)
        await stop_and_end(pilot, clock, 40.0)
        assert isinstance(app.screen, ComfortScreen)
    session, events = last_recorded(demo_engine)
    assert session.status == "stopped" and events == [("user_stop", "hold"), ("user_stop", "hold")]
    with record_session(demo_engine) as orm:
        steps = orm.execute(
            select(StepResult.repetition, StepResult.step).where(StepResult.session_id == session.id)
        ).all()
    assert steps and len(steps) == len(set(steps))


async def _summary_after_rating_pain_on_a_read_only_record(demo_engine) -> str:
    """Run a session to its end, then make the record read-only as the patient rates their pain."""
    from tests.db.faults import RecordFaults

    faults = RecordFaults(demo_engine.url.database)
    app, clock, _ = patient_app(demo_engine)
    try:
        async with running(app, clock) as pilot:
            await pilot.press("s")
            await stop_and_end(pilot, clock, 2.0)
            faults.inject("read-only")
            try:
                await pilot.press("3")
                await pilot.press("enter")
                await pilot.pause()
            finally:
                faults.lift()
            assert isinstance(app.screen, SummaryScreen)
            return text_of(app, "#summary-text")
    finally:
        faults.close()


async def test_a_pain_rating_the_record_cannot_take_is_kept_and_the_summary_says_so(demo_engine):
    said = await _summary_after_rating_pain_on_a_read_only_record(demo_engine)
    assert "kept on this computer" in said and "Saved for your therapist" not in said


async def test_a_pain_rating_that_cannot_be_kept_at_all_is_said_not_crashed_on(demo_engine, monkeypatch):
    from db import spool

    def no_room(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(spool, "write_spool", no_room)
    said = await _summary_after_rating_pain_on_a_read_only_record(demo_engine)
    assert "could not be saved" in said and "tell your therapist" in said


async def test_escape_is_stop_too(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(4.0)
        await pilot.press("escape")
        clock.run_to(4.01)
        assert rigs.made[0].motors_off
        await pilot.press("e")


async def test_a_sensor_dropout_is_explained_with_what_to_do_and_continue_or_end(demo_engine):
    app, clock, _ = patient_app(demo_engine, faults=[Fault("dropout", 2.0, "distal")])
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(2.5)
        await pilot.pause()
        screen = app.screen
        screen.refresh_view()
        trip = text_of(app, "#trip")
        assert "The device could not feel your middle joint and fingertip." in trip, (
            trip
        )  # in plain words, not the check's
        assert "on your hand properly" in trip and "call your therapist" in trip
        keys = text_of(app, "#session-keys")
        assert "Continue" in keys and "End the session" in keys
        await pilot.press("e")
        clock.release()
        await app.workers.wait_for_complete()


async def test_pause_holds_the_motors_and_p_resumes(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(3.0)
        await pilot.press("p")
        clock.run_to(3.02)
        assert rigs.made[0].motors_off and app.screen.executor.paused
        await pilot.pause()
        app.screen.refresh_view()
        assert "Paused" in text_of(app, "#trip")
        await pilot.press("p")
        clock.run_to(3.1)
        assert not app.screen.executor.paused
        await stop_and_end(pilot, clock, 3.2)


async def test_the_comfort_rating_and_note_are_saved_then_the_summary_shows(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await stop_and_end(pilot, clock, 8.0)
        assert isinstance(app.screen, ComfortScreen)
        session_id = app.screen.finished.session_id
        await pilot.press("t")  # ten, then change of mind: three
        await pilot.press("3")
        await pilot.press("n")
        await pilot.press(*"sore")
        await pilot.press("enter")
        await pilot.pause()
        assert isinstance(app.screen, SummaryScreen)
        assert "Pain            3 of 10" in screen_text(app) and "call your therapist" not in screen_text(app)
        assert "Your note       sore" in screen_text(app)  # the patient sees the note went with the session
        assert "at 0:08  You pressed STOP." in screen_text(app)
        with record_session(demo_engine) as orm:
            comfort = orm.scalar(select(ComfortReport).where(ComfortReport.session_id == session_id))
            session = orm.get(TherapySession, session_id)
        assert (comfort.pain, comfort.note) == (3, "sore")
        assert session.status == "stopped" and session.sample_count > 0
        await pilot.press("enter")
        assert isinstance(app.screen, HomeScreen)


async def test_the_session_screen_says_how_the_pose_just_held_went_per_joint(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        screen = app.screen
        clock.run_to(14.0)  # past the first hook fist's hold
        await pilot.pause()
        screen.refresh_view()
        last = screen.executor.last_step
        assert last is not None and last.pose == "hook-fist"
        knuckle, middle, tip = (round(v) for v in last.held_deg)
        asked = [round(v) for v in last.target_deg]
        assert text_of(app, "#note") == (
            f"Last: Hook fist, knuckle {knuckle}° of {asked[0]}°, middle {middle}° of {asked[1]}°, tip {tip}° of {asked[2]}°"
        )
        await stop_and_end(pilot, clock, 14.5)


async def test_the_summary_says_each_joints_held_angle_of_what_was_asked(demo_engine):
    """Per pose, the last time it was held: each joint's angle against its target, as the driver measured."""
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await stop_and_end(pilot, clock, 14.0)  # past the first hook fist's hold
        results = app.screen.finished.outcome.step_results
        await pilot.press("2")
        await pilot.press("enter")
        await pilot.pause()
        assert isinstance(app.screen, SummaryScreen)
        hook = next(r for r in results if r.pose == "hook-fist")
        knuckle, middle, tip = (round(v) for v in hook.held_deg)
        asked = [round(v) for v in hook.target_deg]
        said = f"knuckle {knuckle}° of {asked[0]}°, middle {middle}° of {asked[1]}°, tip {tip}° of {asked[2]}°"
        assert said in screen_text(app)


async def test_q_on_the_home_screen_quits_with_exit_code_0(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("q")
        await pilot.pause()
        assert app.return_code == 0


#: A key as a KeyBar shows it, and the keys Textual binds for it.
KEYS_SHOWN = {"0-9": [str(d) for d in range(10)], "↑ ↓": [], "SPACE": ["space"], "ESC": ["escape"]}


def bound_actions(screen, shown: str) -> list:
    """The methods that the key `shown` on `screen`'s key bar runs (none: the key does nothing)."""
    found = []
    for key in KEYS_SHOWN.get(shown, [shown.lower()]):
        for binding in type(screen).BINDINGS:
            if key in binding.key.split(","):
                namespace, name = (
                    (screen.app, binding.action[4:]) if binding.action.startswith("app.") else (screen, binding.action)
                )
                found.append(getattr(namespace, f"action_{name.split('(')[0]}", None))
    return found


async def test_every_key_shown_on_a_patient_screen_is_bound_to_an_action_that_exists(demo_engine):
    from app.tui.components.keys import KeyBar

    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        seen = [app.screen]
        await pilot.press("h")
        seen.append(app.screen)
        await pilot.press("b")
        await pilot.press("s")
        clock.run_to(1.0)
        await pilot.pause()
        seen.append(app.screen)
        await stop_and_end(pilot, clock, 2.0)
        seen.append(app.screen)
        for screen in seen:
            for bar in screen.query(KeyBar):
                for key, label in bar.keys:
                    if key == "↑ ↓":  # the sessions table's own scrolling
                        continue
                    actions = bound_actions(screen, key)
                    assert actions and all(actions), f"{type(screen).__name__}: {key} {label!r} does nothing"


async def test_history_lists_past_sessions_and_charts_each_joint(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("h")
        chart = text_of(app, "#chart")
        assert "Knuckle (MCP)" in chart and "Middle (PIP)" in chart and "Tip (DIP)" in chart and "→" in chart
        assert app.screen.query_one("#sessions").row_count >= 10
        await pilot.press("b")
        assert isinstance(app.screen, HomeScreen)


async def test_history_gives_each_joints_change_as_the_therapists_review_does(demo_engine):
    from datetime import datetime, timedelta

    from db.progress import patient_progress, period_change

    sessions = patient_progress(
        demo_engine, "demo-001", datetime(1970, 1, 1, tzinfo=UTC), NOW + timedelta(days=1), now=NOW
    ).sessions
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("h")
        chart = text_of(app, "#chart")
    for joint in ("mcp", "pip", "dip"):
        change = period_change(sessions, lambda s, joint=joint: s.flexion_max_deg[joint])
        assert change.sessions == 5 and f"{change.start:.0f}° → {change.end:.0f}°" in chart, (joint, chart)
    # and the screen says what the two numbers are: medians of the first and the last five, not two sessions
    assert "The numbers: your usual best in your first 5 completed sessions → in your last 5." in chart


# -- a prescription changed outside the therapist's app ---------------------------------------

TAMPERING = {
    "a protocol version's limit": "UPDATE protocol_versions SET content = json_set(content, '$.range_limits.pip.max_deg', 110)",
    "an assignment's zone": "UPDATE assignments SET timezone = 'UTC'",
}


def sessions_recorded(engine) -> int:
    with record_session(engine) as orm:
        return len(orm.scalars(select(TherapySession.id)).all())


@pytest.mark.parametrize("change", TAMPERING.values(), ids=TAMPERING.keys())
async def test_a_prescription_changed_in_the_file_is_refused_in_plain_words_and_nothing_moves(demo_engine, change):
    with demo_engine.begin() as connection:
        connection.execute(text(change))
    before = sessions_recorded(demo_engine)
    rigs = SpiedRigs()
    app, clock, _ = patient_app(demo_engine, rigs=rigs)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await pilot.pause()
        assert isinstance(app.screen, HomeScreen)
        assert text_of(app, "#problem") == PATIENT_MESSAGE
        assert app.screen.query_one("#problem").has_class("refused")
    assert rigs.commanded == []
    assert sessions_recorded(demo_engine) == before
    with record_session(demo_engine) as orm:
        refusals = orm.scalars(select(AuditEntry).where(AuditEntry.action == "refused")).all()
    assert [r.table_name for r in refusals] == ["assignments"] and "does not verify" in refusals[0].changes["why"]


async def test_a_session_whose_prescription_is_no_longer_in_force_is_said_so_and_nothing_moves(demo_engine):
    with record_session(demo_engine, "setup") as orm:  # ended in the record after the home screen read it
        orm.scalars(select(Assignment)).one().ends_at = datetime(2026, 1, 9, tzinfo=UTC)
        orm.commit()
    rigs = SpiedRigs()
    app, clock, _ = patient_app(demo_engine, rigs=rigs)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await pilot.pause()
        assert isinstance(app.screen, HomeScreen) and text_of(app, "#problem") == NOT_PRESCRIBED_MESSAGE
    assert rigs.commanded == []


# -- nothing in the patient app can change a protocol or a limit -------------------------------

PATIENT_MODULES = [
    "app/tui/patient_app.py",
    "app/tui/patient_data.py",
    "app/tui/live_session.py",
    "app/tui/handles.py",
    "app/tui/messages.py",
    "app/tui/clinic_sync.py",
    *[
        f"app/tui/components/{name}.py"
        for name in ("home", "session_screen", "comfort", "summary", "history", "keys", "enrol")
    ],
]
WRITES = {
    "store_protocol_version",
    "assign_protocol",
    "update_patient",
    "add_patient",
    "protocol_to_toml",
    "prescribe_protocol",
    "change_assignment",
    "end_assignment",
    "sign_protocol_version",
    "sign_assignment",
    "set_up_first_admin",
    "add_account",
    "reset_passphrase",
    "set_disabled",
    "unlock",
    "ProtocolEditor",
    "AssignPane",
    "CliniciansPane",
}
PATIENT_ACTIONS = {"start", "history", "app.quit", "stop", "pause", "continue", "end", "note", "save", "home", "back"}


def test_the_patient_app_code_names_no_write_to_protocols_limits_or_prescriptions():
    root = Path(__file__).resolve().parents[2]
    for module in PATIENT_MODULES:
        names = {node.id for node in ast.walk(ast.parse((root / module).read_text())) if isinstance(node, ast.Name)}
        names |= {
            alias.name
            for node in ast.walk(ast.parse((root / module).read_text()))
            if isinstance(node, ast.ImportFrom)
            for alias in node.names
        }
        assert not names & WRITES, f"{module} uses {names & WRITES}"


async def test_no_key_or_field_in_the_patient_app_edits_a_protocol_and_a_session_writes_none(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    with record_session(demo_engine) as orm:
        versions_before = orm.scalars(select(ProtocolVersion.content_sha256)).all()
    async with running(app, clock) as pilot:
        seen = []
        seen.append(app.screen)
        await pilot.press("h")
        seen.append(app.screen)
        await pilot.press("b")
        await pilot.press("s")
        seen.append(app.screen)
        await stop_and_end(pilot, clock, 2.0)
        seen.append(app.screen)
        await pilot.press("5")
        await pilot.press("enter")
        await pilot.pause()
        seen.append(app.screen)
        for screen in seen:
            actions = {binding.action.split("(")[0] for binding in type(screen).BINDINGS}
            assert actions <= PATIENT_ACTIONS | {"pain"}, f"{type(screen).__name__}: {actions - PATIENT_ACTIONS}"
            inputs = list(screen.query("Input"))
            assert all(w.id == "note" for w in inputs), f"{type(screen).__name__} has an input field"
    with record_session(demo_engine) as orm:
        assert orm.scalars(select(ProtocolVersion.content_sha256)).all() == versions_before
        patient_writes = orm.scalars(select(AuditEntry.table_name).where(AuditEntry.actor == "patient demo-001")).all()
    assert set(patient_writes) <= {"sessions", "comfort_reports"}


# -- sync with the clinic, in the background ------------------------------------------------------


def linked_to_a_clinic(engine, last_sync_at=None) -> None:
    """The home record's clinic link, as enrolment leaves it (written directly: these tests use no
    server), pinning the demo record's root key as the clinic's, so its prescriptions are the clinic's
    (a linked record records no session of prescriptions signed under another root)."""
    from db.models import ClinicianKey, ClinicLink

    with record_session(engine) as orm:
        root = orm.scalar(select(ClinicianKey.public_key).where(ClinicianKey.trusted_by_key_id.is_(None)))
        orm.add(
            ClinicLink(
                id=1,
                server_url="https://clinic.example:8443",
                device_token="token",
                patient_identifier="demo-001",
                root_public_key=root,
                enrolled_at=NOW - timedelta(days=2),
                last_sync_at=last_sync_at,
            )
        )
        orm.commit()


class FakeClinic:
    """A sync as app.sync_client's ends one (the outcome noted on the link); it notes whether a
    session was running when it started, and can be held until the test lets it end."""

    def __init__(self, outcome: str = "synced", held: bool = False) -> None:
        self.outcome, self.started = outcome, []
        self.in_session_seen: list[bool] = []  # at its end, whether the event said a session runs
        self.go_on = threading.Event()
        if not held:
            self.go_on.set()

    def __call__(self, engine, in_session: threading.Event) -> None:
        from db.sync import note_sync

        self.started.append(in_session.is_set())
        assert self.go_on.wait(HANG_S)
        self.in_session_seen.append(in_session.is_set())
        if self.outcome == "synced":
            note_sync(engine, NOW)
        elif self.outcome == "unreachable":
            note_sync(engine, NOW, error="server unreachable: ConnectError: [Errno 111] Connection refused")
        elif self.outcome == "refused":  # as app.sync_client notes a session the clinic refused
            note_sync(
                engine, NOW, error="session 5f3c0a1e-0000-4000-8000-000000000000 refused: HTTP 400: protocol_version"
            )
        else:
            note_sync(engine, NOW, error="this device was revoked by the clinic: ask your therapist", revoked=True)


def synced_app(engine, fake, rigs=None):
    clock = PacedClock()
    app = make_patient_app(
        AppSettings(patient="demo-001"),
        engine=engine,
        rig_factory=rigs or Rigs(),
        clock_factory=lambda: clock,
        now=lambda: NOW,
        sync=fake,
    )
    return app, clock


async def settled(pilot) -> None:
    await pilot.app.workers.wait_for_complete()
    await pilot.pause()


async def test_without_a_clinic_link_nothing_syncs_and_home_says_nothing_of_it(demo_engine):
    fake = FakeClinic()
    app, clock = synced_app(demo_engine, fake)
    async with running(app, clock) as pilot:
        await settled(pilot)
        assert fake.started == [] and not app.screen.query_one("#sync").display
        assert "clinic" not in screen_text(app)


@pytest.mark.parametrize(
    ("outcome", "line"),
    [
        ("synced", "Last synced with your clinic today at 08:30."),
        (
            "unreachable",
            "Last synced with your clinic yesterday at 19:00. Could not reach the clinic, will try again later.",
        ),
        (
            "refused",
            "Last synced with your clinic yesterday at 19:00. "
            "The clinic did not take everything from this device: ask your therapist.",
        ),
        ("revoked", "This device is no longer linked to your clinic: ask your therapist."),
    ],
)
async def test_a_linked_record_syncs_at_the_start_and_home_says_how_it_went(demo_engine, outcome, line):
    from zoneinfo import ZoneInfo

    yesterday = datetime(2026, 1, 7, 19, tzinfo=ZoneInfo("Europe/Berlin"))
    linked_to_a_clinic(demo_engine, last_sync_at=yesterday)
    fake = FakeClinic(outcome, held=True)
    app, clock = synced_app(demo_engine, fake)
    async with running(app, clock) as pilot:
        await pilot.pause()
        assert text_of(app, "#sync") == "Last synced with your clinic yesterday at 19:00."  # until this one ends
        fake.go_on.set()
        await settled(pilot)
        assert fake.started == [False] and text_of(app, "#sync") == line
        assert "Start the next session" in screen_text(app)  # and nothing else changed on the home screen


async def test_a_record_never_synced_says_so(demo_engine):
    linked_to_a_clinic(demo_engine)
    app, clock = synced_app(demo_engine, FakeClinic("unreachable"))
    async with running(app, clock) as pilot:
        assert text_of(app, "#sync") == "Not synced with your clinic yet."
        await settled(pilot)
        assert text_of(app, "#sync") == "Could not reach the clinic, will try again later."


async def test_it_syncs_after_each_session_never_during_one_and_a_sync_under_way_is_told_to_stop(demo_engine):
    linked_to_a_clinic(demo_engine)
    fake = FakeClinic(held=True)
    app, clock = synced_app(demo_engine, fake)
    async with running(app, clock) as pilot:
        await pilot.pause()
        assert fake.started == [False]  # the start's sync, still under way
        await pilot.press("s")
        assert isinstance(app.screen, SessionScreen)
        clock.run_to(3.0)  # the session moves without waiting for the sync
        fake.go_on.set()
        for _ in range(int(HANG_S / 0.01)):
            if fake.in_session_seen:
                break
            await asyncio.sleep(0.01)
        assert fake.in_session_seen == [True]  # told a session runs: the real client stops at its next request
        clock.run_to(4.0)
        assert fake.started == [False]  # nothing started during the session
        await stop_and_end(pilot, clock, 4.0)
        await settled(pilot)
        assert isinstance(app.screen, ComfortScreen)
        assert fake.started == [False, False]  # the session is recorded: sent at once, before the pain rating
        await pilot.press("3", "enter")
        await pilot.pause()
        await pilot.press("enter")  # the summary: home
        await settled(pilot)
        assert isinstance(app.screen, HomeScreen)
        assert fake.started == [False, False, False]  # home again: the pain rating follows
        assert text_of(app, "#sync") == "Last synced with your clinic today at 08:30."


def clinic_sessions(clinic, patient: str) -> int:
    from db.models import Patient

    with record_session(clinic) as orm:
        return len(orm.scalars(select(TherapySession.id).join(Patient).where(Patient.identifier == patient)).all())


async def test_with_the_real_client_the_start_sends_the_waiting_session_and_home_says_so(world):
    """pat-a's home has a session the clinic has not had yet; the app's own sync (app.sync_client) sends it."""
    assert clinic_sessions(world.clinic, PATIENT_A) == 0
    clock = PacedClock()
    app = make_patient_app(
        AppSettings(patient=PATIENT_A), engine=world.home_a, rig_factory=Rigs(), clock_factory=lambda: clock
    )
    async with running(app, clock) as pilot:
        await settled(pilot)
        assert text_of(app, "#sync").startswith("Last synced with your clinic today at ")
    assert clinic_sessions(world.clinic, PATIENT_A) == 1


def test_a_sync_stopped_for_a_session_sends_nothing_and_the_next_sends_it_all(world):
    from app.tui.clinic_sync import IN_SESSION, clinic_sync
    from db.sync import clinic_link

    in_session = threading.Event()
    in_session.set()
    clinic_sync(world.home_a, in_session)
    assert clinic_sessions(world.clinic, PATIENT_A) == 0 and IN_SESSION in clinic_link(world.home_a).last_error
    in_session.clear()
    clinic_sync(world.home_a, in_session)
    assert clinic_sessions(world.clinic, PATIENT_A) == 1 and clinic_link(world.home_a).last_error is None


# -- the first start: link this computer to the clinic ------------------------------------------------


def fresh_install_app(url: str):
    """The patient app as a fresh install starts it: an empty record, no --patient, no --demo."""
    clock = PacedClock()
    engine = open_database(url)
    app = make_patient_app(AppSettings(), engine=engine, rig_factory=Rigs(), clock_factory=lambda: clock)
    return app, clock, engine


async def type_in(pilot, server: str = "", code: str = "", ca_file: str = "") -> None:
    """Fill the enrolment form as typed and press Enter in its last field."""
    screen = pilot.app.screen
    for field, value in (("#enrol-server", server), ("#enrol-code", code), ("#enrol-ca", ca_file)):
        screen.query_one(field).value = value
    screen.query_one("#enrol-ca").focus()
    await pilot.press("enter")
    await settled(pilot)


def the_problem(app) -> str:
    return " ".join(text_of(app, "#enrol-problem").split())


async def test_a_fresh_install_opens_on_the_enrolment_form_which_checks_what_is_typed(empty_record, tmp_path):
    from app.tui.components import enrol
    from app.tui.components.keys import KeyBar

    app, clock, engine = fresh_install_app(empty_record)
    async with running(app, clock) as pilot:
        screen = app.screen
        assert isinstance(screen, enrol.EnrolScreen) and app.handle is None
        assert "Link this computer to your clinic" in screen_text(app)
        for key, label in screen.query_one(KeyBar).keys:
            actions = bound_actions(screen, key)
            assert actions and all(actions), f"{key} {label!r} does nothing"
        assert {w.id for w in screen.query("Input")} == {"enrol-server", "enrol-code", "enrol-ca"}
        for typed, problem in (
            ({}, enrol.NO_ADDRESS),
            ({"server": "http://clinic.example"}, enrol.BAD_ADDRESS),
            ({"server": "clinic.example:8443"}, enrol.NO_CODE),
            ({"server": "clinic.example:8443", "code": "K7QM-2XDA-9TRH"}, enrol.BAD_CODE),
            ({"server": "clinic.example:8443", "code": "K7QM-2XDA-9TRH-CP4U"}, enrol.BAD_CODE),  # no U in a code
            (
                {"server": "clinic.example:8443", "code": "k7qm 2xda 9trh cp4w", "ca_file": str(tmp_path)},
                f"The certificate file {tmp_path}: not a regular file (a folder, device, FIFO or socket).",
            ),
        ):
            await type_in(pilot, **typed)
            assert isinstance(app.screen, enrol.EnrolScreen) and the_problem(app) == " ".join(problem.split())
        assert screen.query_one("#enrol-code").value == "k7qm 2xda 9trh cp4w"  # as typed: nothing is cleared
    from db.sync import clinic_link

    assert clinic_link(engine) is None
    engine.dispose()


async def test_a_refused_code_an_untrusted_certificate_and_no_answer_each_say_so_and_the_form_stays(
    world, empty_record
):
    from app.tui.components import enrol
    from db.devices import list_devices
    from db.sync import clinic_link
    from tests.throwaway_tls import free_port

    ca_file, devices_before = str(world.tls.ca_file), len(list_devices(world.clinic))
    good = clinic_world.code_for(world.clinic, PATIENT_A)
    app, clock, engine = fresh_install_app(empty_record)
    async with running(app, clock) as pilot:
        await type_in(pilot, world.server.url, "AAAA-BBBB-CCCC-DDDD", ca_file)
        assert isinstance(app.screen, enrol.EnrolScreen) and the_problem(app) == " ".join(enrol.CODE_REFUSED.split())
        assert app.focused is app.screen.query_one("#enrol-code")
        await type_in(pilot, world.server.url, good)  # no certificate file: the system's CAs do not know this one
        assert the_problem(app) == " ".join(enrol.UNTRUSTED.split())
        nobody = f"https://127.0.0.1:{free_port()}"
        await type_in(pilot, nobody, good, ca_file)
        assert the_problem(app) == " ".join(enrol.UNREACHABLE.format(url=nobody).split())
        assert isinstance(app.screen, enrol.EnrolScreen) and app.handle is None
        assert app.screen.query_one("#enrol-server").value == nobody
        assert "Traceback" not in screen_text(app)
    assert clinic_link(engine) is None and len(list_devices(world.clinic)) == devices_before
    engine.dispose()


async def test_a_good_code_links_the_record_and_home_shows_todays_prescription(world, empty_record):
    from app.tui.components.enrol import EnrolScreen
    from db.devices import list_devices
    from db.sync import clinic_link

    code = clinic_world.code_for(world.clinic, PATIENT_A)
    app, clock, engine = fresh_install_app(empty_record)
    async with running(app, clock) as pilot:
        assert isinstance(app.screen, EnrolScreen)
        # As read out over the phone and typed: small letters, spaces for the dashes, an O for the zero.
        typed = code.lower().replace("-", " ").replace("0", "o")
        await type_in(pilot, world.server.url.removeprefix("https://"), typed, str(world.tls.ca_file))
        await settled(pilot)
        assert isinstance(app.screen, HomeScreen), screen_text(app)
        assert app.handle.patient_id == PATIENT_A
        assert "Good" in text_of(app, "#greeting") and "Ann" in text_of(app, "#greeting")
        assert "tendon-glide-short v2" in text_of(app, "#today")
        assert text_of(app, "#sync").startswith("Last synced with your clinic today at ")
        assert "Start the next session" in screen_text(app)
    link = clinic_link(engine)
    assert (link.patient_identifier, link.server_url, link.ca_pem) == (PATIENT_A, world.server.url, world.tls.ca_pem)
    assert [d.patient_identifier for d in list_devices(world.clinic)].count(PATIENT_A) == 2  # the laptop's and this
    engine.dispose()
    # The next start opens the patient's home at once: the record has its patient now.
    again, clock, engine = fresh_install_app(empty_record)
    async with running(again, clock) as pilot:
        await settled(pilot)
        assert isinstance(again.screen, HomeScreen) and again.handle.patient_id == PATIENT_A
    engine.dispose()


async def test_a_linked_record_whose_first_fetch_failed_fetches_on_enter_then_opens_home(world, empty_record):
    from app.sync_client import enrol
    from app.tui.components import enrol as enrol_screen
    from tests.app.clinic_world import point_home_at
    from tests.throwaway_tls import free_port

    engine = open_database(empty_record)
    enrol(engine, world.server.url, clinic_world.code_for(world.clinic, PATIENT_A), world.tls.ca_file)
    point_home_at(engine, f"https://127.0.0.1:{free_port()}")  # the clinic out of reach for the first fetch
    engine.dispose()
    app, clock, engine = fresh_install_app(empty_record)
    async with running(app, clock) as pilot:
        await settled(pilot)
        screen = app.screen
        assert isinstance(screen, enrol_screen.EnrolScreen) and not screen.query_one("#enrol-form").display
        assert the_problem(app) == " ".join(enrol_screen.NOT_FETCHED.split())
        assert "Try again" in screen_text(app)
        point_home_at(engine, world.server.url)
        await pilot.press("enter")
        await settled(pilot)
        assert isinstance(app.screen, HomeScreen) and "tendon-glide-short v2" in text_of(app, "#today")
    engine.dispose()


def test_a_clinics_new_record_with_a_clinician_but_no_patient_is_no_fresh_install(jane_template, tmp_path):
    """The first start is for a home computer: a clinic's record is told to add a patient, as before."""
    from app.tui.patient_data import first_start
    from db.errors import InvalidRecordError
    from tests.app.apps_support import copy_database

    engine = open_database(copy_database(jane_template, tmp_path))
    assert first_start(engine, None, demo=False) is None
    with pytest.raises(InvalidRecordError, match="no patient in the record"):
        make_patient_app(AppSettings(), engine=engine)
    engine.dispose()


# -- under real hands: capitals, Ctrl+C, Ctrl+Q -------------------------------------------------


async def test_capital_letters_do_what_the_keys_on_screen_say(demo_engine):
    """Caps Lock on, or Shift held: the terminal sends S, not s."""
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("H")
        assert "Your sessions" in screen_text(app)
        await pilot.press("B")
        assert isinstance(app.screen, HomeScreen)
        await pilot.press("S")
        assert isinstance(app.screen, SessionScreen)
        clock.run_to(3.0)
        await pilot.press("P")
        clock.run_to(3.02)
        await pilot.pause()
        app.screen.refresh_view()
        assert rigs.made[0].motors_off and "Paused" in text_of(app, "#trip")
        await pilot.press("P")
        clock.run_to(3.1)
        await pilot.press("space")
        clock.run_to(3.15)
        await pilot.pause()
        app.screen.refresh_view()
        assert "You pressed STOP" in text_of(app, "#trip")
        await pilot.press("C")
        clock.run_to(3.2)
        await pilot.pause()
        app.screen.refresh_view()
        assert not app.screen.query_one("#trip").display  # continued: the device moves again
        await pilot.press("space")
        clock.run_to(3.25)
        await pilot.press("E")
        clock.release()
        await app.workers.wait_for_complete()
        await pilot.pause()
        assert isinstance(app.screen, ComfortScreen)
        await pilot.press("T")
        assert "Your pain: 10 of 10" in screen_text(app)
        await pilot.press("N")
        await pilot.press(*"Sore", "enter")
        await pilot.pause()
        assert isinstance(app.screen, SummaryScreen)
        await pilot.press("H")
        assert isinstance(app.screen, HomeScreen)
        await pilot.press("Q")
        await pilot.pause()
        assert app.return_code == 0
    session, _ = last_recorded(demo_engine)
    with record_session(demo_engine) as orm:
        comfort = orm.scalar(select(ComfortReport).where(ComfortReport.session_id == session.id))
    assert (comfort.pain, comfort.note) == (10, "Sore")


async def test_ctrl_c_during_a_session_is_stop_not_a_quit_hint(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        screen = app.screen
        clock.run_to(4.0)  # moving into the hook fist
        assert not rigs.made[0].motors_off
        await pilot.press("ctrl+c")
        clock.run_to(4.01)  # one tick
        assert rigs.made[0].motors_off and screen.executor.supervisor.action is SafetyAction.HOLD
        await pilot.pause()
        screen.refresh_view()
        assert [(e.reason, e.action) for e in screen.events] == [("user_stop", SafetyAction.HOLD)]
        assert "You pressed STOP" in text_of(app, "#trip") and "quit" not in screen_text(app).lower()
        assert app.screen is screen and app.return_code is None
        await pilot.press("e")
        clock.release()
        await app.workers.wait_for_complete()


async def test_ctrl_c_at_home_quits_as_q_does(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("ctrl+c")
        await pilot.pause()
        assert app.return_code == 0


async def test_ctrl_q_during_a_session_stops_the_motors_records_why_then_quits(demo_engine):
    app, clock, rigs = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        screen = app.screen
        clock.run_to(4.0)
        rig = rigs.made[0]
        await pilot.press("ctrl+q")
        clock.run_to(4.01)  # one tick: stopped, and ending, so the release begins at once
        assert screen.executor.supervisor.action is SafetyAction.HOLD
        assert app.return_code is None  # not quit before the session is recorded
        await pilot.pause()
        screen.refresh_view()
        assert "then the app closes" in text_of(app, "#trip")
        clock.release()
        # The app quits once the session is recorded (its worker may be cancelled by then):
        # wait for that, not for the workers.
        for _ in range(int(HANG_S / 0.01)):
            if app.return_code is not None:
                break
            await asyncio.sleep(0.01)
        assert app.return_code == 0
    assert rig.released()
    session, _ = last_recorded(demo_engine)
    with record_session(demo_engine) as orm:
        events = orm.scalars(select(SafetyEventRow).where(SafetyEventRow.session_id == session.id)).all()
    assert session.status == "tripped" and session.ended_at is not None
    assert [(e.reason, e.message) for e in events] == [
        (
            "app_closed",
            "The app was closed during the session (Ctrl+Q). The motors were stopped and the device let go of the finger.",
        )
    ]


async def test_pain_of_10_tells_the_patient_to_call_their_therapist(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock) as pilot:
        await pilot.press("s")
        await stop_and_end(pilot, clock, 2.0)
        await pilot.press("9")
        assert "call your therapist" not in screen_text(app)
        await pilot.press("t")
        assert "Pain 10 of 10: please call your therapist today." in text_of(app, "#chosen")
        await pilot.press("enter")
        await pilot.pause()
        assert isinstance(app.screen, SummaryScreen)
        assert "Pain 10 of 10: please call your therapist today." in text_of(app, "#summary-text")


async def test_the_summary_counts_a_trip_that_names_two_joints_as_one_stop(demo_engine):
    """The fingertip's sensor drops out: the supervisor records the middle joint and the fingertip
    at one tick, and the patient saw one stop."""
    app, clock, _ = patient_app(demo_engine, faults=[Fault("dropout", 2.0, "distal")])
    async with running(app, clock) as pilot:
        await pilot.press("s")
        clock.run_to(2.5)
        await pilot.press("e")
        clock.release()
        await app.workers.wait_for_complete()
        await pilot.pause()
        await pilot.press("3", "enter")
        await pilot.pause()
        summary = text_of(app, "#summary-text")
    _, events = last_recorded(demo_engine)
    assert len([r for r, a in events if a != "warn"]) >= 2  # the record keeps every joint's event
    listed = [line for line in summary.splitlines() if line.strip().startswith("at ")]
    assert "Stops           1" in summary and len(listed) == 1, summary
    assert "middle joint and fingertip" in listed[0]


async def test_at_60_by_20_the_stop_line_and_the_paused_message_stay_on_screen(demo_engine):
    app, clock, _ = patient_app(demo_engine)
    async with running(app, clock, size=(60, 20)) as pilot:
        await pilot.press("s")
        clock.run_to(3.0)
        await pilot.pause()
        app.screen.refresh_view()
        await pilot.pause()
        seen = terminal_lines(app)
        assert any("STOP:  press SPACE  or  ESC" in line for line in seen), "\n".join(seen)
        bars = [line for line in seen if "(MCP)" in line or "(PIP)" in line or "(DIP)" in line]
        assert len(bars) == 3 and all("target" in line for line in bars), "\n".join(seen)  # no bar wraps
        await pilot.press("p")
        clock.run_to(3.02)
        await pilot.pause()
        app.screen.refresh_view()
        await pilot.pause()
        seen = "\n".join(terminal_lines(app))
        assert "Paused. The motors are off." in seen and "STOP:  press SPACE  or  ESC" in seen, seen
        assert "Resume" in seen and "End the session" in seen, seen
        await stop_and_end(pilot, clock, 3.1)
