"""Patients' and clinicians' IDs are case-blind: P-1 and p-1 are one patient, OT-Jane logs in as ot-jane.

A therapist reads an ID off a form or a screen and types it as it comes: two patients whose IDs
differ only in case would be one mistyped letter from a session recorded for the wrong person.
The record keeps an ID as it was first written (that spelling is shown, exported and signed),
finds it whatever the case typed, and refuses a new ID that differs only in case from one it
holds. No unique index says so (a record from before may hold both P-1 and p-1, and must still
open): the look and the insert are one writer's (db.engine.IDENTIFIER_LOCK_KEY), and such a
record's IDs are each found by their own spelling. Only ASCII letters fold, as in SQL's lower():
an ID is ASCII (db.store.check_identifier).
"""

from __future__ import annotations

import string
from typing import TypeVar

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from db.errors import InvalidRecordError
from db.models import Clinician, Patient

_ASCII_LOWER = str.maketrans(string.ascii_uppercase, string.ascii_lowercase)
Identified = TypeVar("Identified", Patient, Clinician)


def same_identifier(column, identifier: str):
    """A WHERE clause: `column` holds `identifier`, whatever the case of its letters."""
    return func.lower(column) == identifier.translate(_ASCII_LOWER)


def identifiers_match(first: str, second: str) -> bool:
    """Whether two IDs name one patient or clinician (case-blind, as same_identifier)."""
    return first.translate(_ASCII_LOWER) == second.translate(_ASCII_LOWER)


def find_identified(orm: Session, model: type[Identified], identifier: str) -> Identified | None:
    """The patient or clinician whose ID is `identifier`, found case-blind (a therapist who types
    p-1 means P-1); None if there is none.

    A record from before IDs were case-blind may hold IDs that differ only in case (P-1 and p-1):
    each is found by its own spelling, and another spelling is refused as ambiguous."""
    rows = list(orm.scalars(select(model).where(same_identifier(model.identifier, identifier))))
    exact = [row for row in rows if row.identifier == identifier]
    if exact:
        return exact[0]
    if len(rows) > 1:
        what = "patient" if model is Patient else "clinician"
        spellings = " and ".join(sorted(row.identifier for row in rows))
        raise InvalidRecordError(
            f"{what} {identifier}: the record holds {spellings}, which differ only in case: give one as it is written"
        )
    return rows[0] if rows else None


def refuse_taken_identifier(orm: Session, model: type[Identified], identifier: str) -> None:
    """A new patient or clinician may not take an ID that one has already, in any case of its letters."""
    spellings = sorted(orm.scalars(select(model.identifier).where(same_identifier(model.identifier, identifier))))
    if not spellings:
        return
    what = "patient" if model is Patient else "clinician"
    taken = identifier if identifier in spellings else spellings[0]
    if taken == identifier:
        raise InvalidRecordError(f"{what} {identifier} exists already")
    raise InvalidRecordError(
        f"{what} {identifier}: {what} {taken} exists already, and IDs are case-blind ({taken} and {identifier} "
        f"are one {what}): use {taken}, or choose another ID"
    )
