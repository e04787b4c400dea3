"""Small builders shared by the record's tests."""

import math
import sqlite3

from db.store import add_patient, store_protocol_version
from protocols.records import Sample

PROTOCOL = {"name": "tendon-glide-standard", "version": 1, "steps": [{"pose": "hook", "hold_s": 5.0}]}


def patient_and_protocol(engine, signer, identifier="p-1"):
    add_patient(engine, identifier, "Ann Example")
    return store_protocol_version(engine, PROTOCOL["name"], PROTOCOL["version"], PROTOCOL, signer=signer).id


def sample(k: int) -> Sample:
    """Tick k of a smooth synthetic motion; the DIP sensor drops out every 50th tick."""
    angle = 40.0 - 40.0 * math.cos(0.01 * k)
    return Sample(
        t_s=0.01 * k,
        target_deg=(angle, angle + 1, angle + 2),
        measured_deg=(angle + 0.5, angle + 0.7, math.nan if k % 50 == 0 else angle + 1.5),
        effort=(0.1, -0.2),
        piston_m=(0.001 * math.sin(0.01 * k), 0.002),
        pressure_pa=(5e4 + k, 6e4),
        segment=k // 500,
    )


def committed_samples(database) -> int:
    """The samples a SQLite record holds now, read beside a session's writer (WAL)."""
    with sqlite3.connect(database) as raw:
        return raw.execute("SELECT coalesce(sum(sample_count), 0) FROM sample_chunks").fetchone()[0]
