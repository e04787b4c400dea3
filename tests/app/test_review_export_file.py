"""The therapist app's export (Review, F4) never writes onto the record it reviews: it says so."""

from __future__ import annotations

from pathlib import Path

from db.maintenance import check
from tests.app.apps_support import click, export_finished, running
from tests.app.test_therapist_app import log_in, therapist_app


async def test_an_export_onto_the_record_itself_is_refused_on_screen_and_the_record_is_intact(clinic_engine, tmp_path):
    record = Path(clinic_engine.url.database)
    app = therapist_app(clinic_engine, tmp_path)
    async with running(app, size=(120, 40)) as pilot:
        await log_in(pilot)
        before = check(clinic_engine).counts  # the login's audit row in
        await pilot.press("f4")
        app.screen.query_one("#r-format").value = "json"
        await pilot.pause()
        app.screen.query_one("#r-path").value = str(record)
        await click(pilot, "#r-export")
        await pilot.pause()
        await click(pilot, "#confirm-yes")  # it asks before it replaces a file; the therapist says yes
        status = await export_finished(pilot)
        assert status.startswith("Export failed: cannot write") and "it is the record" in status, status
    assert record.read_bytes().startswith(b"SQLite format 3\x00")
    assert check(clinic_engine).ok and check(clinic_engine).counts == before
