"""A stand-in for the executor: records synthetic samples at 100 Hz in real time until killed.

Usage: python record_in_real_time.py SQLITE_FILE START_FILE. Writes the wall time of sample
t_s = 0 into START_FILE (atomically) once recording has begun, so the killer can tell how far
the recording should have got.
"""

import os
import sys
import time
from pathlib import Path

from db.accounts import set_up_first_admin
from db.database import open_database
from db.recorder import SessionRecorder
from db.store import add_patient, store_protocol_version
from tests.db.helpers import PROTOCOL, sample

database, start_file = sys.argv[1], Path(sys.argv[2])
engine = open_database(f"sqlite:///{database}")
add_patient(engine, "p-1", "Ann Example")
signer, _ = set_up_first_admin(engine, "ot-test", "Test Clinician", "test admin passphrase")
protocol = store_protocol_version(engine, PROTOCOL["name"], PROTOCOL["version"], PROTOCOL, signer=signer)
recorder = SessionRecorder.open(engine, "p-1", protocol.id)
start_wall, start = time.time(), time.monotonic()
partial = start_file.with_suffix(".partial")
partial.write_text(repr(start_wall))
os.replace(partial, start_file)
k = 0
while True:
    deadline = start + 0.01 * k
    while time.monotonic() < deadline:
        time.sleep(0.0005)
    recorder.sample(sample(k))
    k += 1
