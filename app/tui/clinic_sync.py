"""The patient app's sync with the clinic: app.sync_client.sync on a thread worker, at the app's
start and after each session, kept out of the way of a session (docs/apps.md, "Sync with the clinic").

No sync starts while a session runs, and one already under way when a session starts stops at
its next request (it is resumable: the next sync goes on where it stood), so the control loop
never shares the interpreter with an upload. Nothing in a session waits on it. Only a record
with a clinic link syncs; the outcome is noted on the link (db.sync.note_sync), where the home
screen reads it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # SQLAlchemy and httpx are loaded when a sync runs, not by importing the app
    import httpx
    from sqlalchemy.engine import Engine

#: What the app runs to sync: the home record and the event that is set while a session runs.
#: Tests give their own (a fake clinic); the app's is `clinic_sync`.
SyncRunner = Callable[["Engine", threading.Event], object]
IN_SESSION = "not now: a session is running"


def clinic_sync(engine: Engine, in_session: threading.Event) -> None:
    """Sync the linked home record (app.sync_client.sync), its requests refused while a session runs."""
    from app.sync_client import sync, transport_for
    from db.sync import clinic_link

    link = clinic_link(engine)
    if link is None:
        return

    def wait(seconds: float) -> None:  # a retry's wait ends at once while a session runs: the sync ends soon
        in_session.wait(seconds)

    sync(
        engine,
        transport=_quiet_in_sessions(transport_for(link.ca_pem), in_session),
        sleep=wait,
        program="the patient app",
    )


def _quiet_in_sessions(inner: httpx.BaseTransport, in_session: threading.Event) -> httpx.BaseTransport:
    import httpx

    class QuietInSessions(httpx.BaseTransport):
        """The link's transport (its pinned CA), refusing to start a request while a session runs."""

        def handle_request(self, request: httpx.Request) -> httpx.Response:
            if in_session.is_set():
                raise httpx.ConnectError(IN_SESSION, request=request)
            return inner.handle_request(request)

        def close(self) -> None:
            inner.close()

    return QuietInSessions()


def linked(engine: Engine) -> bool:
    """Whether the record has a clinic to sync with (a demo, or a record of the clinic's own, has none).

    Read from the table's model, which is loaded already: db.sync itself is loaded by the first sync,
    after the home screen is painted."""
    from sqlalchemy import select

    from db.models import ClinicLink

    with engine.connect() as connection:
        return connection.scalar(select(ClinicLink.id)) is not None
