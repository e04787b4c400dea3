"""Spool files: what the record could not take when a session ended, kept until it can.

When the record stays busy past the recorder's patience, or cannot be written (a full disk, a
read-only file, a server gone), a session's remaining writes (db/pending.py) go to a JSON file
beside the record: `record.db.spool-session-12-end-<time>.json` next to a SQLite file, or for a
server in the user data folder's `spool/`, named by a digest of its URL. JSON, because a person
can read it and it needs nothing to load; written whole or not at all (protocols.atomic_write:
a kill mid-write leaves only a temporary file, which no one reads and the next write removes). Every `open_database` that sweeps also replays its record's spool files first, one
transaction each under the record's write lock, and deletes a file once its transaction has
committed. A replay is idempotent (db/pending.py), so a program killed between the commit and
the delete only leaves a file that the next open finds already stored.
"""

from __future__ import annotations

import glob
import hashlib
import json
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from sqlalchemy.engine import Engine
from sqlalchemy.exc import DataError, DBAPIError, IntegrityError

from db.audit import default_actor
from db.engine import SPOOL_LOCK_KEY, data_dir, make_private_folder, private_data_dir
from db.pending import NotThisRecord, PendingWrites, store
from protocols.atomic_write import write_atomically

FORMAT = "exo-session spool"
FORMAT_VERSION = 1


def spool_place(engine: Engine) -> tuple[Path, str] | None:
    """The folder of this record's spool files and their names' prefix; None for an in-memory database."""
    if engine.dialect.name == "sqlite":
        name = engine.url.database
        if not name or name == ":memory:":
            return None
        path = Path(name).expanduser().resolve()
        return path.parent, f"{path.name}.spool-"
    url = engine.url.render_as_string(hide_password=True)
    return data_dir() / "spool", f"{hashlib.sha256(url.encode('utf-8')).hexdigest()[:16]}.spool-"


def write_spool(engine: Engine, pending: PendingWrites, kind: str) -> Path:
    """Keep `pending` in a new spool file of this record, atomically; OSError if it cannot be written."""
    place = spool_place(engine)
    if place is None:
        raise OSError("an in-memory database has no folder to keep a spool file in")
    folder, prefix = place
    if engine.dialect.name != "sqlite":
        private_data_dir()  # the data folder's spool: the folder made its owner's alone first
    make_private_folder(folder)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%f")
    path = folder / f"{prefix}session-{pending.session_id}-{kind}-{stamp}.json"
    pending = replace(pending, actor=pending.actor or default_actor())  # whoever replays it, the audit names them
    document = {"format": FORMAT, "format_version": FORMAT_VERSION, "writes": pending.to_json()}
    write_atomically(path, lambda out: out.write(json.dumps(document).encode("utf-8")), private=True)
    return path


def pending_spools(engine: Engine) -> list[Path]:
    """This record's spool files, oldest first (a `.partial` is not one)."""
    place = spool_place(engine)
    if place is None or not place[0].is_dir():
        return []
    folder, prefix = place
    return sorted(folder.glob(f"{glob.escape(prefix)}*.json"), key=lambda p: p.name.rpartition("-")[2])


def replay_spools(engine: Engine) -> list[Path]:
    """Store every spool file of this record and delete it; returns the files stored.

    A file this version cannot read, whose session is not in this record, or that the record
    refuses (a fault of ours), is left where it is for a person to look at. A record that
    cannot take the writes now (busy, full, read-only) keeps them all for the next open: a
    spool never stops a record from being opened, to read it or to start a session.
    """
    stored = []
    for path in pending_spools(engine):
        pending = _read(path)
        if pending is None:
            continue
        try:
            store(engine, pending, SPOOL_LOCK_KEY)
        except (NotThisRecord, IntegrityError, DataError):
            continue
        except DBAPIError:
            break
        path.unlink(missing_ok=True)  # another program may have replayed and deleted it meanwhile
        stored.append(path)
    return stored


def _read(path: Path) -> PendingWrites | None:
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        if document.get("format") != FORMAT or document.get("format_version") != FORMAT_VERSION:
            return None
        return PendingWrites.from_json(document["writes"])
    except FileNotFoundError:  # replayed by another program since the listing
        return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
