"""A session's end in the record: its step results, its summary aggregated from its chunks, its
status; and the start-up sweep, which ends the sessions whose recorder died.

Both the recorder (db/recorder.py, through db/pending.py) and `open_database`'s sweep end
sessions this way, so a session ends the same whoever ends it.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterable
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

from sqlalchemy import func, insert, select
from sqlalchemy.engine import Connection, Engine
from sqlalchemy.orm import Session

from db.audit import record_session
from db.models import SampleChunk, StepResult, TherapySession
from protocols.records import JOINTS, SessionStatus
from protocols.records import StepResult as StepResultRecord

#: A recording on another machine whose heartbeat is older than this is taken for dead
#: (the recorder beats every db.recorder.HEARTBEAT_INTERVAL_S).
HEARTBEAT_STALE_S = 120.0

SUMMARY_COLUMNS = [f"{j}_flexion_max_deg" for j in JOINTS] + [f"{j}_extension_min_deg" for j in JOINTS]


def step_values(session_id: int, result: StepResultRecord) -> dict[str, Any]:
    return {
        "session_id": session_id,
        "repetition": result.repetition,
        "step": result.step,
        "pose": result.pose,
        **{f"target_{j}_deg": float(v) for j, v in zip(JOINTS, result.target_deg, strict=True)},
        "reached": bool(result.reached),
        "time_to_reach_s": result.time_to_reach_s,
        "max_overshoot_deg": result.max_overshoot_deg,
        "mean_error_deg": result.mean_error_deg,
        **_per_joint("held", result.held_deg),
        **_per_joint("past", result.past_target_deg),
    }


def _per_joint(prefix: str, values: tuple[float, float, float] | None) -> dict[str, float | None]:
    return {
        f"{prefix}_{j}_deg": None if values is None else float(v)
        for j, v in zip(JOINTS, values or (0, 0, 0), strict=True)
    }


def summarise_session(connection: Connection, session_id: int) -> dict[str, Any]:
    """The session's summary columns, aggregated from its chunk rows and step results."""
    c = SampleChunk
    row = connection.execute(
        select(
            func.coalesce(func.sum(c.sample_count), 0),
            func.max(c.t_end_s),
            *[func.max(getattr(c, f"{j}_flexion_max_deg")) for j in JOINTS],
            *[func.min(getattr(c, f"{j}_extension_min_deg")) for j in JOINTS],
            func.coalesce(func.sum(c.abs_error_sum_deg), 0.0),
            func.coalesce(func.sum(c.abs_error_count), 0),
        ).where(c.session_id == session_id)
    ).one()
    overshoot = connection.execute(
        select(func.max(StepResult.max_overshoot_deg)).where(StepResult.session_id == session_id)
    ).scalar()
    error_sum, error_count = row[-2], row[-1]
    return {
        "sample_count": int(row[0]),
        "recorded_s": row[1],
        **dict(zip(SUMMARY_COLUMNS, row[2:8], strict=True)),
        "tracking_error_deg": float(error_sum) / error_count if error_count else None,
        "max_overshoot_deg": overshoot,
    }


def close_session(
    orm: Session,
    session_id: int,
    status: SessionStatus,
    ended_at: datetime,
    step_results: Iterable[StepResultRecord] = (),
) -> TherapySession:
    """Store the step results, the summary and the final status of a session (not committed)."""
    steps = [step_values(session_id, r) for r in step_results]
    if steps:
        orm.execute(insert(StepResult), steps)
    row = orm.get(TherapySession, session_id)
    for key, value in summarise_session(orm.connection(), session_id).items():
        setattr(row, key, value)
    row.status = str(status)
    row.ended_at = ended_at
    return row


def _recorder_is_gone(row: TherapySession, now: datetime) -> bool:
    """True when the process that was writing this session has ended (same machine) or, on
    another machine, has been silent too long.

    A recorder on this machine whose process is alive is never taken for dead, however long it
    has been quiet: a process stopped (SIGSTOP, a suspended laptop) resumes its session held,
    and ends it itself. Its process id taken by a later process (after a reboot) is told by the
    process's start, which comes after the session's.
    """
    if row.recorder_host == socket.gethostname() and row.recorder_pid:
        try:
            os.kill(row.recorder_pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            pass  # alive, another user's
        started = _process_started_at(row.recorder_pid)
        return started is not None and started > _utc(row.started_at) + _START_SLACK
    heartbeat = row.heartbeat_at or row.started_at
    return now - heartbeat > timedelta(seconds=HEARTBEAT_STALE_S)


#: The boot time the kernel gives is whole seconds; a process starts before its session's row.
_START_SLACK = timedelta(seconds=2)


def _process_started_at(pid: int) -> datetime | None:
    """When process `pid` started, where the system says (Linux's /proc); None elsewhere."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = next(line for line in Path("/proc/stat").read_text().splitlines() if line.startswith("btime "))
        ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, after the command's "(name)"
        return datetime.fromtimestamp(int(boot.split()[1]) + ticks / os.sysconf("SC_CLK_TCK"), UTC)
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def _utc(moment: datetime) -> datetime:
    return moment if moment.tzinfo else moment.replace(tzinfo=UTC)


def sweep_unfinished_sessions(engine: Engine, now: datetime | None = None) -> list[int]:
    """Mark sessions whose recorder died as interrupted, with the summary of what they recorded."""
    now = now or datetime.now(UTC)
    with record_session(engine, "exo-session start-up sweep") as orm:
        rows = orm.scalars(select(TherapySession).where(TherapySession.status.is_(None))).all()
        swept = []
        for row in rows:
            if not _recorder_is_gone(row, now):
                continue
            for key, value in summarise_session(orm.connection(), row.id).items():
                setattr(row, key, value)
            row.status = str(SessionStatus.INTERRUPTED)
            row.ended_at = row.started_at + timedelta(seconds=row.recorded_s or 0.0)
            swept.append(row.id)
        if swept:
            orm.commit()
        return swept
