"""Real failures of a SQLite record, brought about as they happen to a user.

- locked: another program holds the write lock (a second connection in BEGIN IMMEDIATE);
- disk full: `PRAGMA max_page_count` at the file's current size, so the next page it needs
  gives SQLITE_FULL, the error a full disk gives;
- read-only: `PRAGMA query_only` on this process's connections, so every write gives
  SQLITE_READONLY (file permissions would not do: the tests may run as root).

The last two are per connection: a pool listener sets them, or undoes them, on every connection
this process checks out to the file, so they reach the recorder's writer and the command's own
engine as well as a test's.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from sqlalchemy import event
from sqlalchemy.pool import Pool

FAULTS = ("locked", "disk full", "read-only")
#: SQLite's own default limit: what max_page_count is set back to when the fault is lifted.
NO_PAGE_LIMIT = 4294967294


class RecordFaults:
    """Inject one fault at a time into the SQLite file at `path`; `lift` ends it."""

    def __init__(self, path: Path) -> None:
        self.path = str(Path(path).resolve())
        self.kind: str | None = None
        self._holder: sqlite3.Connection | None = None
        event.listen(Pool, "checkout", self._on_checkout)

    def inject(self, kind: str) -> None:
        assert kind in FAULTS and self.kind is None, kind
        if kind == "locked":
            self._holder = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self._holder.execute("BEGIN IMMEDIATE")
        self.kind = kind

    def lift(self) -> None:
        if self._holder is not None:
            self._holder.execute("ROLLBACK")
            self._holder.close()
            self._holder = None
        self.kind = None

    def close(self) -> None:
        self.lift()
        event.remove(Pool, "checkout", self._on_checkout)

    def _on_checkout(self, dbapi_connection, connection_record, connection_proxy) -> None:
        if not isinstance(dbapi_connection, sqlite3.Connection):
            return
        cursor = dbapi_connection.cursor()
        try:
            files = [row[2] for row in cursor.execute("PRAGMA database_list")]
            if self.path not in files:
                return
            cursor.execute(f"PRAGMA query_only = {int(self.kind == 'read-only')}")
            limit = NO_PAGE_LIMIT
            if self.kind == "disk full":
                limit = cursor.execute("PRAGMA page_count").fetchone()[0]
            cursor.execute(f"PRAGMA max_page_count = {limit}")
        finally:
            cursor.close()
