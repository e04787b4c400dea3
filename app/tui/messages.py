"""The apps' Message classes, in a module that imports no screen and no app (as harlequin's and
posting's `messages.py`): a screen or a worker posts one and the screen or app above reacts,
so no screen imports the app, nor a screen one that imports it back.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from textual.message import Message

from app.tui.live_session import FinishedSession
from protocols.records import SafetyEvent

if TYPE_CHECKING:  # the record's modules load with the record, not with the apps
    from db.prescriptions import Signer

# -- the patient's app ---------------------------------------------------------------------


class SafetyEventPosted(Message):
    """A supervisor event, posted from the control thread by the UI's session sink."""

    def __init__(self, event: SafetyEvent) -> None:
        super().__init__()
        self.event = event


class SessionFinished(Message):
    """The session's worker thread is done: the outcome and the recorded session's id."""

    def __init__(self, finished: FinishedSession) -> None:
        super().__init__()
        self.finished = finished


class SessionFailed(Message):
    """The session's worker thread failed (e.g. the record could not be written): one line."""

    def __init__(self, problem: str) -> None:
        super().__init__()
        self.problem = problem


class HomeShown(Message):
    """The home screen is shown again (after a session, say): the app syncs what the session added."""


class SyncEnded(Message):
    """A sync with the clinic has ended (its outcome is on the record's clinic link)."""


class LinkedToClinic(Message):
    """The first start has linked the record to the clinic and fetched the patient: their home now."""

    def __init__(self, patient_id: str) -> None:
        super().__init__()
        self.patient_id = patient_id


# -- the therapist's app -------------------------------------------------------------------


class LoggedIn(Message):
    """A clinician gave their passphrase: their opened key, for this sitting."""

    def __init__(self, signer: Signer) -> None:
        super().__init__()
        self.signer = signer


class PatientOpened(Message):
    """The caseload opens a patient (None: the one highlighted there, if any) in the workspace at a tab."""

    def __init__(self, identifier: str | None, tab: str) -> None:
        super().__init__()
        self.identifier, self.tab = identifier, tab


class PatientChosen(Message):
    """The patient the other tabs work on changed."""

    def __init__(self, identifier: str) -> None:
        super().__init__()
        self.identifier = identifier


class ProtocolSaved(Message):
    """A new protocol version was stored (the assignment tab lists it)."""


class AssignmentsChanged(Message):
    """A patient's prescriptions changed (the patients and review tabs show them)."""

    def __init__(self, identifier: str) -> None:
        super().__init__()
        self.identifier = identifier


class ExportProgress(Message):
    """Posted from the export's worker thread: `done` of `total` steps."""

    def __init__(self, done: int, total: int) -> None:
        super().__init__()
        self.done, self.total = done, total


class ExportFinished(Message):
    def __init__(self, path: Path | None, problem: str | None = None) -> None:
        super().__init__()
        self.path, self.problem = path, problem


class RecordChecked(Message):
    """The therapist app's look at what changed in the record (db/changes.py): its stamp, or None
    when the record could not be read (the next look tries again)."""

    def __init__(self, stamp: dict[str, tuple] | None) -> None:
        super().__init__()
        self.stamp = stamp
