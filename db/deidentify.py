"""What a de-identified export calls the patient, their protocols and their days (docs/record.md).

One place for every format (CSV, JSON, FHIR, the PDF report and the iCalendar schedule), so that
put side by side they agree: the same pseudonym, the same protocol names, every date moved back
by the same whole number of weeks. Were one format's dates real and another's shifted, comparing
the two would give away the shift of all of them.

The pseudonym and the shift derive from the identifier (SHA-256), so an export made twice is the
same; whoever knows the identifier can recompute them.
"""

from __future__ import annotations

import hashlib
import re
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import func, select

from db.models import Assignment, ProtocolVersion, TherapySession
from protocols import list_builtin_protocols

#: A date or date-time as RFC 5545 writes them in a rule (UNTIL=20260301T090000Z, DTSTART:20260101).
_RULE_DATE = re.compile(r"(?<!\d)(\d{8})(T\d{6}Z?)?(?!\d)")


def _digest(identifier: str) -> bytes:
    return hashlib.sha256(f"exo-session de-identification\0{identifier}".encode()).digest()


def pseudonym(identifier: str) -> str:
    return "anon-" + _digest(identifier).hex()[:12]


def date_shift(identifier: str) -> timedelta:
    """Between 52 and 519 whole weeks back, fixed for the identifier."""
    return timedelta(weeks=52 + int.from_bytes(_digest(identifier)[16:20], "big") % 468)


def shifted_rule(rule: str, shift: timedelta) -> str:
    """The RRULE text with every date in it (UNTIL) moved back by `shift`, written as it was."""

    def moved(match: re.Match) -> str:
        day, clock = match.group(1), match.group(2) or ""
        try:
            earlier = datetime.strptime(day, "%Y%m%d") - shift
        except ValueError:  # eight digits that are not a day: a rule never holds them, keep the text
            return match.group(0)
        return f"{earlier:%Y%m%d}{clock}"

    return _RULE_DATE.sub(moved, rule)


def protocol_pseudonyms(orm, patient_id: int) -> dict[str, str]:
    """Each protocol name in the patient's record -> its de-identified name: a built-in's name is
    kept (it says nothing of the patient), any other is free text and becomes protocol-1,
    protocol-2, ... in the order the record first stored them."""
    assigned = select(Assignment.protocol_version_id).where(Assignment.patient_id == patient_id)
    done = select(TherapySession.protocol_version_id).where(TherapySession.patient_id == patient_id)
    names = orm.scalars(
        select(ProtocolVersion.name)
        .where(ProtocolVersion.id.in_(assigned) | ProtocolVersion.id.in_(done))
        .group_by(ProtocolVersion.name)
        .order_by(func.min(ProtocolVersion.id))
    ).all()
    builtins = set(list_builtin_protocols())
    own = (name for name in names if name not in builtins)
    return {name: name for name in names if name in builtins} | {name: f"protocol-{n}" for n, name in enumerate(own, 1)}


def deidentified_content(content: dict[str, Any], name: str) -> dict[str, Any]:
    """A stored protocol's content under its de-identified name, without its description (free text)."""
    return {key: value for key, value in content.items() if key != "description"} | {"name": name}
