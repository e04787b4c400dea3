"""Wiring a session to the record: the protocol version stored, a recorder fed by the executor.

Shared by `exo-session run --patient` and the patient app, so a session is recorded the same
way whoever starts it.
"""

from __future__ import annotations

import json
from datetime import datetime

from db import SessionRecorder, store_protocol_version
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
    """Store the protocol's version (once) and start recording a session of it.

    Before anything moves, so a record that cannot take the session's start (locked, full,
    read-only) stops it here: one line, and nothing to keep.
    """
    from sqlalchemy.exc import DBAPIError

    from db.database import translate_database_error

    try:
        version = store_protocol_version(
            engine, protocol.name, protocol.version, json.loads(protocol.model_dump_json()), actor=actor
        )
        return SessionRecorder.open(
            engine,
            patient_id,
            version.id,
            scheduled_at=scheduled_at,
            rig=rig,
            controller=controller,
            controller_params=controller_parameters(controller),
            controlled_joints=CONTROLLED_JOINTS,
            actor=actor,
        )
    except DBAPIError as error:
        raise translate_database_error(engine, error) from None
