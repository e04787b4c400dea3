"""What moves between a home record and the clinic's: sessions up, prescriptions down. No HTTP here.

The home record (SQLite) is the truth for its sessions; the clinic's (PostgreSQL) for
prescriptions, profiles and clinicians. A session and an assignment carry a global id (a uuid4
made where they were born), so the same push twice is one row, and a pull is one row at home
however often it comes. A session goes up in two steps: its sample chunks staged in batches
under the pushing device (a cut connection resumes from what the clinic has), then its bundle,
which the clinic checks against the staged chunks and stores, session and all, in one
transaction. Prescriptions come down as a bundle of signed rows that is verified against the
clinic's root key pinned at enrolment before anything is written (docs/security.md).

The steps, one module each, around the wire (wire.py: what crosses it and the checks on it):
link.py (the home's clinic link), home_push.py (sessions up, from home), clinic_receive.py
(staged, then stored whole, each refusing anything outside the device's patient: `OutOfScope`),
prescriptions_out.py (the clinic's signed bundle) and prescriptions_in.py (verified, then stored).
"""

from __future__ import annotations

from db.sync.clinic_receive import (
    STAGING_EXPIRY,
    STAGING_MAX_BYTES,
    STAGING_MAX_SESSIONS,
    SessionBound,
    StagingQuotaFull,
    complete_upload,
    drop_expired_staging,
    stage_chunks,
    staged_count,
    upload_state,
)
from db.sync.home_push import mark_synced, session_bundle, session_chunks, unsynced_sessions
from db.sync.link import ClinicLink, check_linkable, clinic_link, link_clinic, note_sync
from db.sync.prescriptions_in import AppliedCounts, apply_prescription_bundle
from db.sync.prescriptions_out import prescription_bundle
from db.sync.wire import (
    BUNDLE_FORMAT,
    FINISHED,
    MAX_SEQ,
    SESSION_LOCAL,
    SYNC_ACTOR,
    BundleRefused,
    ChunkRecord,
    OutOfScope,
    PrescriptionBundleRefused,
    SyncConflict,
    UploadState,
)

__all__ = [
    "BUNDLE_FORMAT",
    "FINISHED",
    "MAX_SEQ",
    "SESSION_LOCAL",
    "STAGING_EXPIRY",
    "STAGING_MAX_BYTES",
    "STAGING_MAX_SESSIONS",
    "SYNC_ACTOR",
    "AppliedCounts",
    "BundleRefused",
    "ChunkRecord",
    "ClinicLink",
    "OutOfScope",
    "PrescriptionBundleRefused",
    "SessionBound",
    "StagingQuotaFull",
    "SyncConflict",
    "UploadState",
    "apply_prescription_bundle",
    "check_linkable",
    "clinic_link",
    "complete_upload",
    "drop_expired_staging",
    "link_clinic",
    "mark_synced",
    "note_sync",
    "prescription_bundle",
    "session_bundle",
    "session_chunks",
    "stage_chunks",
    "staged_count",
    "unsynced_sessions",
    "upload_state",
]
