"""Prescriptions of the chosen patient: those in force, in words, to end or change; and a form
for a new one (a stored or built-in protocol version on a preset schedule or any RRULE).

Ending or changing keeps the rows as history (db.store.end_assignment, change_assignment);
the same prescription twice while one is in force is refused by the record. Every write is
signed with the logged-in clinician's key (`handle.signer`): the patient's app checks it.
"""

from __future__ import annotations

import json
from datetime import date, datetime, time, timedelta

from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import Button, Input, Label, OptionList, Select, Static
from textual.widgets.option_list import Option

from app.tui.components.patients import prescription_lines
from app.tui.handles import ClinicHandle
from app.tui.messages import AssignmentsChanged
from app.tui.plain import as_typed, plain
from protocols import list_builtin_protocols, load_builtin_protocol

CUSTOM = "custom"
BUILT_IN = "built-in:"  # the prefix of a built-in protocol's choice, stored when assigned
PRESETS = [
    ("3 times a day (9:00, 14:00, 19:00)", "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0;BYSECOND=0"),
    ("twice a day (9:00, 18:00)", "FREQ=DAILY;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"),
    ("once a day (10:00)", "FREQ=DAILY;BYHOUR=10;BYMINUTE=0;BYSECOND=0"),
    ("weekdays, twice a day (9:00, 18:00)", "FREQ=WEEKLY;BYDAY=MO,TU,WE,TH,FR;BYHOUR=9,18;BYMINUTE=0;BYSECOND=0"),
    ("every other day (10:00)", "FREQ=DAILY;INTERVAL=2;BYHOUR=10;BYMINUTE=0;BYSECOND=0"),
]


class AssignPane(Vertical):
    def __init__(self, handle: ClinicHandle) -> None:
        super().__init__(classes="form")
        self.handle = handle
        self.patient: str | None = None

    def compose(self) -> ComposeResult:
        yield Static("Choose a patient on the Patients tab (F1).", id="a-patient", classes="title")
        yield Static("In force (select one to end or change it)", classes="subtitle")
        yield OptionList(id="a-prescriptions")
        with Horizontal(classes="row"):
            yield Label("First day without it")
            yield Input(compact=True, id="a-end-day", placeholder="YYYY-MM-DD")
            yield Button("End it", compact=True, id="a-end")
            yield Button("Change it to the one below", compact=True, id="a-change")
        yield Static("New prescription", classes="subtitle")
        with Horizontal(classes="row"):
            yield Label("Protocol version")
            yield Select([], compact=True, id="a-version", prompt="choose a protocol version")
        with Horizontal(classes="row"):
            yield Label("Schedule")
            yield Select(
                [(label, rule) for label, rule in PRESETS] + [("custom RRULE (type below)", CUSTOM)],
                compact=True,
                id="a-preset",
                value=PRESETS[0][1],
                allow_blank=False,
            )
        with Horizontal(classes="row"):
            yield Label("RRULE (RFC 5545)")
            yield Input(PRESETS[0][1], compact=True, id="a-rrule")
        with Horizontal(classes="row"):
            yield Label("First day (YYYY-MM-DD)")
            yield Input(compact=True, id="a-start")
            yield Label("Last day (YYYY-MM-DD)", classes="second")
            yield Input(compact=True, id="a-end-last", placeholder="optional")
        with Horizontal(classes="row"):
            yield Label("Time zone (IANA)")
            yield Input(compact=True, id="a-timezone", placeholder="e.g. Europe/Paris")
        yield Static(id="a-words", classes="help")
        yield Button("Assign", id="a-assign", variant="primary", compact=True)
        yield Static(id="a-status", classes="status")

    def on_mount(self) -> None:
        self._set_zone(self.handle.timezone)
        self.reload_versions()

    def _set_zone(self, zone_name: str) -> None:
        """The form's zone, and its days from today there."""
        self.query_one("#a-timezone", Input).value = zone_name
        self.query_one("#a-start", Input).value = self._today().isoformat()
        self.query_one("#a-end-day", Input).value = self._today().isoformat()

    def _today(self) -> date:
        """Today in the form's time zone (the clinic's while the zone typed is not one)."""
        from zoneinfo import ZoneInfo

        from db.errors import RecordError
        from db.store import check_timezone

        try:
            zone = check_timezone(self.query_one("#a-timezone", Input).value.strip())
        except RecordError:
            zone = ZoneInfo(self.handle.timezone)
        return self.handle.now().astimezone(zone).date()

    def reload_versions(self) -> None:
        """Every stored version, and each built-in one not stored yet (stored when assigned)."""
        from db import protocol_versions
        from db.prescriptions import content_sha256

        stored = protocol_versions(self.handle.engine)
        choices = [(f"{as_typed(v.name)} v{v.version}", v.id) for v in stored]
        digests = {v.content_sha256 for v in stored}
        for name in list_builtin_protocols():
            protocol = load_builtin_protocol(name)
            if content_sha256(name, protocol.version, _content(protocol)) not in digests:
                choices.append((f"{name} v{protocol.version} (built in)", BUILT_IN + name))
        select = self.query_one("#a-version", Select)
        chosen = select.value
        select.set_options([(plain(said), value) for said, value in sorted(choices, key=lambda choice: choice[0])])
        if chosen in [value for _, value in choices]:
            select.value = chosen

    def show_patient(self, identifier: str) -> None:
        from db import get_patient

        self.patient = identifier
        patient = get_patient(self.handle.engine, identifier)
        self.query_one("#a-patient", Static).update(
            plain(f"Prescriptions of {as_typed(patient.name)} ({as_typed(identifier)})")
        )
        self._status("")
        assignments = self.reload_prescriptions()
        self._set_zone(assignments[-1].timezone if assignments else self.handle.timezone)  # the clinic's: a first

    def reload_prescriptions(self) -> list:
        """List the patient's prescriptions in force; return all their assignments, oldest first."""
        from db import patient_assignments

        now = self.handle.now()
        prescriptions = self.query_one("#a-prescriptions", OptionList)
        prescriptions.clear_options()
        assignments = patient_assignments(self.handle.engine, self.patient)
        in_force = [a for a in assignments if a.ends_at is None or a.ends_at > now]
        prescriptions.add_options(
            Option(plain(f"#{a.id} {prescription_lines(a, now).strip()}"), id=str(a.id)) for a in in_force
        )
        if not in_force:
            prescriptions.add_option(Option("none", disabled=True))
        prescriptions.highlighted = None
        return assignments

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "a-preset" and event.value not in (CUSTOM, Select.NULL):
            self.query_one("#a-rrule", Input).value = event.value
        self._say_schedule()

    def on_input_changed(self, event: Input.Changed) -> None:
        if event.input.id in ("a-rrule", "a-start", "a-end-last", "a-timezone"):
            self._say_schedule()

    def _say_schedule(self) -> None:
        """The form's schedule in words, as it will be stored, or what is wrong with it."""
        from db.errors import RecordError
        from db.schedule_rules import next_sessions, schedule_in_words, sessions_in_words

        words = self.query_one("#a-words", Static)
        try:
            rule, starts, ends, zone_name = self._schedule()
            upcoming = next_sessions(rule, starts, ends, zone_name, max(starts, self.handle.now()))
        except (ValueError, RecordError) as problem:
            words.update(plain(problem))
            return
        words.update(plain(f"{schedule_in_words(rule, starts, ends, zone_name)}\nfirst: {sessions_in_words(upcoming)}"))

    def _schedule(self) -> tuple[str, datetime, datetime | None, str]:
        """(rule, start, end, zone) from the form; ValueError or RecordError naming the field."""
        from zoneinfo import ZoneInfo

        from db.schedule_rules import check_rule
        from db.store import check_timezone

        zone_name = self.query_one("#a-timezone", Input).value.strip()
        check_timezone(zone_name)
        zone = ZoneInfo(zone_name)
        first = _day(self.query_one("#a-start", Input).value, "First day")
        last_text = self.query_one("#a-end-last", Input).value.strip()
        starts = datetime.combine(first, time(0), tzinfo=zone)
        ends = datetime.combine(_day(last_text, "Last day"), time(23, 59, 59), tzinfo=zone) if last_text else None
        rule = self.query_one("#a-rrule", Input).value.strip()
        check_rule(rule, starts, ends, zone_name)
        return rule, starts, ends, zone_name

    def on_option_list_option_highlighted(self, event: OptionList.OptionHighlighted) -> None:
        """Put the chosen prescription in the form, to change it from there."""
        from db.audit import record_session
        from db.models import Assignment

        if event.option.id is None:
            return
        with record_session(self.handle.engine) as orm:
            chosen = orm.get(Assignment, int(event.option.id))
        self.query_one("#a-version", Select).value = chosen.protocol_version_id
        rules = [rule for _, rule in PRESETS]
        self.query_one("#a-preset", Select).value = chosen.rrule if chosen.rrule in rules else CUSTOM
        self.query_one("#a-rrule", Input).value = as_typed(chosen.rrule)
        self.query_one("#a-timezone", Input).value = as_typed(chosen.timezone)
        self.query_one("#a-start", Input).value = (self._today() + timedelta(days=1)).isoformat()

    def on_button_pressed(self, event: Button.Pressed) -> None:
        actions = {"a-assign": self.assign, "a-end": self.end, "a-change": self.change}
        if event.button.id in actions:
            actions[event.button.id]()

    def _chosen(self) -> int | None:
        prescriptions = self.query_one("#a-prescriptions", OptionList)
        option = prescriptions.highlighted_option
        if option is None or option.id is None:
            self._status("Choose the prescription in the list first.")
            return None
        return int(option.id)

    def _status(self, text: str) -> None:
        self.query_one("#a-status", Static).update(plain(text))

    def _written(self, text: str) -> None:
        self._status(text)
        self.reload_versions()
        self.reload_prescriptions()
        self.post_message(AssignmentsChanged(self.patient))

    def end(self) -> None:
        from db import end_assignment
        from db.errors import RecordError
        from db.schedule_rules import day_in_words

        assignment = self._chosen()
        if assignment is None:
            return
        try:
            day = _day(self.query_one("#a-end-day", Input).value, "First day without it")
            end_assignment(self.handle.engine, assignment, day, signer=self.handle.signer, now=self.handle.now())
        except (ValueError, RecordError) as problem:
            self._status(str(problem))
            return
        since = "now" if day == self._today() else day_in_words(day)
        self._written(f"Ended assignment {assignment}: no session from {since} on.")

    def change(self) -> None:
        from db import change_assignment
        from db.errors import RecordError
        from db.schedule_rules import day_in_words

        assignment = self._chosen()
        if assignment is None:
            return
        try:
            rule, starts, ends, zone_name = self._schedule()
            tomorrow = self._today() + timedelta(days=1)
            if starts.date() < tomorrow:
                raise ValueError(
                    f"First day: a change starts on a new day, {tomorrow.isoformat()} or later "
                    "(End stops a prescription today)"
                )
            version = self._version()
            row = change_assignment(
                self.handle.engine,
                assignment,
                version,
                rule,
                starts,
                ends,
                zone_name,
                signer=self.handle.signer,
                now=self.handle.now(),
            )
        except (ValueError, RecordError) as problem:
            self._status(str(problem))
            return
        self._written(
            f"Changed: assignment {assignment} ends where assignment {row.id} starts, {day_in_words(starts)}."
        )

    def assign(self) -> None:
        from db import assign_protocol
        from db.errors import RecordError

        if self.patient is None:
            self._status("Choose a patient on the Patients tab (F1) first.")
            return
        try:
            rule, starts, ends, zone_name = self._schedule()
            version = self._version()
            row = assign_protocol(
                self.handle.engine,
                self.patient,
                version,
                rule,
                starts,
                ends,
                zone_name,
                signer=self.handle.signer,
            )
        except (ValueError, RecordError) as problem:
            self._status(str(problem))
            return
        self._written(f"Assigned (assignment {row.id}) to {as_typed(self.patient)}.")

    def _version(self) -> int:
        """The chosen version's id; a built-in one is stored first (as `exo-session assign` does)."""
        from db import store_protocol_version

        chosen = self.query_one("#a-version", Select).value
        if chosen is Select.NULL:
            raise ValueError("Protocol version: choose one")
        if isinstance(chosen, str) and chosen.startswith(BUILT_IN):
            protocol = load_builtin_protocol(chosen.removeprefix(BUILT_IN))
            return store_protocol_version(
                self.handle.engine, protocol.name, protocol.version, _content(protocol), signer=self.handle.signer
            ).id
        return chosen


def _content(protocol) -> dict:
    return json.loads(protocol.model_dump_json())


def _day(text: str, label: str) -> date:
    try:
        return date.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(f"{label}: give it as YYYY-MM-DD, e.g. 2026-01-09") from None
