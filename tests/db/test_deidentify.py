"""De-identified exports, read as a stranger reads them: every byte of every format, and what the
formats give away when put side by side.

The record of one patient carries a marker word in everything a person typed (the identifier,
name, notes, comfort note, the clinician's name, a protocol named after the patient and its
description), a birth date, and a schedule with an UNTIL date in its rule. A de-identified export
of any format holds none of it: no marker, no real day in any spelling, the same shifted dates.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
import sys
import zipfile
from datetime import UTC, date, datetime, time, timedelta
from zoneinfo import ZoneInfo

import pytest

from app.cli import main
from db.database import open_database
from db.export import FORMATS, gather
from db.export.collect import date_shift
from db.recorder import SessionRecorder
from db.store import add_patient, assign_protocol, record_comfort, store_protocol_version
from protocols import load_builtin_protocol
from protocols.records import SessionStatus
from tests.db.conftest import ADMIN_PASSPHRASE, add_admin
from tests.db.report_text import read_pages

MARKER = "quixotica"
IDENTIFIER = "Quixotica-7"
BIRTH_DATE = date(1961, 5, 6)
ZONE = ZoneInfo("Europe/Berlin")
OWN_PROTOCOL = "quixotica-glide"  # named after the patient: free text, as the description


def _content(name: str, description: str | None = None) -> dict:
    content = json.loads(load_builtin_protocol("tendon-glide-standard").model_dump_json())
    content["name"] = name
    if description is not None:
        content["description"] = description
    return content


@pytest.fixture
def record(tmp_path, migrated_template, admin_rows):
    """The marked record: its URL and every day a date of it falls on (all within a few weeks of today)."""
    shutil.copyfile(migrated_template, tmp_path / "marked.db")
    url = f"sqlite:///{tmp_path / 'marked.db'}"
    engine = open_database(url)
    today = datetime.now(ZONE).date()
    add_patient(engine, IDENTIFIER, "Zoe Quixotica", BIRTH_DATE, "left", "Quixotica's sister drives her")
    signer = add_admin(engine, admin_rows, name="Dr Ann Quixotica")
    own = store_protocol_version(
        engine, OWN_PROTOCOL, 3, _content(OWN_PROTOCOL, "Made for Zoe Quixotica's left hand"), signer=signer
    )
    builtin = store_protocol_version(
        engine, "tendon-glide-standard", 1, _content("tendon-glide-standard"), signer=signer
    )
    first_day = today - timedelta(days=5)
    until = today + timedelta(days=20)
    assign_protocol(
        engine,
        IDENTIFIER,
        own.id,
        f"FREQ=DAILY;BYHOUR=9;BYMINUTE=0;UNTIL={until:%Y%m%d}T220000Z",
        datetime.combine(first_day, time(0), ZONE),
        timezone_name=ZONE.key,
        signer=signer,
    )
    assign_protocol(
        engine,
        IDENTIFIER,
        builtin.id,
        "FREQ=WEEKLY;BYDAY=MO,TH;BYHOUR=18;BYMINUTE=30",
        datetime.combine(first_day, time(0), ZONE),
        datetime.combine(today + timedelta(days=30), time(0), ZONE),
        ZONE.key,
        signer=signer,
    )
    started = datetime.combine(today - timedelta(days=2), time(9, 5), ZONE).astimezone(UTC)
    session_id = SessionRecorder.open(engine, IDENTIFIER, own.id, started_at=started).finish(SessionStatus.COMPLETED)
    record_comfort(engine, session_id, 3, "Quixotica said it pulled", reported_at=started + timedelta(minutes=12))
    engine.dispose()
    days = [first_day + timedelta(days=n) for n in range(36)] + [BIRTH_DATE]
    return url, days


def _export(capsys, url: str, fmt: str, path, *extra: str) -> None:
    """An export; one that identifies the patient is given the clinician's passphrase, as a script gives it."""
    stdin = sys.stdin
    if "--deidentify" not in extra:
        extra = (*extra, "--passphrase-stdin")
        sys.stdin = io.TextIOWrapper(io.BytesIO(f"{ADMIN_PASSPHRASE}\n".encode()))
    try:
        code = main(["export", "--patient", IDENTIFIER, "--format", fmt, "-o", str(path), "--db", url, *extra])
    finally:
        sys.stdin = stdin
    err = capsys.readouterr().err
    assert code == 0 and err == "", err


def _readable_text(fmt: str, path, url: str) -> str:
    """What a reader of the file can see: the CSVs inside the zip; the PDF's text (as pdftotext
    reads it where poppler-utils is installed, and always as the pages draw it); else the bytes."""
    data = path.read_bytes()
    if fmt == "csv":
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            return "\n".join(archive.read(name).decode("utf-8") for name in archive.namelist())
    if fmt == "report":
        engine = open_database(url)
        text = "\n".join(page for page, _ in read_pages(gather(engine, IDENTIFIER, deidentify=True)))
        engine.dispose()
        if shutil.which("pdftotext"):
            text += subprocess.run(["pdftotext", str(path), "-"], capture_output=True, text=True, check=True).stdout
        return " ".join(text.split())  # a calendar tick "17 Dec\n2026" reads "17 Dec 2026"
    return data.decode("utf-8")


def _spellings(day: date) -> list[str]:
    return [day.isoformat(), f"{day:%Y%m%d}", f"{day:%d %b %Y}", f"{day:%Y/%m/%d}"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_deidentified_export_holds_no_typed_text_and_no_real_day(capsys, tmp_path, record, fmt):
    url, real_days = record
    path = tmp_path / f"anon.{fmt}"
    _export(capsys, url, fmt, path, "--deidentify")
    text = _readable_text(fmt, path, url)
    assert MARKER not in text.lower()
    leaked = [s for day in real_days for s in _spellings(day) if s in text]
    assert leaked == []
    shift = date_shift(IDENTIFIER)
    shifted = [s for day in real_days[:-1] for s in _spellings(day - shift) if s in text]
    assert shifted, "the export holds no date at all: nothing was exported"


def _ics_events(path) -> dict[str, dict[str, str]]:
    """SUMMARY -> the event's properties (DTSTART;TZID=...:value kept as 'DTSTART': value)."""
    unfolded = path.read_bytes().decode("utf-8").replace("\r\n ", "")
    events = {}
    for block in re.findall(r"BEGIN:VEVENT\r\n(.*?)END:VEVENT", unfolded, re.DOTALL):
        lines = [line.split(":", 1) for line in block.splitlines() if line]
        fields = {name.split(";")[0]: value for name, value in lines}
        events[fields["SUMMARY"]] = fields
    return events


def test_the_calendar_is_shifted_as_the_json_is(capsys, tmp_path, record):
    """Side by side, the de-identified ICS and JSON give away no offset: the same shifted days."""
    url, _ = record
    for fmt, suffix in (("ics", "ics"), ("json", "json")):
        _export(capsys, url, fmt, tmp_path / f"real.{suffix}")
        _export(capsys, url, fmt, tmp_path / f"anon.{suffix}", "--deidentify")
    shift = date_shift(IDENTIFIER)
    real = _ics_events(tmp_path / "real.ics")
    anon = _ics_events(tmp_path / "anon.ics")
    document = json.loads((tmp_path / "anon.json").read_text())
    first_day = {}
    for row in document["schedule"]:
        first_day.setdefault(row["assignment_id"], row["local_day"])
    names = {p["id"]: p["name"] for p in document["protocol_versions"]}
    for assignment in document["assignments"]:
        summary = f"Tendon-glide exercise: {names[assignment['protocol_version_id']]} v"
        (event,) = [e for s, e in anon.items() if s.startswith(summary)]
        starts = datetime.strptime(event["DTSTART"], "%Y%m%dT%H%M%S")
        assert starts.date().isoformat() == first_day[assignment["id"]]
    real_starts = sorted(datetime.strptime(e["DTSTART"], "%Y%m%dT%H%M%S") for e in real.values())
    anon_starts = sorted(datetime.strptime(e["DTSTART"], "%Y%m%dT%H%M%S") for e in anon.values())
    assert [r - a for r, a in zip(real_starts, anon_starts, strict=True)] == [
        shift,
        shift,
    ]  # 9:00 stays 9:00 in the zone
    real_until = re.search(r"UNTIL=(\d{8})", " ".join(e["RRULE"] for e in real.values())).group(1)
    anon_until = re.search(r"UNTIL=(\d{8})", " ".join(e["RRULE"] for e in anon.values())).group(1)
    assert datetime.strptime(real_until, "%Y%m%d") - datetime.strptime(anon_until, "%Y%m%d") == shift


def test_a_builtin_protocol_keeps_its_name_and_the_patients_own_gets_a_pseudonym(capsys, tmp_path, record):
    url, _ = record
    _export(capsys, url, "json", tmp_path / "anon.json", "--deidentify")
    _export(capsys, url, "ics", tmp_path / "anon.ics", "--deidentify")
    document = json.loads((tmp_path / "anon.json").read_text())
    versions = {p["name"]: p for p in document["protocol_versions"]}
    assert set(versions) == {"tendon-glide-standard", "protocol-1"}
    own = versions["protocol-1"]
    assert own["version"] == 3 and own["content"]["name"] == "protocol-1" and "description" not in own["content"]
    assert own["content"]["steps"] == _content(OWN_PROTOCOL)["steps"]  # what the patient did stays readable
    assert "description" not in versions["tendon-glide-standard"]["content"]
    assert set(_ics_events(tmp_path / "anon.ics")) == {
        "Tendon-glide exercise: protocol-1 v3",
        "Tendon-glide exercise: tendon-glide-standard v1",
    }
    assert all(p["content_sha256"] is None for p in document["protocol_versions"])  # a hash of the real name


def test_an_export_that_is_not_deidentified_keeps_everything(capsys, tmp_path, record):
    url, _ = record
    _export(capsys, url, "json", tmp_path / "real.json")
    _export(capsys, url, "ics", tmp_path / "real.ics")
    document = json.loads((tmp_path / "real.json").read_text())
    assert {p["name"] for p in document["protocol_versions"]} == {OWN_PROTOCOL, "tendon-glide-standard"}
    assert document["patient"][0]["name"] == "Zoe Quixotica"
    assert f"{OWN_PROTOCOL} v3" in (tmp_path / "real.ics").read_text()
