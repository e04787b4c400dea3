"""Wiring a session to the record: the prescription verified, a recorder fed by the executor.

Shared by `exo-session run --patient` and the patient app, so a session is recorded, and its
prescription's signatures checked before anything moves, the same way whoever starts it.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime

from db import SessionRecorder
from db.prescriptions import verified_prescription
from exo_driver.runtime.session_builder import FINGER_PI_KI, FINGER_PI_KP
from protocols import Protocol

#: The joints the executor controls (the DIP follows the PIP on the distal tendon, observed only).
CONTROLLED_JOINTS = ("mcp", "pip")


def controller_parameters(controller: str) -> dict:
    if controller == "pi":
        return {"kp": FINGER_PI_KP, "ki": FINGER_PI_KI, "anti_windup": True, "units": "FAM strain"}
    return {"initial_gains": "simulation"}


def open_recorder(
    engine,
    patient_id: str,
    protocol: Protocol,
    rig: str,
    controller: str,
    scheduled_at: datetime | None = None,
    actor: str | None = None,
) -> SessionRecorder:
    """Verify the patient's prescription of `protocol` (db/prescriptions.py) and start recording a session of it.

    Before anything moves, so a prescription changed outside the therapist's app
    (PrescriptionRefused), or a record that cannot take the session's start (locked, full,
    read-only), stops it here: one line, and nothing to keep.
    """
    from sqlalchemy.exc import DBAPIError

    from db.database import translate_database_error

    try:
        content = json.loads(protocol.model_dump_json())
        assignment = verified_prescription(
            engine, patient_id, protocol.name, protocol.version, content, datetime.now(UTC)
        )
        return SessionRecorder.open(
            engine,
            patient_id,
            assignment.protocol_version_id,
            assignment_id=assignment.id,
            scheduled_at=scheduled_at,
            rig=rig,
            controller=controller,
            controller_params=controller_parameters(controller),
            controlled_joints=CONTROLLED_JOINTS,
            actor=actor,
        )
    except DBAPIError as error:
        raise translate_database_error(engine, error) from None
