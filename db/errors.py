"""Errors the record raises for a person to read: one line each, and whether the input was at fault.

db never imports app, so it cannot know exit codes; `bad_input` tells the command line whether
to answer 2 (the user gave something unusable) or 1 (the database could not do its job now).
"""

from __future__ import annotations


class RecordError(Exception):
    """A failure shown to a person as one line."""

    bad_input = False
    #: The database driver's own words, for an error translated from one (db.database).
    detail: str | None = None


class NotFoundError(RecordError):
    """A patient, session or protocol version that the database does not hold."""

    bad_input = True


class InvalidRecordError(RecordError):
    """Input that the record refuses: a duplicate identifier, a bad schedule, an edited protocol version."""

    bad_input = True


class NewerSchemaError(RecordError):
    """The database was written by a newer exo-session: we refuse it rather than guess (exit 2)."""

    bad_input = True


class DatabaseUnavailableError(RecordError):
    """The database cannot be opened or written (unreachable, full, read-only): try again later (exit 1)."""


class SessionNotInRecordError(RecordError):
    """The record no longer holds the session being written: it was replaced or restored while the
    session ran. Its writes are kept in a spool for a person; the record will never take them."""


class DatabaseBusyError(DatabaseUnavailableError):
    """Another program holds the database's lock: waiting a little may be enough."""


class RecordRefusedError(RecordError):
    """The database refused a write by a constraint: a fault in exo-session, not in the input (exit 1)."""


#: The most of a value an error repeats back: a 10,000-character name is not a 10,000-character line.
QUOTED_CHARS = 40


def quoted(value: str) -> str:
    """`value` as an error quotes it, repr() (its control characters escaped); a long one cut, its length said."""
    if len(value) <= QUOTED_CHARS:
        return repr(value)
    return f"{value[:QUOTED_CHARS]!r}… ({len(value):,} characters)"
