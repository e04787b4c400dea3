"""Run `exo-session ARGS` once GO_FILE exists, so that several of these start within a millisecond.

Usage: python at_once.py READY_FILE GO_FILE ARGS... Imports everything a command needs first,
writes READY_FILE, then waits for GO_FILE: the race is then the commands', not Python's start-up.
"""

import sys
import time
from pathlib import Path

import alembic.command  # noqa: F401  (imported before the start line, as the rest)

import app.commands.patient
import app.commands.run  # noqa: F401
import db.recorder
import db.store  # noqa: F401
import exo_driver.runtime.session_builder  # noqa: F401
from app.cli import main

ready, go = Path(sys.argv[1]), Path(sys.argv[2])
ready.touch()
while not go.exists():
    time.sleep(0.001)
sys.exit(main(sys.argv[3:]))
