"""The clinic server's housekeeping: staged chunks of sessions never completed are dropped once they
expire (db/sync STAGING_EXPIRY), when `exo-session server` starts and every HOUSEKEEPING_EVERY_S
after (docs/server.md, "Limits"). A stage call drops expired staging too; this pass frees the
space of devices that never call again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from sqlalchemy.engine import Engine
from sqlalchemy.exc import SQLAlchemyError

from db import sync
from db.errors import RecordError

#: Seconds between housekeeping passes (the first when the server starts).
HOUSEKEEPING_EVERY_S = 3600.0


def housekeep(engine: Engine, log: Callable[[str], None]) -> int:
    """One pass: the expired staging dropped, said in the log; a record that fails it is a log line too."""
    try:
        dropped = sync.drop_expired_staging(engine)
    except (RecordError, SQLAlchemyError) as error:
        log(f"exo-session server: housekeeping failed, tried again in {HOUSEKEEPING_EVERY_S:.0f} s: {error}")
        return 0
    if dropped:
        days = sync.STAGING_EXPIRY.days
        log(f"exo-session server: housekeeping dropped {dropped} staged sessions idle over {days} days")
    return dropped


@contextmanager
def housekeeping(engine: Engine, log: Callable[[str], None], every_s: float = HOUSEKEEPING_EVERY_S) -> Iterator[None]:
    """Passes in a daemon thread, one now and one every `every_s`, until the block ends."""
    stop = threading.Event()

    def passes() -> None:
        while True:
            housekeep(engine, log)
            if stop.wait(every_s):
                return

    thread = threading.Thread(target=passes, name="clinic-housekeeping", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(10.0)
