"""What the screens are handed instead of reaching into the app: the record, the time and the
rest each app's screens need, as typed handles the app builds from what it was given (by the
command line, or by a test).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from app.tui.live_session import ClockFactory, LiveSession, RigFactory

if TYPE_CHECKING:  # SQLAlchemy is loaded when the record opens, not by importing the apps
    from sqlalchemy.engine import Engine

    from db.prescriptions import Signer

Now = Callable[[], datetime]


@dataclass(frozen=True)
class PatientHandle:
    """The patient's screens' handle: whose record, the time now, what a session runs on, and
    `keep_session`, given each session before it moves (the app stops it if the terminal goes away)."""

    engine: Engine
    patient_id: str
    now: Now
    rig_factory: RigFactory
    clock_factory: ClockFactory
    rig_name: str  # as the record names the rig a session ran on
    keep_session: Callable[[LiveSession], None]


@dataclass(frozen=True)
class EnrolHandle:
    """The first start's handle (a record with no patient yet): the record to link, and `fetch`, the
    app's sync, which brings the patient's profile and prescriptions once it is linked."""

    engine: Engine
    fetch: Callable[[Engine], object]
    linked: bool  # linked already, the patient not fetched yet (that sync failed): only the fetch is left


@dataclass(frozen=True)
class ClinicHandle:
    """The therapist's panes' handle, made at the login: the logged-in clinician is every write's actor,
    and their opened key (`signer`, for this sitting only) signs every prescription they write."""

    engine: Engine
    signer: Signer
    now: Now
    timezone: str  # the clinic's: a patient's first schedule starts in it
    export_dir: Path
    server_url: str | None = None  # the clinic server's address as homes reach it, for an enrolment code

    @property
    def clinician(self) -> str:
        return self.signer.clinician
