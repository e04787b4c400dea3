"""The record as an HL7 FHIR R4 (4.x) Bundle of type `collection`, each resource validated as it is built.

Built with fhir.resources' R4B models (FHIR 4.3.0): fhir.resources 8 defaults to R5 and
ships R4B, not 4.0.1; Patient, Encounter, Observation and Bundle are the same in R4 and R4B
for every element used here. Contents: one Patient; per session one Encounter (class HH,
home health) and, referencing it, one Observation per joint (maximum flexion and maximum
extension in degrees, UCUM `deg`), one for the total passive motion, one per pose of the protocol
(repetitions reached, each joint's target and held angle), and the pain report
(LOINC 72514-3). The motion is passive, the exoskeleton moving the finger, and we know of no
LOINC code for motion a device produced and measured: these carry the project's own codes
(`LOCAL_CODES`), each with a display that says what was measured, and category `therapy`.
Ids are UUIDv5 of the patient and session, so the same record gives the same bundle.

The bundle is written as it is built, an entry at a time (db.export.json_text), so a year of
sessions needs the memory of one: the same bytes as the Bundle model's dump written whole.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import date
from statistics import median
from typing import Any, BinaryIO

from fhir.resources.R4B.annotation import Annotation
from fhir.resources.R4B.bundle import Bundle, BundleEntry
from fhir.resources.R4B.codeableconcept import CodeableConcept
from fhir.resources.R4B.coding import Coding
from fhir.resources.R4B.encounter import Encounter
from fhir.resources.R4B.humanname import HumanName
from fhir.resources.R4B.identifier import Identifier
from fhir.resources.R4B.observation import Observation, ObservationComponent
from fhir.resources.R4B.patient import Patient
from fhir.resources.R4B.period import Period
from fhir.resources.R4B.quantity import Quantity
from fhir.resources.R4B.reference import Reference

from db.export.collect import ExportData
from db.export.json_text import StreamedArray, items, write_document
from protocols.records import JOINTS

NAMESPACE = uuid.UUID("6f1c1f5e-3b0e-5d1c-9a59-0c9f6b2f4e11")
LOCAL_CODES = "urn:exo-session:observation"
UCUM = "http://unitsofmeasure.org"
LOINC = "http://loinc.org"
CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
JOINT_NAMES = {
    "mcp": "metacarpophalangeal (MCP)",
    "pip": "proximal interphalangeal (PIP)",
    "dip": "distal interphalangeal (DIP)",
}
ENCOUNTER_STATUS = {
    "completed": "finished",
    "stopped": "finished",
    "tripped": "finished",
    "interrupted": "finished",
    "recording": "in-progress",
}


@dataclass(frozen=True)
class _Session:
    """What each Observation of a session refers to: its patient, its encounter, when it began."""

    patient_url: str
    encounter_url: str
    started_at: str


def _uuid(*parts: Any) -> str:
    return str(uuid.uuid5(NAMESPACE, "/".join(str(p) for p in parts)))


def _urn(*parts: Any) -> str:
    return f"urn:uuid:{_uuid(*parts)}"


def _degrees(value: float) -> Quantity:
    return Quantity(value=round(value, 2), unit="deg", system=UCUM, code="deg")


def _local_code(code: str, text: str) -> CodeableConcept:
    return CodeableConcept(coding=[Coding(system=LOCAL_CODES, code=code, display=text)], text=text)


def _observation(session: _Session, part: str, category: str, code: CodeableConcept, **values: Any) -> Observation:
    """A final Observation of the session, its id from the encounter and `part`."""
    return Observation(
        id=_uuid(session.encounter_url, part),
        status="final",
        subject=Reference(reference=session.patient_url),
        encounter=Reference(reference=session.encounter_url),
        effectiveDateTime=session.started_at,
        category=[CodeableConcept(coding=[Coding(system=CATEGORY, code=category)])],
        code=code,
        **values,
    )


def _patient(data: ExportData) -> Patient:
    row = data.tables["patient"][0]
    return Patient(
        id=_uuid("patient", data.patient_identifier),
        identifier=[Identifier(system="urn:exo-session:patient", value=data.patient_identifier)],
        name=[HumanName(text=row["name"])] if row["name"] else None,
        birthDate=row["birth_date"] or None,
    )


def _encounter(session: dict[str, Any], ids: _Session) -> Encounter:
    return Encounter(
        id=ids.encounter_url.rsplit(":", 1)[1],
        status=ENCOUNTER_STATUS[session["status"]],
        class_fhir=Coding(system="http://terminology.hl7.org/CodeSystem/v3-ActCode", code="HH", display="home health"),
        type=[CodeableConcept(text="Tendon-glide exercise with a soft hand exoskeleton")],
        subject=Reference(reference=ids.patient_url),
        period=Period(start=session["started_at"], end=session["ended_at"]),
        identifier=[Identifier(system="urn:exo-session:session", value=str(session["id"]))],
    )


def _joint_observations(session: dict[str, Any], ids: _Session, hand: str | None) -> list[Observation]:
    """Per joint with both figures, its passive range of motion with the device moving it: maximum
    flexion and maximum extension."""
    observations = []
    for joint in JOINTS:
        flexion, extension = session[f"{joint}_flexion_max_deg"], session[f"{joint}_extension_min_deg"]
        if flexion is None or extension is None:
            continue
        name = JOINT_NAMES[joint]
        observations.append(
            _observation(
                ids,
                joint,
                "therapy",
                _local_code(
                    f"{joint}-device-assisted-passive-range-of-motion",
                    f"Passive range of motion of the {name} joint, moved and measured by the exoskeleton",
                ),
                bodySite=CodeableConcept(text=f"{name} joint" + (f", {hand} hand" if hand else "")),
                component=[
                    ObservationComponent(
                        code=_local_code("maximum-flexion", "Maximum flexion reached with the device"),
                        valueQuantity=_degrees(flexion),
                    ),
                    ObservationComponent(
                        code=_local_code(
                            "maximum-extension", "Maximum extension reached with the device (negative: hyperextension)"
                        ),
                        valueQuantity=_degrees(extension),
                    ),
                ],
            )
        )
    return observations


def _total_motion_observation(session: dict[str, Any], ids: _Session) -> list[Observation]:
    total = session["total_passive_motion_deg"]
    if total is None:
        return []
    code = _local_code(
        "device-assisted-total-passive-motion",
        "Total passive motion of the finger, moved by the exoskeleton: MCP + PIP + DIP maximum flexion "
        "minus their extension deficits",
    )
    # "tam" keeps the Observation's id (UUIDv5 of it) what it was before the rename.
    return [_observation(ids, "tam", "therapy", code, valueQuantity=_degrees(total))]


def _pose_observations(steps: list[dict[str, Any]], ids: _Session) -> list[Observation]:
    """Per step of the protocol, over its full-range repetitions (the warm-up's are smaller): how
    many reached it (every joint within tolerance), and each joint's target and held angle (the
    median of the repetitions' holds)."""
    observations = []
    for index in sorted({s["step"] for s in steps}):
        of_step = [s for s in steps if s["step"] == index]
        full = [s for s in of_step if all(s[f"target_{j}_deg"] == of_step[-1][f"target_{j}_deg"] for j in JOINTS)]
        components = [
            ObservationComponent(
                code=_local_code("repetitions-reached", "Repetitions in which every joint was held within tolerance"),
                valueInteger=sum(bool(s["reached"]) for s in full),
            ),
            ObservationComponent(
                code=_local_code("repetitions", "Full-range repetitions of the pose"), valueInteger=len(full)
            ),
        ]
        for joint in JOINTS:
            name = JOINT_NAMES[joint]
            components.append(
                ObservationComponent(
                    code=_local_code(f"{joint}-target-angle", f"Target angle of the {name} joint"),
                    valueQuantity=_degrees(full[-1][f"target_{joint}_deg"]),
                )
            )
            held = [s[f"held_{joint}_deg"] for s in full if s[f"held_{joint}_deg"] is not None]
            if held:
                components.append(
                    ObservationComponent(
                        code=_local_code(
                            f"{joint}-held-angle", f"Angle the {name} joint held (median of the repetitions' holds)"
                        ),
                        valueQuantity=_degrees(round(median(held), 3)),
                    )
                )
        code = _local_code(
            "device-assisted-pose",
            f"Tendon-glide pose {full[-1]['pose']}, the finger moved passively by the exoskeleton",
        )
        observations.append(_observation(ids, f"step-{index}", "therapy", code, component=components))
    return observations


def _pain_observation(session: dict[str, Any], ids: _Session, note: str | None) -> list[Observation]:
    if session["pain"] is None:
        return []
    code = CodeableConcept(
        coding=[
            Coding(
                system=LOINC, code="72514-3", display="Pain severity - 0-10 verbal numeric rating [Score] - Reported"
            )
        ]
    )
    return [
        _observation(
            ids, "pain", "survey", code, valueInteger=session["pain"], note=[Annotation(text=note)] if note else None
        )
    ]


def bundle_entries(data: ExportData) -> Iterator[BundleEntry]:
    """The Patient, then per session its Encounter, joint Observations, total passive motion, poses and pain, in that order.

    pydantic's ValidationError, naming the element, at the first resource that is not valid FHIR."""
    patient = _patient(data)
    yield _entry(patient)
    hand = data.tables["patient"][0]["affected_hand"]
    notes = {c["session_id"]: c["note"] for c in data.tables["comfort_reports"]}
    for session in data.tables["sessions"]:
        ids = _Session(
            f"urn:uuid:{patient.id}",
            _urn("patient", data.patient_identifier, "session", session["id"]),
            session["started_at"],
        )
        resources: list[Encounter | Observation] = [
            _encounter(session, ids),
            *_joint_observations(session, ids, hand),
            *_total_motion_observation(session, ids),
            *_pose_observations(data.step_results.of_session(session["id"]), ids),
            *_pain_observation(session, ids, notes.get(session["id"])),
        ]
        yield from (_entry(resource) for resource in resources)


def _entry(resource: Patient | Encounter | Observation) -> BundleEntry:
    return BundleEntry(fullUrl=f"urn:uuid:{resource.id}", resource=resource)


def _iso(value: Any) -> str:
    """Dates and times as the other exports write them: UTC as +00:00, where the models' own JSON writes Z."""
    if isinstance(value, date):
        return value.isoformat()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def write_fhir(data: ExportData, out: BinaryIO) -> None:
    """The Bundle, its entries written as they are built."""
    bundle = Bundle(
        id=_uuid("bundle", data.patient_identifier, data.start.isoformat(), data.end.isoformat()), type="collection"
    )
    entries = items((entry.model_dump(mode="python") for entry in bundle_entries(data)), default=_iso)
    write_document(out, {**bundle.model_dump(mode="python"), "entry": StreamedArray(entries)}, default=_iso)
