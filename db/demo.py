"""Seeded demo data: a patient on the standard tendon-glide protocol with N recorded sessions.

Used by the tests, the benchmarks and the apps' demo mode. The finger is synthetic but
plausible: the five tendon-glide poses in turn, a second-order response that lags and
slightly overshoots the target, range that improves over the weeks (less extension deficit,
more flexion), sensor noise, short sensor dropouts (NaN), a few warnings, stops and trips,
missed sessions, and pain that eases. Same seed, same data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, date, datetime, timedelta
from zoneinfo import ZoneInfo

import numpy as np
from scipy.signal import lfilter
from sqlalchemy import insert
from sqlalchemy.engine import Engine

from db.accounts import LoginRefused, authenticate, is_set_up, set_up_first_admin
from db.audit import record_session
from db.errors import InvalidRecordError
from db.models import SafetyEventRow, SampleChunk, TherapySession, new_global_id
from db.prescriptions import Signer
from db.recorder import CHUNK_SAMPLES, chunk_values, event_values, software_version
from db.schedule_rules import parse_rule
from db.session_end import close_session
from db.store import add_patient, assign_protocol, list_patients, record_comfort, store_protocol_version
from protocols import load_builtin_protocol, validate_protocol
from protocols.records import JOINTS, SafetyAction, SafetyEvent, SessionStatus, StepResult

RATE_HZ = 100.0
DEMO_ACTOR = "exo-session demo"
#: The demo record's clinician, an admin whose passphrase is public (README): demo records only.
DEMO_CLINICIAN = "demo-ot"
DEMO_CLINICIAN_NAME = "Demo Therapist (demo record only)"
DEMO_PASSPHRASE = "demo-passphrase"
DEMO_TIMEZONE = "Europe/Berlin"
DEMO_RRULE = "FREQ=DAILY;BYHOUR=9,14,19;BYMINUTE=0;BYSECOND=0"
DEMO_START = datetime(2026, 1, 5, tzinfo=ZoneInfo(DEMO_TIMEZONE))  # a Monday

#: The demo patient is assigned the built-in standard protocol itself (valid content, so the
#: apps and `exo-session run --patient` can run it and store the same version without a clash).
#: The synthetic sessions move through its steps with a fixed transition time.
DEMO_PROTOCOL = load_builtin_protocol("tendon-glide-standard").model_dump(mode="json")
DEMO_TRANSITION_S = 3.0
CONTROLLED_JOINTS = ("mcp", "pip")
JOINT_MAX_DEG = np.array([85.0, 100.0, 70.0])


@dataclass(frozen=True)
class DemoRecord:
    patient_identifier: str
    protocol_version_id: int
    assignment_id: int
    session_ids: list[int]


def demo_signer(engine: Engine, patient_identifier: str = "demo-001") -> Signer:
    """The demo clinician, set up as the first admin of a record that has none (signing what it holds).

    Refused on a record with real clinicians, or not set up yet and holding a patient other than
    `patient_identifier` (an upgraded real record): a public passphrase must never sign for one.
    """
    if not is_set_up(engine):
        if any(p.identifier != patient_identifier for p in list_patients(engine)):
            raise InvalidRecordError(
                "demo data: this record holds patients of its own; make demo data in a record of its own "
                "(e.g. --db sqlite:///demo.db)"
            )
        return set_up_first_admin(engine, DEMO_CLINICIAN, DEMO_CLINICIAN_NAME, DEMO_PASSPHRASE)[0]
    try:
        return authenticate(engine, DEMO_CLINICIAN, DEMO_PASSPHRASE)
    except LoginRefused:
        raise InvalidRecordError(
            "demo data: this record has clinicians of its own; make demo data in a record of its own "
            "(e.g. --db sqlite:///demo.db)"
        ) from None


def _trajectory(duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int, int, int]]]:
    """Target angles (n × 3), segment index per tick, and (rep, step, start, end) of each hold."""
    steps = validate_protocol(DEMO_PROTOCOL, "demo protocol").steps
    ramp = DEMO_TRANSITION_S
    n = round(duration_s * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    target = np.zeros((n, 3))
    segment = np.zeros(n)
    holds = []
    previous = np.zeros(3)
    start, index, segment_index = 0.0, 0, 0
    while start < duration_s:
        rep, step = divmod(index, len(steps))
        pose = np.array(steps[step].target_deg)
        hold = steps[step].hold_s
        in_ramp = (t >= start) & (t < start + ramp)
        phase = (t[in_ramp] - start) / ramp
        target[in_ramp] = previous + (pose - previous) * (0.5 - 0.5 * np.cos(np.pi * phase))[:, None]
        segment[in_ramp] = segment_index
        in_hold = (t >= start + ramp) & (t < start + ramp + hold)
        target[in_hold] = pose
        segment[in_hold] = segment_index + 1
        idx = np.flatnonzero(in_hold)
        if idx.size:
            holds.append((rep, step, int(idx[0]), int(idx[-1]) + 1))
        previous, start, index, segment_index = pose, start + ramp + hold, index + 1, segment_index + 2
    return t, target, segment, holds


def _finger_response(target: np.ndarray, recovery: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The finger's angles (a damped second-order lag of the target, scaled into today's range)
    and what the flex sensors measured of them (noise, short dropouts as NaN)."""
    wn, zeta, dt = 3.0, 0.55, 1.0 / RATE_HZ
    # bilinear (Tustin) discretisation of wn² / (s² + 2ζ wn s + wn²)
    k = 2.0 / dt
    a0 = k * k + 2 * zeta * wn * k + wn * wn
    b = np.array([wn * wn, 2 * wn * wn, wn * wn]) / a0
    a = np.array([1.0, (2 * wn * wn - 2 * k * k) / a0, (k * k - 2 * zeta * wn * k + wn * wn) / a0])
    lagged = lfilter(b, a, target, axis=0)
    deficit = np.array([12.0, 18.0, 10.0]) * (1.0 - recovery) + 1.0
    reach = JOINT_MAX_DEG * (0.62 + 0.36 * recovery)
    finger = deficit + lagged * (reach - deficit) / JOINT_MAX_DEG
    measured = finger + rng.normal(0.0, 0.15, finger.shape)
    for _ in range(rng.poisson(1.0)):  # short sensor dropouts
        start = int(rng.integers(0, max(1, len(measured) - 30)))
        measured[start : start + int(rng.integers(5, 30)), int(rng.integers(0, 3))] = np.nan
    return finger, measured


def _session_columns(t, target, segment, finger, measured, rng) -> dict[str, np.ndarray]:
    """All channels of a session; the actuators follow the finger itself, not the sensor noise."""
    proximal = finger[:, 0] / JOINT_MAX_DEG[0]
    distal = finger[:, 1:].mean(axis=1) / JOINT_MAX_DEG[1:].mean()
    columns = {"t_s": t, "segment": segment}
    for i, joint in enumerate(JOINTS):
        columns[f"target_deg.{joint}"] = target[:, i]
        columns[f"measured_deg.{joint}"] = measured[:, i]
    for name, share in (("proximal", proximal), ("distal", distal)):
        speed = np.gradient(share) * RATE_HZ
        columns[f"effort.{name}"] = np.clip(0.25 * share + 0.8 * speed + rng.normal(0, 0.002, t.size), -1.0, 1.0)
        columns[f"piston_m.{name}"] = 0.025 * share
        columns[f"pressure_pa.{name}"] = 15e3 + 85e3 * share + rng.normal(0, 50.0, t.size)
    return columns


def _step_results(target, measured, holds) -> list[StepResult]:
    """Each hold's figures as the driver makes them (protocols.records.StepResult): per joint."""
    results = []
    for rep, step, start, end in holds:
        pose_target = target[start]
        window = measured[max(0, start - 300) : end]  # the transition into the pose and its hold
        flexing = pose_target > target[max(0, start - 300)]
        past = np.where(flexing, np.nan_to_num(np.nanmax(window - pose_target, axis=0), nan=0.0), 0.0).clip(0.0)
        hold = measured[start:end]
        finite = np.isfinite(hold).all(axis=0)
        held = np.where(finite, np.nanmedian(hold, axis=0), np.nan) if finite.any() else None
        error = np.abs(hold - pose_target)
        mean_error = float(np.nanmean(error)) if np.isfinite(error).any() else math.nan
        reached_at = np.flatnonzero(np.nanmax(error, axis=1) <= 5.0) if np.isfinite(error).any() else np.array([])
        results.append(
            StepResult(
                repetition=rep,
                step=step,
                pose=DEMO_PROTOCOL["steps"][step]["pose"],
                target_deg=tuple(float(v) for v in pose_target),
                reached=held is not None and bool(np.all(np.abs(held - pose_target) <= 5.0)),
                time_to_reach_s=float(reached_at[0] / RATE_HZ + DEMO_TRANSITION_S) if reached_at.size else None,
                max_overshoot_deg=round(float(past.max()), 3),
                mean_error_deg=round(mean_error, 4),
                held_deg=None if held is None else tuple(round(float(v), 3) for v in held),
                past_target_deg=tuple(round(float(v), 3) for v in past),
            )
        )
    return results


def generate_demo(
    engine: Engine,
    sessions: int = 12,
    *,
    seed: int = 0,
    patient_identifier: str = "demo-001",
    session_minutes: float = 10.0,
    start: datetime = DEMO_START,
    progress: Callable[[int, int], None] | None = None,
    signer: Signer | None = None,
) -> DemoRecord:
    """Write a demo patient, the standard protocol, a 3-a-day assignment and `sessions` sessions.

    The prescription is signed by `signer`, else by the demo clinician (`demo_signer`).

    Session k belongs to occurrence k of the schedule; about one in ten is skipped (missed),
    a few are stopped by the patient or end with a safety trip.
    """
    rng = np.random.default_rng(seed)
    signer = signer or demo_signer(engine, patient_identifier)
    add_patient(
        engine,
        patient_identifier,
        "Alex Demo",
        birth_date=date(1968, 4, 17),
        affected_hand="right",
        notes="Stroke in September, right hemiparesis; stiff index finger; demo data.",
        actor=DEMO_ACTOR,
    )
    protocol = store_protocol_version(
        engine, DEMO_PROTOCOL["name"], DEMO_PROTOCOL["version"], DEMO_PROTOCOL, signer=signer
    )
    assignment = assign_protocol(
        engine,
        patient_identifier,
        protocol.id,
        DEMO_RRULE,
        start.astimezone(UTC),
        timezone_name=DEMO_TIMEZONE,
        signer=signer,
    )
    rule = parse_rule(DEMO_RRULE, start, DEMO_TIMEZONE)
    session_ids = []
    occurrence_times = iter(rule)
    patient_id = assignment.patient_id
    for k in range(sessions):
        due = next(occurrence_times)
        if progress:
            progress(k, sessions)
        if rng.random() < 0.1:
            continue  # missed: the schedule shows this occurrence overdue
        recovery = float(np.clip(1.0 - math.exp(-k / max(1.0, sessions / 3.0)) + rng.normal(0, 0.04), 0.0, 1.0))
        started = (due + timedelta(minutes=float(rng.uniform(-20, 45)))).astimezone(UTC)
        draw = rng.random()
        status = (
            SessionStatus.TRIPPED if draw < 0.02 else SessionStatus.STOPPED if draw < 0.05 else SessionStatus.COMPLETED
        )
        duration = (
            session_minutes * 60.0 * (float(rng.uniform(0.2, 0.8)) if status is not SessionStatus.COMPLETED else 1.0)
        )
        session_ids.append(
            _write_session(
                engine, rng, patient_id, protocol.id, assignment.id, due, started, duration, recovery, status
            )
        )
    if progress:
        progress(sessions, sessions)
    return DemoRecord(patient_identifier, protocol.id, assignment.id, session_ids)


def _write_session(
    engine, rng, patient_id, protocol_id, assignment_id, due, started, duration, recovery, status
) -> int:
    t, target, segment, holds = _trajectory(duration)
    finger, measured = _finger_response(target, recovery, rng)
    columns = _session_columns(t, target, segment, finger, measured, rng)
    events = _events(rng, t, measured, status)
    with record_session(engine, DEMO_ACTOR) as orm:
        row = TherapySession(
            global_id=new_global_id(),
            patient_id=patient_id,
            protocol_version_id=protocol_id,
            assignment_id=assignment_id,
            scheduled_at=due.astimezone(UTC),
            started_at=started,
            rig="demo",
            controller="pi",
            controller_params={"kp": 2.35, "ki": 0.28, "boost": 0.53},
            controlled_joints=list(CONTROLLED_JOINTS),
            software_version=software_version(),
        )
        orm.add(row)
        orm.flush()
        chunks = [
            chunk_values(
                row.id,
                seq,
                {name: values[i : i + CHUNK_SAMPLES] for name, values in columns.items()},
                CONTROLLED_JOINTS,
            )
            for seq, i in enumerate(range(0, t.size, CHUNK_SAMPLES))
        ]
        orm.execute(insert(SampleChunk), chunks)
        if events:
            orm.execute(insert(SafetyEventRow), [event_values(row.id, e) for e in events])
        close_session(
            orm, row.id, status, started + timedelta(seconds=duration), _step_results(target, measured, holds)
        )
        orm.commit()
        session_id = row.id
    pain = int(np.clip(round(4.5 - 3.5 * recovery + rng.normal(0, 1.0)), 0, 10))
    note = "Stiff this morning." if rng.random() < 0.1 else None
    record_comfort(
        engine, session_id, pain, note, reported_at=started + timedelta(seconds=duration + 30), actor=DEMO_ACTOR
    )
    return session_id


def _events(rng, t, measured, status) -> list[SafetyEvent]:
    events = []
    gaps = np.flatnonzero(np.isnan(measured).any(axis=1))
    if gaps.size:
        k = int(gaps[0])
        joint = JOINTS[int(np.flatnonzero(np.isnan(measured[k]))[0])]
        events.append(
            SafetyEvent(
                float(t[k]),
                "missing_sensor",
                SafetyAction.WARN,
                f"The {joint.upper()} sensor gave no reading.",
                {"gap_s": 0.1},
                joint=joint,
            )
        )
    if rng.random() < 0.3:
        k = int(rng.integers(0, t.size))
        events.append(
            SafetyEvent(
                float(t[k]),
                "overshoot",
                SafetyAction.WARN,
                "The finger went past the target.",
                {"overshoot_deg": round(float(rng.uniform(8, 12)), 2), "tolerance_deg": 8.0},
                channel="distal",
                joint="pip",
            )
        )
    if status is SessionStatus.TRIPPED:
        events.append(
            SafetyEvent(
                float(t[-1]),
                "pressure_high",
                SafetyAction.RELEASE,
                "Pressure rose above the safe level; the plungers were retracted.",
                {"pressure_pa": 182000.0, "limit_pa": 180000.0},
                channel="distal",
            )
        )
    if status is SessionStatus.STOPPED:
        events.append(SafetyEvent(float(t[-1]), "user_stop", SafetyAction.HOLD, "The patient stopped the session.", {}))
    return sorted(events, key=lambda e: e.t_s)
