"""The record as an HL7 FHIR R4 (4.x) Bundle of type `collection`, validated before it is written.

Validated with fhir.resources' R4B models (FHIR 4.3.0): fhir.resources 8 defaults to R5 and
ships R4B, not 4.0.1; Patient, Encounter, Observation and Bundle are the same in R4 and R4B
for every element used here. Contents: one Patient; per session one Encounter (class HH,
home health) and, referencing it, one Observation per joint (maximum flexion and maximum
extension in degrees, UCUM `deg`), one for TAM, and the pain report (LOINC 72514-3). Ids are
UUIDv5 of the patient and session, so the same record gives the same bundle.
"""

from __future__ import annotations

import json
import uuid
from typing import Any, BinaryIO

from db.export.collect import ExportData
from protocols.records import JOINTS

NAMESPACE = uuid.UUID("6f1c1f5e-3b0e-5d1c-9a59-0c9f6b2f4e11")
LOCAL_CODES = "urn:exo-session:observation"
UCUM = "http://unitsofmeasure.org"
LOINC = "http://loinc.org"
CATEGORY = "http://terminology.hl7.org/CodeSystem/observation-category"
JOINT_NAMES = {"mcp": "metacarpophalangeal (MCP)", "pip": "proximal interphalangeal (PIP)",
               "dip": "distal interphalangeal (DIP)"}
ENCOUNTER_STATUS = {"completed": "finished", "stopped": "finished", "tripped": "finished", "interrupted": "finished",
                    "recording": "in-progress"}


def _urn(*parts: Any) -> str:
    return f"urn:uuid:{uuid.uuid5(NAMESPACE, '/'.join(str(p) for p in parts))}"


def _degrees(value: float) -> dict[str, Any]:
    return {"value": round(value, 2), "unit": "deg", "system": UCUM, "code": "deg"}


def _category(code: str) -> list[dict[str, Any]]:
    return [{"coding": [{"system": CATEGORY, "code": code}]}]


def build_bundle(data: ExportData) -> dict[str, Any]:
    patient_row = data.tables["patient"][0]
    patient_url = _urn("patient", data.patient_identifier)
    patient: dict[str, Any] = {
        "resourceType": "Patient", "id": patient_url.rsplit(":", 1)[1],
        "identifier": [{"system": "urn:exo-session:patient", "value": data.patient_identifier}],
    }
    if patient_row["name"]:
        patient["name"] = [{"text": patient_row["name"]}]
    if patient_row["birth_date"]:
        patient["birthDate"] = patient_row["birth_date"]
    entries = [(patient_url, patient)]
    hand = patient_row["affected_hand"]
    notes = {c["session_id"]: c for c in data.tables["comfort_reports"]}
    for session in data.tables["sessions"]:
        encounter_url = _urn("patient", data.patient_identifier, "session", session["id"])
        period = {"start": session["started_at"]}
        if session["ended_at"]:
            period["end"] = session["ended_at"]
        entries.append((encounter_url, {
            "resourceType": "Encounter", "id": encounter_url.rsplit(":", 1)[1],
            "status": ENCOUNTER_STATUS[session["status"]],
            "class": {"system": "http://terminology.hl7.org/CodeSystem/v3-ActCode", "code": "HH", "display": "home health"},
            "type": [{"text": "Tendon-glide exercise with a soft hand exoskeleton"}],
            "subject": {"reference": patient_url}, "period": period,
            "identifier": [{"system": "urn:exo-session:session", "value": str(session["id"])}],
        }))
        common = {"status": "final", "subject": {"reference": patient_url}, "encounter": {"reference": encounter_url},
                  "effectiveDateTime": session["started_at"]}
        for joint in JOINTS:
            flexion, extension = session[f"{joint}_flexion_max_deg"], session[f"{joint}_extension_min_deg"]
            if flexion is None or extension is None:
                continue
            site = f"{JOINT_NAMES[joint]} joint" + (f", {hand} hand" if hand else "")
            url = _urn(encounter_url, joint)
            entries.append((url, {
                "resourceType": "Observation", "id": url.rsplit(":", 1)[1], **common, "category": _category("exam"),
                "code": {"coding": [{"system": LOCAL_CODES, "code": f"{joint}-active-range-of-motion"}],
                         "text": f"Active range of motion of the {JOINT_NAMES[joint]} joint, measured by the exoskeleton"},
                "bodySite": {"text": site},
                "component": [
                    {"code": {"coding": [{"system": LOCAL_CODES, "code": "maximum-flexion"}], "text": "Maximum flexion"},
                     "valueQuantity": _degrees(flexion)},
                    {"code": {"coding": [{"system": LOCAL_CODES, "code": "maximum-extension"}],
                              "text": "Maximum extension (negative: hyperextension)"},
                     "valueQuantity": _degrees(extension)},
                ],
            }))
        if session["tam_deg"] is not None:
            url = _urn(encounter_url, "tam")
            entries.append((url, {
                "resourceType": "Observation", "id": url.rsplit(":", 1)[1], **common, "category": _category("exam"),
                "code": {"coding": [{"system": LOCAL_CODES, "code": "total-active-motion"}],
                         "text": "Total active motion (ASSH): MCP + PIP + DIP flexion minus extension deficits"},
                "valueQuantity": _degrees(session["tam_deg"]),
            }))
        if session["pain"] is not None:
            url = _urn(encounter_url, "pain")
            pain: dict[str, Any] = {
                "resourceType": "Observation", "id": url.rsplit(":", 1)[1], **common, "category": _category("survey"),
                "code": {"coding": [{"system": LOINC, "code": "72514-3",
                                     "display": "Pain severity - 0-10 verbal numeric rating [Score] - Reported"}]},
                "valueInteger": session["pain"],
            }
            note = notes.get(session["id"], {}).get("note")
            if note:
                pain["note"] = [{"text": note}]
            entries.append((url, pain))
    return {
        "resourceType": "Bundle", "id": _urn("bundle", data.patient_identifier, data.start.isoformat(),
                                             data.end.isoformat()).rsplit(":", 1)[1],
        "type": "collection", "entry": [{"fullUrl": url, "resource": resource} for url, resource in entries],
    }


def validate_bundle(bundle: dict[str, Any]) -> None:
    """Raises pydantic's ValidationError if the bundle is not valid FHIR (R4B models)."""
    from fhir.resources.R4B.bundle import Bundle

    Bundle.model_validate(bundle)


def write_fhir(data: ExportData, out: BinaryIO) -> None:
    bundle = build_bundle(data)
    validate_bundle(bundle)
    out.write(json.dumps(bundle, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False).encode("utf-8") + b"\n")
